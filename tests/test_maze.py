"""maze2d-umaze-v1: the point-mass env against D4RL's facts, the controller's data, the D4RL and
Minari readers' common convention, the never-ending termination, Figure 1's geometry and rollouts,
and the maze's bad inputs."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import mujoco
import numpy as np
import pytest
import torch

from ocean_bench import OceanBenchError, maze
from ocean_bench.data.d4rl import d4rl_filename, read_d4rl
from ocean_bench.data.minari import read_minari
from ocean_bench.data.tasks import all_task_names, get_task, task_hparams
from ocean_bench.envs import eval_env_spec, termination_fn

TASK = "maze2d-umaze-v1"


def test_the_task_and_its_settings():
    info = get_task(TASK)
    assert TASK in all_task_names()
    assert (info.env, info.obs_dim, info.act_dim, info.ref_min, info.ref_max) == ("maze2d", 4, 2, 23.85, 161.86)
    assert d4rl_filename(TASK) == "maze2d-umaze-sparse-v1.hdf5"
    from ocean_bench.data.fetch import d4rl_url

    assert d4rl_url(TASK) == "http://rail.eecs.berkeley.edu/datasets/offline_rl/maze2d/maze2d-umaze-sparse-v1.hdf5"
    hp = task_hparams(TASK)
    assert (hp.mopo_rollout_length, hp.mopo_penalty_coef, hp.source_task) == (5, 1.0, TASK)


def test_model_has_d4rls_physics_and_walls():
    sim = maze.PointMaze()
    m = sim.model
    assert m.opt.timestep == 0.01 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert list(m.dof_damping) == [1.0, 1.0] and list(m.actuator_gear[:, 0]) == [100.0, 100.0]
    ball = m.geom("particle_geom")
    assert ball.size[0] == pytest.approx(0.1)
    assert m.body("particle").mass[0] == pytest.approx(1000 * 4 / 3 * np.pi * 0.1 ** 3)
    assert list(m.body("particle").pos[:2]) == [1.2, 1.2]
    walls = [g for g in range(m.ngeom) if m.geom(g).name.startswith("wall_")]
    assert len(walls) == 25 - 7 and len(maze.cells()) == 7
    # wall cell (0, 1) covers [-0.7, 0.3] x [0.3, 1.3] in observation coordinates
    assert list(m.geom("wall_0_1").pos[:2] - m.body("particle").pos[:2]) == pytest.approx([-0.2, 0.8])
    assert list(maze.cell_of(np.array([[0.29, 0.31], [0.31, 1.29]]))[:, 0]) == [0, 1]
    assert maze.in_world(np.array([[1.0, 1.0], [2.0, 1.0], [5.0, 1.0], [2.0, 3.0]])).tolist() == [True, False,
                                                                                               False, True]


def test_env_resets_in_a_free_cell_rewards_the_goal_and_never_ends():
    env = eval_env_spec(TASK, "builtin").make()
    obs, _ = env.reset(seed=3)
    assert obs.shape == (4,) and maze.in_world(obs[None, :2]).all()
    env.unwrapped.sim.reset_to(np.array([1.3, 1.0]), np.zeros(2))
    _, r, term, trunc, _ = env.step(np.zeros(2))
    assert (r, term, trunc) == (1.0, False, False)
    env.unwrapped.sim.reset_to(np.array([3.0, 3.0]), np.zeros(2))
    steps = 1
    while True:
        obs, r, term, trunc, _ = env.step(np.array([-1.0, -1.0]))
        steps += 1
        assert not term and maze.in_world(obs[None, :2]).all()  # the walls hold it
        assert np.all(np.abs(obs[2:]) <= maze.MAX_SPEED + 0.5)
        if trunc:
            break
    assert steps == maze.EPISODE_STEPS
    for rule in ("env", "offlinerl_kit"):
        assert not termination_fn("maze2d", rule)(torch.full((5, 4), 1e6)).any()


def test_controller_data_stay_out_of_walls_switch_goals_at_timeouts_and_reward_the_goal():
    d = maze.generate(6000, seed=1)
    obs, nxt, goals, tout = d["observations"], d["next_observations"], d["goals"], d["timeouts"]
    assert maze.in_world(obs[:, :2]).all() and maze.in_world(nxt[:, :2]).all()
    np.testing.assert_array_equal(obs[1:], nxt[:-1])  # one continuous run, no reset
    changed = np.any(goals[1:] != goals[:-1], axis=1)
    np.testing.assert_array_equal(changed, tout[:-1])  # a new goal right after each timeout, never else
    assert tout.sum() > 10 and not d["terminals"].any()
    ends = np.flatnonzero(tout)
    assert np.diff(np.concatenate([[-1], ends])).max() <= maze.EPISODE_STEPS
    # each segment ends at its goal (reached) or at the 300-step limit
    for end, length in zip(ends, np.diff(np.concatenate([[-1], ends]))):
        assert length == maze.EPISODE_STEPS or np.linalg.norm(nxt[end, :2] - np.round(goals[end])) < 0.3
    expected = (np.linalg.norm(obs[:, :2] - np.array([1.0, 1.0]), axis=1) <= 0.5).astype(np.float32)
    np.testing.assert_array_equal(d["rewards"], expected)  # against (1, 1), of the current observation
    assert 0 < d["rewards"].mean() < 1
    assert all(n > 0 for n in maze.cell_counts(obs[:, :2]).values())
    assert np.abs(d["actions"]).max() <= 1.0


def test_reference_returns_are_random_below_controller():
    r, c = maze.reference_returns("random", 3), maze.reference_returns("controller", 3)
    assert c.min() > 100 and r.max() <= 300 and r.mean() < c.mean()


def _gr_from_d4rl(obs: np.ndarray, act: np.ndarray):
    """The inverse of maze.from_gymnasium_robotics, to write a Minari file of known D4RL states."""
    o = np.stack([obs[:, 1] - 1.8, 1.8 - obs[:, 0], obs[:, 3], -obs[:, 2]], axis=1)
    return o, np.stack([act[:, 1], -act[:, 0]], axis=1)


def write_d4rl_maze(path, d: dict, obs_dim: int = 4, infos: bool = True) -> None:
    with h5py.File(path, "w") as f:
        obs = d["observations"] if obs_dim == 4 else np.zeros((len(d["observations"]), obs_dim), np.float32)
        f["observations"], f["actions"], f["rewards"] = obs, d["actions"], d["rewards"]
        f["terminals"], f["timeouts"] = d["terminals"], d["timeouts"]
        if infos:
            f["infos/goal"] = d["goals"]
            f["infos/qpos"], f["infos/qvel"] = d["observations"][:, :2], d["observations"][:, 2:]


def write_minari_maze(root, d: dict, env_id: str = "PointMaze_UMaze-v3", dataset_id: str = "D4RL/pointmaze/umaze-v2",
                      maze_map=None) -> None:
    data = root / "D4RL" / "pointmaze" / "umaze-v2" / "data"
    data.mkdir(parents=True)
    ends = np.flatnonzero(d["timeouts"])
    with h5py.File(data / "main_data.hdf5", "w") as f:
        start = 0
        for k, end in enumerate(ends):
            sl = slice(start, end + 1)
            obs = np.concatenate([d["observations"][sl], d["next_observations"][end:end + 1]])
            o, a = _gr_from_d4rl(obs.astype(np.float64), d["actions"][sl])
            g = f.create_group(f"episode_{k}")
            g["observations/observation"] = o
            g["observations/achieved_goal"] = o[:, :2]
            g["observations/desired_goal"] = np.zeros((len(o), 2))
            g["actions"], g["rewards"] = a, d["rewards"][sl].astype(np.float64)
            g["terminations"], g["truncations"] = np.zeros(end + 1 - start, bool), np.zeros(end + 1 - start, bool)
            start = end + 1
    kwargs = {"maze_map": maze_map} if maze_map is not None else {}
    meta = {"total_episodes": len(ends), "data_format": "hdf5", "dataset_id": dataset_id,
            "env_spec": json.dumps({"id": env_id, "kwargs": kwargs}), "ref_min_score": 23.85, "ref_max_score": 161.86}
    (data / "metadata.json").write_text(json.dumps(meta))


def test_d4rl_and_minari_files_read_into_one_convention(tmp_path, monkeypatch):
    d = maze.generate(2000, seed=2)
    write_d4rl_maze(tmp_path / "maze.hdf5", d)
    a = read_d4rl(tmp_path / "maze.hdf5", TASK)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    write_minari_maze(tmp_path / "minari", d)
    b = read_minari(TASK)
    # D4RL's qlearning rule drops the goal-switch rows; Minari keeps every step: compare the kept rows
    keep = ~d["timeouts"][:-1]
    np.testing.assert_allclose(a.observations, d["observations"][:-1][keep])
    np.testing.assert_allclose(b.observations, d["observations"][: len(b)], atol=1e-6)
    np.testing.assert_allclose(b.actions, d["actions"][: len(b)], atol=1e-6)
    # a known point: Gymnasium-Robotics' centre of cell (1, 1), (-1, 1), is D4RL's (0.8, 0.8); the goal
    # (1, 1) is Gymnasium-Robotics' (-0.8, 0.8)
    pts = maze.from_gymnasium_robotics(np.array([[-1.0, 1.0, 0.0, 0.0], [-0.8, 0.8, 1.0, 2.0]]))
    np.testing.assert_allclose(pts, [[0.8, 0.8, 0.0, 0.0], [1.0, 1.0, -2.0, 1.0]])
    assert maze.cell_of(pts[:1, :2]).tolist() == [[1, 1]]
    assert eval_env_spec(TASK, "minari").env_id == eval_env_spec(TASK, "d4rl").env_id == maze.ENV_ID


def test_bad_maze_files_are_refused_with_one_line(tmp_path, monkeypatch):
    d = maze.generate(500, seed=3)
    write_d4rl_maze(tmp_path / "wide.hdf5", d, obs_dim=5)
    with pytest.raises(OceanBenchError, match=r"observations has shape \(500, 5\), expected \(500, 4\)"):
        read_d4rl(tmp_path / "wide.hdf5", TASK)
    write_d4rl_maze(tmp_path / "bare.hdf5", d, infos=False)
    with pytest.raises(OceanBenchError, match="missing keys infos/goal, infos/qpos, infos/qvel"):
        read_d4rl(tmp_path / "bare.hdf5", TASK)
    for name, needle in (("wide.hdf5", "expected (500, 4)"), ("bare.hdf5", "missing keys infos/goal")):
        folder = tmp_path / f"d4rl-{name}"
        folder.mkdir()
        (tmp_path / name).rename(folder / d4rl_filename(TASK))
        res = subprocess.run([sys.executable, "-m", "ocean_bench.cli", "run", "single", "--task", TASK, "--source",
                              "d4rl", "--profile", "test", "--results", str(tmp_path / "results")],
                             capture_output=True, text=True, env={**__import__("os").environ,
                                                                 "D4RL_DATASET_DIR": str(folder)})
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and needle in res.stderr
        assert not (tmp_path / "results").exists()
    medium = [[1] * 8] + [[1, 0, 0, 1, 1, 0, 0, 1]] * 6 + [[1] * 8]
    for i, kwargs in enumerate(({"env_id": "PointMaze_Medium-v3"}, {"maze_map": medium},
                                {"dataset_id": "D4RL/pointmaze/large-v2"})):
        root = tmp_path / f"m{i}"
        monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
        write_minari_maze(root, d, **kwargs)
        with pytest.raises(OceanBenchError, match="not the U-maze of maze2d-umaze-v1"):
            read_minari(TASK)
        res = subprocess.run([sys.executable, "-m", "ocean_bench.cli", "data", "info", TASK, "--source", "minari"],
                             capture_output=True, text=True, env={**__import__("os").environ,
                                                                 "MINARI_DATASETS_PATH": str(root)})
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
        assert "not the U-maze" in res.stderr


def test_figure_geometry():
    assert len(maze.reachable_squares()) == 112  # 7 cells x 16 squares the centre can reach
    assert maze.square_coverage(np.zeros((0, 2))) == 0.0
    grid = np.stack(np.meshgrid(np.arange(-0.7, 4.3, 0.02), np.arange(-0.7, 4.3, 0.02)), -1).reshape(-1, 2)
    assert maze.square_coverage(grid) == 1.0
    regions = maze.region_of(np.array([[1.0, 1.0], [0.9, 3.0], [2.0, 3.0], [3.0, 1.0], [2.0, 1.0], [9.0, 9.0]]))
    assert regions.tolist() == ["goal_arm", "goal_arm", "bridge", "opposite_arm", "outside", "outside"]


def test_random_actions_cover_more_squares_than_always_pushing_one_way():
    rng = np.random.default_rng(0)
    starts = maze.generate(4000, seed=4)["observations"][rng.integers(4000, size=200)]
    sim = maze.PointMaze()

    def visited(policy) -> float:
        pts = []
        for s in starts:
            sim.reset_to(s[:2].astype(np.float64), s[2:].astype(np.float64))
            for _ in range(50):
                pts.append(sim.step(policy())[:2])
        return maze.square_coverage(np.array(pts))

    random, push = visited(lambda: rng.uniform(-1, 1, 2)), visited(lambda: np.array([1.0, 0.0]))
    assert random > push + 0.2
