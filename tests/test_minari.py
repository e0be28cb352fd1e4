"""Minari reader: on-disk layout, transitions, episode flags, validation, id mapping."""

import json

import h5py
import numpy as np
import pytest
from h5_fixtures import d4rl_arrays, minari_episodes, write_d4rl, write_minari

from ocean_bench import OceanBenchError
from ocean_bench.config import DataSpec
from ocean_bench.data import load_dataset
from ocean_bench.data.d4rl import d4rl_path
from ocean_bench.data.minari import (
    load_minari,
    minari_data_dir,
    minari_id,
    minari_present,
    minari_root,
    summarize_minari,
)
from ocean_bench.data.tasks import all_task_names

TASK = "hopper-medium-v2"


@pytest.fixture
def minari_home(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    return root


def test_ids_and_paths(minari_home, monkeypatch):
    assert minari_id("hopper-medium-replay-v2") == "mujoco/hopper/medium-replay-v0"
    assert minari_id("halfcheetah-expert-v2") == "mujoco/halfcheetah/expert-v0"
    assert minari_id("walker2d-medium-expert-v2") == "mujoco/walker2d/medium-expert-v0"
    assert len({minari_id(t) for t in all_task_names()}) == 16  # 15 MuJoCo tasks and the maze
    assert minari_data_dir(TASK) == minari_home / "mujoco" / "hopper" / "medium-v0" / "data"
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    monkeypatch.setenv("HOME", "/home/someone")
    assert str(minari_root()) == "/home/someone/.minari/datasets"


def test_transitions_are_every_step_of_every_episode(minari_home):
    eps = minari_episodes()  # 6 terminated, 8 truncated, 4 cut (neither flag)
    write_minari(minari_home, minari_id(TASK), eps)
    assert minari_present(TASK)
    ds = load_minari(TASK)
    assert ds.source == "minari" and len(ds) == 18
    np.testing.assert_array_equal(ds.observations,
                                  np.concatenate([e["observations"][:-1] for e in eps]).astype(np.float32))
    np.testing.assert_array_equal(ds.next_observations,
                                  np.concatenate([e["observations"][1:] for e in eps]).astype(np.float32))
    np.testing.assert_array_equal(ds.actions, np.concatenate([e["actions"] for e in eps]))
    np.testing.assert_array_equal(ds.rewards, np.concatenate([e["rewards"] for e in eps]).astype(np.float32))
    assert ds.observations.dtype == np.float32 and ds.rewards.dtype == np.float32
    assert np.flatnonzero(ds.terminals).tolist() == [5]
    assert np.flatnonzero(ds.timeouts).tolist() == [13, 17]  # truncated, and the cut episode's last step
    np.testing.assert_allclose(ds.episode_returns(), [e["rewards"].astype(np.float32).sum() for e in eps], rtol=1e-6)
    assert ds.meta["dataset_id"] == "mujoco/hopper/medium-v0" and ds.meta["episodes"] == 3
    s = summarize_minari(TASK)
    assert s.transitions == len(ds) and s.episodes == 3
    np.testing.assert_allclose(s.returns, ds.episode_returns())


def test_episodes_are_read_in_id_order(minari_home):
    eps = minari_episodes(episodes=[(3, "terminated")] * 12)
    write_minari(minari_home, minari_id(TASK), eps)  # episode_10 sorts before episode_2 as text
    ds = load_minari(TASK)
    np.testing.assert_array_equal(ds.rewards, np.concatenate([e["rewards"] for e in eps]).astype(np.float32))


def test_load_dataset_minari_and_auto_preference(minari_home):
    write_minari(minari_home, minari_id(TASK), minari_episodes())
    assert load_dataset(DataSpec(task=TASK, source="minari")).source == "minari"
    assert load_dataset(DataSpec(task=TASK, source="auto")).source == "minari"
    write_d4rl(d4rl_path(TASK), d4rl_arrays())
    assert load_dataset(DataSpec(task=TASK, source="auto")).source == "d4rl"  # the real D4RL file wins


def _one_line_error(match, name="main_data.hdf5"):
    with pytest.raises(OceanBenchError) as info:
        load_minari(TASK)
    msg = str(info.value)
    assert "\n" not in msg and name in msg and match in msg, msg
    return msg


def test_absent_dataset(minari_home):
    assert not minari_present(TASK)
    _one_line_error("Minari dataset not found", name="medium-v0")


def test_missing_metadata_and_main_file(minari_home):
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    (data / "metadata.json").unlink()
    _one_line_error("missing", name="metadata.json")
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    (data / "main_data.hdf5").unlink()
    _one_line_error("missing")


def test_bad_metadata(minari_home):
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    (data / "metadata.json").write_text("{not json")
    _one_line_error("unreadable JSON", name="metadata.json")
    write_minari(minari_home, minari_id(TASK), minari_episodes(), {"data_format": "arrow"})
    _one_line_error("data_format is 'arrow'", name="metadata.json")
    write_minari(minari_home, minari_id(TASK), minari_episodes(), {"total_episodes": 5})
    _one_line_error("holds 3 episodes, metadata.json says total_episodes = 5")


@pytest.mark.parametrize("fraction", [0.2, 0.6, 0.97])
def test_truncated_file(minari_home, fraction):
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    path = data / "main_data.hdf5"
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * fraction)])
    _one_line_error("truncated or corrupt")


def test_garbage_bytes(minari_home):
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    (data / "main_data.hdf5").write_bytes(np.random.default_rng(0).bytes(2048))
    _one_line_error("not a readable HDF5 file")


@pytest.mark.parametrize("key", ["observations", "actions", "rewards", "terminations", "truncations"])
def test_missing_key(minari_home, key):
    eps = minari_episodes()
    eps[1].pop(key)
    write_minari(minari_home, minari_id(TASK), eps)
    _one_line_error(f"episode_1: missing key {key}")


@pytest.mark.parametrize("key,change,match", [
    ("observations", lambda a: a[:-1], "observations has shape (8, 11), expected (9, 11)"),
    ("observations", lambda a: a[:, :5], "observations has shape (9, 5), expected (9, 11) for hopper"),
    ("rewards", lambda a: a[:-2], "rewards has shape (6,), expected (8,)"),
    ("terminations", lambda a: np.stack([a, a], 1), "terminations has shape (8, 2)"),
])
def test_shape_mismatch(minari_home, key, change, match):
    eps = minari_episodes()
    eps[1][key] = change(eps[1][key])
    write_minari(minari_home, minari_id(TASK), eps)
    _one_line_error(f"episode_1: shape mismatch: {match}")


def test_dict_observation_space_is_refused(minari_home):
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    with h5py.File(data / "main_data.hdf5", "a") as f:
        obs = f["episode_0/observations"][()]
        del f["episode_0/observations"]
        f["episode_0/observations/state"] = obs
    _one_line_error("episode_0: observations is a group")


@pytest.mark.parametrize("key,step,count,first", [
    ("observations", 2, 2, 1),  # observation 2 is the successor of step 1 and the state of step 2
    ("actions", 3, 1, 3),
    ("rewards", 0, 1, 0),
])
def test_nan_steps(minari_home, key, step, count, first):
    eps = minari_episodes()
    arr = eps[2][key].astype(np.float64 if key != "actions" else np.float32)
    if arr.ndim == 2:
        arr[step, 0] = np.nan
    else:
        arr[step] = np.inf
    eps[2][key] = arr
    write_minari(minari_home, minari_id(TASK), eps)
    _one_line_error(f"episode_2: NaN/inf in {count} of 4 steps (first: step {first})")


def test_metadata_file_matches_minari_defaults(minari_home):
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    meta = json.loads((data / "metadata.json").read_text())
    assert meta["data_format"] == "hdf5" and meta["total_episodes"] == 3 and meta["total_steps"] == 18


def test_reads_a_dataset_written_by_minari_itself(minari_home):
    """Cross-check against the real package when it is installed (not a dependency)."""
    minari = pytest.importorskip("minari")
    gym = pytest.importorskip("gymnasium")
    from minari.data_collector import EpisodeBuffer

    env = gym.make("Hopper-v5", max_episode_steps=20)
    buffers = []
    for k in range(3):
        obs, _ = env.reset(seed=k)
        rec = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}
        rng = np.random.default_rng(k)
        while True:
            a = rng.uniform(-1, 1, 3).astype(np.float32)
            obs, r, term, trunc, _ = env.step(a)
            for key, v in zip(("observations", "actions", "rewards", "terminations", "truncations"),
                              (obs, a, r, term, trunc)):
                rec[key].append(v)
            if term or trunc:
                break
        buffers.append(EpisodeBuffer(id=k, seed=k, infos={}, **{key: np.array(v) for key, v in rec.items()}))
    minari.create_dataset_from_buffers(dataset_id=minari_id(TASK), buffer=buffers, env=env, algorithm_name="random",
                                       author="t", author_email="t@t", code_permalink="t", description="test")
    ds = load_minari(TASK)
    ref = minari.load_dataset(minari_id(TASK))
    eps = list(ref.iterate_episodes())
    assert len(ds) == ref.total_steps
    np.testing.assert_allclose(ds.next_observations, np.concatenate([e.observations[1:] for e in eps]), rtol=1e-6)
    np.testing.assert_array_equal(ds.terminals, np.concatenate([e.terminations for e in eps]))
    np.testing.assert_allclose(ds.episode_returns(), [e.rewards.sum() for e in eps], rtol=1e-5)


@pytest.mark.parametrize("env_spec, expected", [
    (json.dumps({"id": "Hopper-v4", "kwargs": {"ctrl_cost_weight": 0.002}}),  # Minari writes a JSON string
     {"id": "Hopper-v4", "kwargs": {"ctrl_cost_weight": 0.002}}),
    ({"id": "Hopper-v5", "max_episode_steps": 1000}, {"id": "Hopper-v5", "kwargs": {}}),  # an object, no kwargs
    ("{not json", None),
    (json.dumps({"max_episode_steps": 1000}), None),  # no id
])
def test_env_spec_of_the_metadata_is_read(minari_home, env_spec, expected):
    write_minari(minari_home, minari_id(TASK), minari_episodes(), meta_overrides={"env_spec": env_spec})
    assert load_minari(TASK).meta["env_spec"] == expected


def test_env_spec_absent_is_none(minari_home):
    data = write_minari(minari_home, minari_id(TASK), minari_episodes())
    meta = json.loads((data / "metadata.json").read_text())
    del meta["env_spec"]
    (data / "metadata.json").write_text(json.dumps(meta))
    assert load_minari(TASK).meta["env_spec"] is None
