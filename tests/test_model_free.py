"""The model-free baselines (CQL, TD3+BC, IQL): each loss term against its definition on hand-built
batches, the loop's model-free path (no ensemble, no rollouts, determinism, resume) and the refusal
of rollout options."""

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from state_fixtures import assert_states_equal
from typer.testing import CliRunner

from ocean_bench import OceanBenchError
from ocean_bench.agents.cql import CQL
from ocean_bench.agents.iql import IQL, expectile_loss
from ocean_bench.agents.td3bc import TD3BC
from ocean_bench.config import AgentConfig, DataSpec, RolloutConfig, RunSpec
from ocean_bench.data.dataset import Dataset
from ocean_bench.population import member_state
from ocean_bench.profiles import apply_profile
from ocean_bench.rng import AGENT_STREAM

OBS, ACT, B = 3, 2, 5


def seed_batch(seed: int = 0, n: int = B) -> dict[str, torch.Tensor]:
    """One seed's batch: (n, ...) tensors."""
    g = torch.Generator().manual_seed(seed)
    return {"observations": torch.randn(n, OBS, generator=g), "actions": torch.rand(n, ACT, generator=g) * 2 - 1,
            "rewards": torch.randn(n, generator=g), "next_observations": torch.randn(n, OBS, generator=g),
            "terminals": (torch.rand(n, generator=g) < 0.4).float()}


def batch(seed: int = 0, population: int = 1, n: int = B) -> dict[str, torch.Tensor]:
    """A population's batch: (P, n, ...) tensors, seed p's rows those of ``seed_batch(seed + 100 p)``."""
    parts = [seed_batch(seed + 100 * p, n) for p in range(population)]
    return {k: torch.stack([part[k] for part in parts]) for k in parts[0]}


def dataset(rewards: np.ndarray, timeouts: np.ndarray, obs: np.ndarray | None = None) -> Dataset:
    n = len(rewards)
    obs = np.arange(n * OBS, dtype=np.float32).reshape(n, OBS) if obs is None else obs
    return Dataset(task="hopper-medium-v2", source="builtin", observations=obs,
                   actions=np.zeros((n, ACT), np.float32), rewards=rewards.astype(np.float32),
                   next_observations=obs, terminals=np.zeros(n, np.float32), timeouts=timeouts.astype(np.float32))


def spread_dataset(n: int = 50) -> Dataset:
    """States of very different scales per dimension, episodes of different returns."""
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(n, OBS)) * [1.0, 10.0, 0.1] + [5.0, -3.0, 0.0]).astype(np.float32)
    return dataset(rng.normal(size=n), (np.arange(n) % 10 == 9).astype(np.float32), obs)


def make(algo: str, seeds, **cfg):
    agent_cls = TD3BC if algo == "td3bc" else IQL
    return agent_cls(AgentConfig(algo=algo, hidden=(32, 32), **cfg), OBS, ACT, seeds=seeds)


def train(agent, steps: range, seed_of_batch, n: int = 16) -> list[dict]:
    """``agent.update`` on steps ``steps`` (1-based); seed s's batch of step t is ``seed_batch(1000 t + s)``
    (the same whatever population s is in)."""
    out = []
    for t in steps:
        parts = [seed_batch(1000 * t + seed_of_batch(s), n) for s in agent.seeds]
        agent.set_step(t, steps.stop)
        torch.rand(3)  # the global RNG moves between steps: the update must not use it
        out.append(agent.update({k: torch.stack([part[k] for part in parts]) for k in parts[0]}))
    return out


# -- both -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ["td3bc", "iql"])
def test_a_seed_in_a_population_equals_the_seed_alone(algo):
    """Seed 2 trained among [0, 1, 2, 3] = seed 2 trained alone: the same networks at the start, the same
    (P,) losses at every step, the same state (its slice of the population's) and actions after 10
    steps, bit for bit."""
    ds = spread_dataset()
    torch.manual_seed(7)
    pop, alone = make(algo, [0, 1, 2, 3]), make(algo, [2])
    for agent in (pop, alone):
        agent.fit_dataset(ds)
    assert_states_equal(member_state(pop.state_dict(), 2, 4), alone.state_dict())
    assert not torch.equal(member_state(pop.state_dict(), 1, 4)["actor"]["net.out.weight"],
                           alone.state_dict()["actor"]["net.out.weight"])
    steps = range(1, 11)
    for info_pop, info_alone in zip(train(pop, steps, lambda s: s), train(alone, steps, lambda s: s)):
        assert info_pop.keys() == info_alone.keys()
        for k, v in info_pop.items():
            assert v.shape == (4,) and not v.requires_grad, k
            assert torch.equal(v[2:3], info_alone[k]), k
    assert_states_equal(member_state(pop.state_dict(), 2, 4), alone.state_dict())
    obs = torch.randn(4, 6, OBS)
    acts = pop.act(obs)
    assert acts.shape == (4, 6, ACT)
    assert torch.equal(acts[2:3], alone.act(obs[2:3]))


@pytest.mark.parametrize("algo", ["td3bc", "iql"])
def test_model_free_agent_is_deterministic_and_resumes_identically(algo):
    """A population trained 10 steps equals one built afresh (other global RNG state), trained 5 steps,
    checkpointed (through torch.save), loaded into a third fresh agent (statistics from fit_dataset,
    as on a resumed run) and trained 5 more: losses and final state bit for bit."""
    import io

    ds = spread_dataset()
    torch.manual_seed(1)
    ref = make(algo, [0, 5])
    ref.fit_dataset(ds)
    ref_info = train(ref, range(1, 11), lambda s: s)
    torch.manual_seed(2)
    first = make(algo, [0, 5])
    first.fit_dataset(ds)
    info = train(first, range(1, 6), lambda s: s)
    buf = io.BytesIO()
    torch.save(first.state_dict(), buf)
    buf.seek(0)
    torch.manual_seed(3)
    resumed = make(algo, [0, 5])
    resumed.fit_dataset(ds)
    resumed.load_state_dict(torch.load(buf))
    info += train(resumed, range(6, 11), lambda s: s)
    for a, b in zip(ref_info, info):
        for k in a:
            assert torch.equal(a[k], b[k]), k
    assert_states_equal(ref.state_dict(), resumed.state_dict())
    obs = torch.randn(2, 4, OBS)
    assert torch.equal(ref.act(obs), resumed.act(obs))


# -- TD3+BC -----------------------------------------------------------------------------------------
def test_td3bc_actor_loss_is_lambda_q_plus_bc_with_lambda_alpha_over_mean_abs_q():
    agent = TD3BC(AgentConfig(algo="td3bc", td3bc_alpha=2.5), OBS, ACT, seeds=[0, 1])
    b = batch(population=2)
    loss, lam = agent.actor_loss(b["observations"], b["actions"])
    assert loss.shape == lam.shape == (2,)
    pi = agent.actor(b["observations"])
    for p in range(2):  # seed p's own Q_1 and policy
        q1 = agent.critic(b["observations"], pi)[p, 0]
        assert lam[p].item() == pytest.approx(2.5 / q1.abs().mean().item(), rel=1e-6)
        expected = -lam[p] * q1.mean() + ((pi[p] - b["actions"][p]) ** 2).mean()
        assert loss[p].item() == pytest.approx(expected.item(), rel=1e-6)
    loss.sum().backward()  # lambda is a constant of the gradient
    assert not lam.requires_grad


def test_td3bc_critic_target_smooths_with_clipped_noise_from_the_seeds_generators():
    b = batch(population=2)
    obs, act, rew, nxt, done = (b[k] for k in ("observations", "actions", "rewards", "next_observations",
                                               "terminals"))
    agent = TD3BC(AgentConfig(algo="td3bc", policy_noise=0.3, noise_clip=0.5), OBS, ACT, seeds=[4, 9])
    # the noise: N(0, 0.3^2) clipped at 0.5, each seed's from its own agent stream
    noise = torch.stack([torch.randn(B, ACT, generator=torch.Generator().manual_seed(s + AGENT_STREAM))
                         for s in (4, 9)])
    noise = (0.3 * noise).clamp(-0.5, 0.5)
    assert (noise.abs() == 0.5).any() and (noise.abs() < 0.5).any()
    a_next = (agent.actor_target(nxt) + noise).clamp(-1, 1)
    y = rew + 0.99 * (1 - done) * agent.critic_target(nxt, a_next).amin(1)      # (P, B)
    q = agent.critic(obs, act)
    expected = torch.stack([((q[p] - y[p]) ** 2).mean(dim=1).sum() for p in range(2)])
    loss, q_out = agent.critic_loss(obs, act, rew, nxt, done)
    torch.testing.assert_close(loss, expected, rtol=1e-6, atol=0)
    torch.testing.assert_close(q_out, q)
    # huge noise clipped at 0: no smoothing
    agent.cfg = replace(agent.cfg, policy_noise=100.0, noise_clip=0.0)
    y0 = rew + 0.99 * (1 - done) * agent.critic_target(nxt, agent.actor_target(nxt)).amin(1)
    torch.testing.assert_close(agent.critic_loss(obs, act, rew, nxt, done)[0],
                               ((q - y0.unsqueeze(1)) ** 2).mean(2).sum(1), rtol=1e-6, atol=0)


def test_td3bc_actor_and_targets_move_every_policy_freq_steps():
    agent = TD3BC(AgentConfig(algo="td3bc"), OBS, ACT, seeds=[0, 1])
    snap = lambda m: [p.detach().clone() for p in m.parameters()]  # noqa: E731
    for step, moves in ((1, True), (2, False), (3, True)):
        actor, target = snap(agent.actor), snap(agent.critic_target)
        agent.set_step(step, 10)
        info = agent.update(batch(step, population=2))
        for p in range(2):  # every seed's actor and targets move, on the same steps
            assert any(not torch.equal(a[p], b[p]) for a, b in zip(actor, agent.actor.parameters())) == moves
            assert any(not torch.equal(a[2 * p:2 * p + 2], b[2 * p:2 * p + 2])
                       for a, b in zip(target, agent.critic_target.parameters())) == moves
        if step == 1:
            first_actor_loss = info["actor_loss"]
        if step == 2:  # no actor step: the latest actor step's loss
            assert torch.equal(info["actor_loss"], first_actor_loss)


def test_td3bc_normalises_states_by_the_dataset_mean_and_std():
    ds = spread_dataset()
    obs = ds.observations
    agent = TD3BC(AgentConfig(algo="td3bc"), OBS, ACT, seeds=[0, 1])
    assert agent.fit_dataset(ds) == {}
    x = torch.as_tensor(obs[:8]).view(2, 4, OBS)
    z = (x - torch.as_tensor(obs.mean(0))) / (torch.as_tensor(obs.std(0)) + 1e-3)
    torch.testing.assert_close(agent.act(x), agent.actor(z), rtol=1e-5, atol=1e-5)
    off = TD3BC(AgentConfig(algo="td3bc", td3bc_normalize_states=False), OBS, ACT, seeds=[0, 1])
    off.fit_dataset(ds)
    torch.testing.assert_close(off.act(x), off.actor(x))
    # the statistics are the dataset's, not part of a checkpoint (fit_dataset sets them on resume)
    assert not any("obs_" in k for k in agent.state_dict())


# -- IQL --------------------------------------------------------------------------------------------
def test_expectile_loss_weights_positive_errors_by_tau():
    u = torch.tensor([-2.0, 1.0, 0.0, 3.0])
    torch.testing.assert_close(expectile_loss(u, 0.7), torch.tensor([0.3 * 4, 0.7 * 1, 0.0, 0.7 * 9]))


def test_iql_value_loss_is_the_expectile_of_target_q_minus_v():
    agent = IQL(AgentConfig(algo="iql", iql_expectile=0.9), OBS, ACT, seeds=[0, 1])
    b = batch(population=2)
    loss = agent.value_loss(b["observations"], b["actions"])
    assert loss.shape == (2,)
    for p in range(2):
        u = agent.critic_target(b["observations"], b["actions"])[p].amin(0) - agent.value(b["observations"])[p, :, 0]
        expected = (torch.where(u > 0, 0.9, 0.1) * u ** 2).mean()
        assert loss[p].item() == pytest.approx(expected.item(), rel=1e-6)


def test_iql_critic_target_is_r_plus_gamma_v_of_next_state():
    agent = IQL(AgentConfig(algo="iql"), OBS, ACT, seeds=[0, 1])
    b = batch(population=2)
    loss, _ = agent.critic_loss(b["observations"], b["actions"], b["rewards"], b["next_observations"],
                                b["terminals"])
    assert loss.shape == (2,)
    for p in range(2):
        y = b["rewards"][p] + 0.99 * (1 - b["terminals"][p]) * agent.value(b["next_observations"])[p, :, 0]
        expected = ((agent.critic(b["observations"], b["actions"])[p] - y) ** 2).mean(dim=1).sum()
        assert loss[p].item() == pytest.approx(expected.item(), rel=1e-6)


def test_iql_actor_loss_is_advantage_weighted_bc_with_weights_clipped():
    agent = IQL(AgentConfig(algo="iql", iql_beta=3.0, iql_adv_max=100.0), OBS, ACT, seeds=[0, 1])
    b = batch(population=2)
    obs, act = b["observations"], b["actions"]
    with torch.no_grad():  # seed 1's target critics see huge advantages: its weights are clipped at 100
        agent.critic_target.net.out.bias[2:4, 0, 0] += 5.0
        agent.actor.log_std[1] = torch.tensor([0.3, -0.5])
    adv = agent.critic_target(obs, act).amin(1) - agent.value(obs)[..., 0]
    w = torch.exp(3.0 * adv).clamp(max=100.0)
    assert (w[1] == 100.0).any() and (w[0] < 100.0).all()
    torch.testing.assert_close(agent.advantage_weights(obs, act), w.detach())
    loss = agent.actor_loss(obs, act)
    assert loss.shape == (2,)
    for p in range(2):
        dist = torch.distributions.Normal(torch.tanh(agent.actor.net(obs)[p]), agent.actor.log_std[p].exp())
        expected = -(w[p] * dist.log_prob(act[p]).sum(-1)).mean()
        assert loss[p].item() == pytest.approx(expected.item(), rel=1e-5)


def test_iql_scales_rewards_by_1000_over_the_return_range():
    # episodes of returns 3, 10 and 1 (the last one unfinished): scale 1000 / 9
    rewards = np.array([1.0, 2.0, 4.0, 6.0, 0.5, 0.5])
    timeouts = np.array([0, 1, 0, 1, 0, 0])
    agent = IQL(AgentConfig(algo="iql"), OBS, ACT, seeds=[0, 1])
    assert agent.fit_dataset(dataset(rewards, timeouts)) == {"reward_scale": pytest.approx(1000 / 9)}
    off = IQL(AgentConfig(algo="iql", iql_reward_scaling=False), OBS, ACT)
    assert off.fit_dataset(dataset(rewards, timeouts)) == {"reward_scale": 1.0}
    with pytest.raises(OceanBenchError, match="different returns"):
        agent.fit_dataset(dataset(np.ones(4), np.array([0, 0, 0, 1])))
    # the critics' targets use the scaled rewards: their loss equals that of rewards 1000 / 9 as large
    b = batch(population=2)
    ref = copy.deepcopy(agent)
    info = agent.update(b)
    scaled = dict(b, rewards=b["rewards"] * (1000 / 9))
    ref.reward_scale = 1.0
    torch.testing.assert_close(info["critic_loss"], ref.update(scaled)["critic_loss"])


# -- CQL --------------------------------------------------------------------------------------------
def population_batch(seeds=(0, 1)) -> dict[str, torch.Tensor]:
    """(P, B, ...): :func:`seed_batch` of each seed stacked on the population axis."""
    parts = [seed_batch(s) for s in seeds]
    return {k: torch.stack([b[k] for b in parts]) for k in parts[0]}


def test_cql_conservative_term_is_the_logsumexp_over_proposals_minus_the_data_q():
    """beta * (E_s[T logsumexp_a Q(s, a) / T] - E_D[Q(s, a)]) with the importance-sampled soft max:
    per (state, repeat), over pi(.|s), pi(.|s') (valued at s) and U[-1, 1], each corrected by its
    log-density; mean over repeats; every row of the batch (all real) is a state of rho. Two seeds,
    each its own networks, batch and draws: (P,) losses."""
    R, T, beta = 2, 1.0, 5.0
    agent = CQL(AgentConfig(algo="cql", num_repeat_actions=R, cql_temperature=T), OBS, ACT, cql_weight=beta,
                seeds=(0, 1))
    b = population_batch()
    obs, nxt = b["observations"], b["next_observations"]
    state = agent.rng.get_state()
    loss, info = agent.critic_loss(b)
    agent.rng.set_state(state)  # the same draws, in the loss's order: the backup's action, then the proposals
    with torch.no_grad():
        next_a, _, _ = agent.actor(nxt, agent.rng)
        y = b["rewards"] + 0.99 * (1 - b["terminals"]) * agent.critic_target(nxt, next_a).amin(1)
        s = obs.repeat_interleave(R, 1)
        a_pi, lp_pi, _ = agent.actor(s, agent.rng)
        a_nx, lp_nx, _ = agent.actor(nxt.repeat_interleave(R, 1), agent.rng)
        a_u = agent.rng.rand(B * R, ACT) * 2 - 1
        q = agent.critic(b["observations"], b["actions"])                     # (P, 2, B)
        lse = []
        for j in range(2):
            vals = torch.stack([agent.critic(s, a_pi)[:, j] - lp_pi, agent.critic(s, a_nx)[:, j] - lp_nx,
                                agent.critic(s, a_u)[:, j] - ACT * math.log(0.5)], dim=2)  # (P, B * R, 3)
            lse.append((T * torch.logsumexp(vals / T, dim=2)).view(2, B, R).mean(2).mean(1))
        gap = torch.stack(lse, dim=1) - q.mean(2)                              # (P, 2)
        expected = ((q - y.unsqueeze(1)) ** 2).mean(2).sum(1) + beta * gap.sum(1)
    assert loss.shape == info["cql_gap"].shape == (2,)
    torch.testing.assert_close(info["cql_gap"], gap.mean(1), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-6)


def test_cql_defaults_are_offlinerl_kits_run_cql():
    from ocean_bench.train import resolved_settings

    spec = RunSpec(agent=AgentConfig(algo="cql"), data=DataSpec(task="hopper-medium-v2"))
    s = resolved_settings(spec)
    assert s["cql_weight"] == 5.0 and s["real_ratio"] == 1.0 and s["actor_lr_schedule"] == "constant"
    agent = CQL(spec.agent, OBS, ACT, cql_weight=5.0)
    assert [m.weight.shape[-1] for m in agent.critic.net.hidden] == [256, 256, 256]
    assert [m.weight.shape[-1] for m in agent.actor.net.hidden] == [256, 256, 256]
    assert agent.fit_dataset(dataset(np.zeros(4), np.zeros(4))) == {}
    assert apply_profile(spec, "paper").total_steps == 1_000_000


@pytest.mark.parametrize("lagrange", [False, True])
def test_cql_seed_trains_the_same_alone_and_among_companions(lagrange):
    """Seed 2 of the population [0, 1, 2, 3] equals seed 2 alone bit for bit (losses, state)."""
    from test_combo import companion_independence

    cfg = AgentConfig(algo="cql", cql_hidden=(16, 16), num_repeat_actions=3, cql_lagrange=lagrange,
                      cql_target_gap=1.0)
    companion_independence(lambda seeds: CQL(cfg, OBS, ACT, cql_weight=5.0, seeds=seeds))  # test_combo's OBS, ACT


# -- the loop, configs ------------------------------------------------------------------------------
@pytest.mark.parametrize("change", [
    {"rollout": RolloutConfig(strategy="ocean")},
    {"rollout": RolloutConfig(delta=0.1)},
    {"agent": AgentConfig(algo="td3bc", rollout_length=5)},
    {"agent": AgentConfig(algo="td3bc", penalty_coef=1.0)},
    {"agent": AgentConfig(algo="td3bc", real_ratio=0.5)},
])
def test_rollout_options_are_refused_for_model_free_algorithms(change):
    parts = {"agent": AgentConfig(algo="td3bc"), **change}
    with pytest.raises(OceanBenchError, match="td3bc is model-free") as exc:
        RunSpec(**parts)
    assert "\n" not in str(exc.value)


def test_profiles_give_model_free_specs_none_of_the_model_loop_fields():
    from ocean_bench.profiles import PROFILES

    for profile in PROFILES:
        for algo in ("cql", "td3bc", "iql"):
            spec = apply_profile(RunSpec(agent=AgentConfig(algo=algo)), profile)
            assert spec.agent.rollout_freq is None and spec.rollout_name == "none"
            assert f"-{algo}-none-s0-" in spec.run_id


def test_cli_refuses_a_rollout_for_a_model_free_run(tmp_path):
    from ocean_bench.cli import app

    res = CliRunner().invoke(app, ["run", "single", "--algo", "iql", "--rollout", "ocean", "--results",
                                   str(tmp_path)])
    assert res.exit_code == 2
    assert "iql is model-free" in res.output and len(res.output.strip().splitlines()) == 1


def test_table1_has_the_baselines_as_a_block_of_its_nine_tasks():
    from ocean_bench.suites import filter_specs, load_suite

    specs = load_suite("table1").specs
    for algo in ("cql", "td3bc", "iql"):
        mine = filter_specs(specs, [f"algo={algo}"])
        assert len(mine) == 9 * 8 and {sp.total_steps for sp in mine} == {1_000_000}
        assert len({sp.data.task for sp in mine}) == 9


def tiny_model_free(algo: str) -> RunSpec:
    """A test-profile run with small networks (the loop, not the learning, is under test)."""
    agent = AgentConfig(algo=algo, hidden=(64, 64), cql_hidden=(64, 64), num_repeat_actions=2)
    return apply_profile(RunSpec(data=DataSpec(task="hopper-random-v2", size=4000), agent=agent, suite="test"),
                         "test")


@pytest.fixture
def no_model(monkeypatch):
    """The loop may neither train/load an ensemble nor build a rollout strategy."""
    import ocean_bench.train as train

    def refuse(*args, **kwargs):
        raise AssertionError("a model-free run touched the dynamics model or a rollout")

    monkeypatch.setattr(train, "get_ensemble", refuse)
    monkeypatch.setattr(train, "make_rollout", refuse)


@pytest.mark.parametrize("algo", [pytest.param("cql", marks=pytest.mark.slow), "td3bc",
                                  pytest.param("iql", marks=pytest.mark.slow)])
def test_model_free_run_is_deterministic_and_resumes_identically(tmp_path, no_model, algo):
    import pandas as pd
    from test_end_to_end import assert_resumes_identically

    from ocean_bench.store import read_manifest

    spec = replace(tiny_model_free(algo), total_steps=300, eval_every=100)
    # two runs of the spec, one interrupted and resumed: the same rows (so also deterministic)
    assert_resumes_identically(spec, tmp_path)
    df = pd.read_parquet(tmp_path / "full")
    assert (df["rollout"] == "none").all() and df["dynamics_holdout_mse"].isna().all()
    assert df["rollout_transitions"].isna().all() and np.isfinite(df["critic_loss"]).all()
    man = read_manifest(tmp_path / "full", "test", spec.run_id)
    assert man["dynamics"] is None and man["settings"]["rollout_length"] == 0
    if algo == "iql":
        assert man["settings"]["reward_scale"] > 0


@pytest.mark.slow
def test_td3bc_learns_hopper_medium_clearly_above_random(tmp_path):
    """2000 steps on 20k built-in hopper-medium-v2 transitions (data normalized score ~32; a random policy
    scores ~1): measured 27-32 at steps 1000-2000 (~30 s on one core once the data are cached)."""
    from ocean_bench.train import run

    spec = RunSpec(data=DataSpec(task="hopper-medium-v2", size=20_000), agent=AgentConfig(algo="td3bc"),
                   suite="test", profile="test", total_steps=2000, eval_every=1000, eval_episodes=3,
                   final_eval_episodes=5, tail_evals=1)
    df = run(spec, tmp_path)
    assert df["normalized_score_mean"].iloc[-1] > 10


def test_cost_estimate_and_dry_run_show_the_baselines_separately(monkeypatch):
    """A baseline's estimate is its gradient steps at its own measured rate (no model rows); the
    dry run prints each baseline's runs, steps and hours on a line of its own."""
    from ocean_bench import estimate
    from ocean_bench.cli import app

    rates = {"sac_steps_per_s": 100.0, "sac_bf16_steps_per_s": 200.0, "combo_steps_per_s": 10.0,
             "combo_bf16_steps_per_s": 20.0, "dynamics_steps_per_s": 50.0, "dynamics_bf16_steps_per_s": 100.0,
             "model_rows_per_s": 1e5, "model_rows_bf16_per_s": 4e5, "cql_steps_per_s": 4.0,
             "td3bc_steps_per_s": 100.0, "iql_steps_per_s": 50.0}
    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: rates)
    for algo, rate in (("cql", 4.0), ("td3bc", 100.0), ("iql", 50.0)):
        spec = RunSpec(agent=AgentConfig(algo=algo), total_steps=10_000)
        assert estimate.estimate_seconds(spec) == pytest.approx(10_000 / rate)
    res = CliRunner().invoke(app, ["run", "suite", "table1", "--dry-run", "--only", "algo=iql", "--seeds", "1"],
                             env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    hours = 9 * 1_000_000 / 50.0 / 3600
    assert f"of which iql (model-free baseline): 9 runs, 9,000,000 gradient steps, {hours:.1f} CPU-hours" in res.output
