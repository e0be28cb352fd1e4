"""The evaluation env of each data source (walker2d's foot frictions); termination functions agree
with the environments' own ``terminated`` on env-produced states, for v5 and v4."""

import mujoco
import numpy as np
import pytest
import torch

from ocean_bench import OceanBenchError
from ocean_bench.envs import eval_env_spec, make_env, termination_fn

N_STATES = 20_000


def _foot_frictions(env) -> tuple[float, float]:
    """(left, right) sliding friction of walker2d's foot geoms."""
    m = env.unwrapped.model
    fric = {name: float(m.geom_friction[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name), 0])
            for name in ("foot_left_geom", "foot_geom")}
    return fric["foot_left_geom"], fric["foot_geom"]


@pytest.mark.parametrize("task", ["walker2d-medium-v2", "walker2d-random-v2"])
def test_walker2d_foot_friction_per_data_source(task):
    d4rl, builtin = eval_env_spec(task, "d4rl"), eval_env_spec(task, "builtin")
    assert (d4rl.env_id, d4rl.model_file) == ("Walker2d-v4", "walker2d.xml")
    assert (builtin.env_id, builtin.model_file) == ("Walker2d-v5", "walker2d_v5.xml")
    assert _foot_frictions(d4rl.make()) == (1.9, 0.9)  # gym v2/v3's model, which made D4RL's data
    assert _foot_frictions(builtin.make()) == (1.9, 1.9)
    # built-in data are generated on v5 (make_env), and evaluated on the same env
    data_env = make_env(task)
    assert data_env.spec.id == builtin.env_id == "Walker2d-v5" and data_env.spec.kwargs == builtin.kwargs == {}
    assert _foot_frictions(data_env) == (1.9, 1.9)


def test_minari_evaluates_on_the_env_its_metadata_records():
    task = "walker2d-medium-v2"
    assert eval_env_spec(task, "minari", None).env_id == "Walker2d-v5"  # none recorded: Minari's v5
    v5 = eval_env_spec(task, "minari", {"id": "Walker2d-v5", "kwargs": {}})
    assert _foot_frictions(v5.make()) == (1.9, 1.9)
    for old in ("Walker2d-v2", "Walker2d-v3", "Walker2d-v4"):  # v2/v3 are not makeable: v4 is their model
        env = eval_env_spec(task, "minari", {"id": old, "kwargs": {}})
        assert (env.env_id, env.model_file) == ("Walker2d-v4", "walker2d.xml")
    custom = eval_env_spec(task, "minari", {"id": "Walker2d-v5", "kwargs": {"xml_file": "walker2d.xml"}})
    assert custom.model_file == "walker2d.xml" and _foot_frictions(custom.make()) == (1.9, 0.9)
    with pytest.raises(OceanBenchError, match=r"record env 'Hopper-v5'; allowed: Walker2d-v2 \.\. Walker2d-v5$"):
        eval_env_spec(task, "minari", {"id": "Hopper-v5", "kwargs": {}})
    with pytest.raises(OceanBenchError, match=r"cannot make Walker2d-v5 with \{'xml_file': '/nowhere/w.xml'\}"):
        eval_env_spec(task, "minari", {"id": "Walker2d-v5", "kwargs": {"xml_file": "/nowhere/w.xml"}})
    with pytest.raises(OceanBenchError, match=r"Minari .*: env argument healthy_z_range change termination or the obs"):
        eval_env_spec(task, "minari", {"id": "Walker2d-v5", "kwargs": {"healthy_z_range": [0.5, 2.0]}})
    with pytest.raises(OceanBenchError, match=r"record env 'not an id!'; allowed"):
        eval_env_spec(task, "minari", {"id": "not an id!", "kwargs": {}})
    with pytest.raises(OceanBenchError, match="unknown data source 'auto' for the evaluation env; valid: builtin"):
        eval_env_spec(task, "auto")


@pytest.mark.parametrize("env_name", ["hopper", "halfcheetah"])
def test_d4rl_hopper_halfcheetah_use_v4_with_the_v5_model_file(env_name):
    task = f"{env_name}-medium-v2"
    d4rl, builtin = eval_env_spec(task, "d4rl"), eval_env_spec(task, "builtin")
    assert d4rl.env_id.endswith("-v4") and builtin.env_id.endswith("-v5")
    assert d4rl.model_file == builtin.model_file == f"{'half_cheetah' if env_name == 'halfcheetah' else env_name}.xml"


def test_v4_pays_the_alive_bonus_on_the_terminal_step_like_d4rl():
    """Same dynamics in hopper v4 and v5; v4 (as gym v2/v3, whose rewards are in D4RL's data) also pays
    the alive bonus on the step that terminates, v5 does not: returns differ by exactly 1 per fall."""
    task = "hopper-medium-v2"
    episodes = {}
    for source in ("d4rl", "builtin"):
        env = eval_env_spec(task, source).make()
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        ret, steps, terminated = 0.0, 0, False
        while not terminated:
            _, r, terminated, _, _ = env.step(rng.uniform(-1, 1, 3))
            ret, steps = ret + r, steps + 1
        episodes[source] = (ret, steps)
    assert episodes["d4rl"][1] == episodes["builtin"][1] < 1000
    assert episodes["d4rl"][0] - episodes["builtin"][0] == pytest.approx(1.0, abs=1e-9)


def _random_policy_states(env_name: str, n: int, seed: int = 0, source: str = "builtin"):
    env = eval_env_spec(f"{env_name}-random-v2", source).make()
    rng = np.random.default_rng(seed)
    obs_list, term_list = [], []
    env.reset(seed=seed)
    episode = 0
    while len(obs_list) < n:
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        obs_list.append(obs)
        term_list.append(terminated)
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    return np.array(obs_list, np.float32), np.array(term_list)


@pytest.mark.parametrize("source", ["builtin", "d4rl"])  # v5 and v4: the same termination rules
@pytest.mark.parametrize("env_name", ["hopper", "walker2d", "halfcheetah"])
def test_termination_matches_env(env_name, source):
    obs, terminated = _random_policy_states(env_name, N_STATES, source=source)
    pred = termination_fn(env_name)(torch.as_tensor(obs)).numpy()
    assert len(obs) >= N_STATES
    if env_name != "halfcheetah":
        assert terminated.sum() > 50, "the sample must contain terminations to be a real test"
    np.testing.assert_array_equal(pred, terminated)


def test_termination_boundaries_hand_built():
    hop = termination_fn("hopper")
    obs = torch.zeros(4, 11)
    obs[:, 0] = torch.tensor([1.25, 0.7, 1.25, 1.25])   # z: ok, at the bound (unhealthy)
    obs[:, 1] = torch.tensor([0.0, 0.0, 0.2, 0.0])      # angle at the bound (unhealthy)
    obs[3, 5] = 100.0                                   # state at the bound (unhealthy)
    assert hop(obs).tolist() == [False, True, True, True]
    walk = termination_fn("walker2d")
    obs = torch.zeros(4, 17)
    obs[:, 0] = torch.tensor([1.25, 2.0, 0.8, 1.25])
    obs[:, 1] = torch.tensor([0.0, 0.0, 0.0, -1.0])
    assert walk(obs).tolist() == [False, True, True, True]
