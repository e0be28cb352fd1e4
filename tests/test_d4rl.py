"""D4RL HDF5 reader (qlearning_dataset rule, validation) and the resumable downloader."""

import h5py
import numpy as np
import pytest
from h5_fixtures import (
    FileServer,
    closed_port_url,
    d4rl_arrays,
    qlearning_reference,
    reference_episode_returns,
    write_d4rl,
)

from ocean_bench import OceanBenchError
from ocean_bench.config import DataSpec
from ocean_bench.data import SOURCES, load_dataset
from ocean_bench.data.d4rl import d4rl_dir, d4rl_filename, d4rl_path, load_d4rl, read_d4rl, summarize_d4rl
from ocean_bench.data.fetch import d4rl_url, fetch_d4rl
from ocean_bench.data.tasks import all_task_names

TASK = "hopper-medium-replay-v2"
EDGY = [(1, "timeout"), (4, "terminal"), (1, "timeout"), (2, "timeout"), (5, "timeout"), (3, "terminal")]


@pytest.fixture
def d4rl_home(tmp_path, monkeypatch):
    d = tmp_path / "d4rl"
    monkeypatch.setenv("D4RL_DATASET_DIR", str(d))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    return d


def test_file_names_follow_d4rl(d4rl_home, monkeypatch):
    assert d4rl_filename("hopper-medium-replay-v2") == "hopper_medium_replay-v2.hdf5"
    assert d4rl_filename("halfcheetah-medium-expert-v2") == "halfcheetah_medium_expert-v2.hdf5"
    assert d4rl_filename("walker2d-random-v2") == "walker2d_random-v2.hdf5"
    assert len({d4rl_filename(t) for t in all_task_names()}) == 16  # 15 MuJoCo tasks and the maze
    assert d4rl_path(TASK) == d4rl_home / "hopper_medium_replay-v2.hdf5"
    assert d4rl_url(TASK) == ("http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2/"
                              "hopper_medium_replay-v2.hdf5")
    monkeypatch.delenv("D4RL_DATASET_DIR")
    monkeypatch.setenv("HOME", "/home/someone")
    assert str(d4rl_dir()) == "/home/someone/.d4rl/datasets"


@pytest.mark.parametrize("episodes", [None, EDGY], ids=["mixed", "one-step-timeouts"])
@pytest.mark.parametrize("with_next", [True, False], ids=["next_observations", "old-file"])
def test_transitions_match_qlearning_dataset(d4rl_home, episodes, with_next):
    arrays = d4rl_arrays(episodes=episodes) if episodes else d4rl_arrays()
    if not with_next:
        arrays.pop("next_observations")
    write_d4rl(d4rl_path(TASK), arrays)
    ds = load_d4rl(TASK)
    ref = qlearning_reference(arrays if with_next else {**arrays, "next_observations": None}, use_next=with_next)
    assert ds.source == "d4rl" and ds.task == TASK
    for key in ("observations", "actions", "next_observations", "rewards", "terminals"):
        np.testing.assert_array_equal(getattr(ds, key), ref[key], err_msg=key)
    assert ds.observations.dtype == np.float32 and ds.terminals.dtype == bool and ds.timeouts.dtype == bool
    # episode boundaries survive the dropped timeout steps
    np.testing.assert_allclose(ds.episode_returns(), reference_episode_returns(arrays), rtol=1e-6)
    assert not (ds.timeouts & ds.terminals).any()
    assert ds.meta["next_observations_from"] == ("next_observations" if with_next else "observations[i+1]")
    assert ds.meta["metadata/algorithm"] == "SAC" and ds.meta["metadata/iteration"] == 1000
    assert "metadata/policy/fc0/weight" not in ds.meta  # arrays are left out of meta
    summary = summarize_d4rl(TASK)
    assert summary.transitions == len(ds)
    np.testing.assert_allclose(summary.returns, ds.episode_returns())


def test_next_observations_are_the_true_successor_at_terminals(d4rl_home):
    arrays = d4rl_arrays()
    write_d4rl(d4rl_path(TASK), arrays)
    ds = load_d4rl(TASK)
    i = int(np.flatnonzero(ds.terminals)[0])
    # observations[i + 1] of the file is the next episode's reset; next_observations is the real successor
    assert not np.array_equal(ds.next_observations[i], ds.observations[i + 1])
    inside = ~(ds.terminals | ds.timeouts)[:-1]
    np.testing.assert_array_equal(ds.next_observations[:-1][inside], ds.observations[1:][inside])


def test_timeout_marks_the_last_kept_step_of_its_episode(d4rl_home):
    arrays = d4rl_arrays()  # episodes 5 terminal, 7 timeout, 3 terminal, 6 timeout, 4 open
    write_d4rl(d4rl_path(TASK), arrays)
    ds = load_d4rl(TASK)
    assert len(ds) == 25 - 2 - 1  # two timeout steps and the file's last step dropped
    assert np.flatnonzero(ds.terminals).tolist() == [4, 13]
    assert np.flatnonzero(ds.timeouts).tolist() == [10, 18]
    assert ds.meta["raw_steps"] == 25 and ds.meta["skipped_timeout_steps"] == 2


def test_load_dataset_sources(d4rl_home, capsys):
    assert SOURCES == ("builtin", "d4rl", "minari", "auto")
    write_d4rl(d4rl_path(TASK), d4rl_arrays())
    for source in ("d4rl", "auto"):
        ds = load_dataset(DataSpec(task=TASK, source=source))
        assert ds.source == "d4rl"
    assert "built-in" not in capsys.readouterr().err.lower()
    with pytest.raises(OceanBenchError, match="valid: builtin, d4rl, minari, auto"):
        load_dataset(DataSpec(task=TASK, source="hf"))


def test_auto_falls_back_to_builtin_with_a_notice(d4rl_home, capsys):
    ds = load_dataset(DataSpec(task="hopper-random-v2", source="auto", size=300))
    assert ds.source == "builtin" and len(ds) == 300
    err = capsys.readouterr().err
    assert "notice:" in err and "BUILT-IN" in err and "hopper_random-v2.hdf5" in err


def _one_line_error(task, match):
    with pytest.raises(OceanBenchError) as info:
        load_d4rl(task)
    msg = str(info.value)
    assert "\n" not in msg and d4rl_filename(task) in msg and match in msg, msg
    return msg


def test_missing_file_says_how_to_get_it(d4rl_home):
    msg = _one_line_error(TASK, "not found")
    assert f"ocean-bench data fetch {TASK}" in msg


@pytest.mark.parametrize("fraction", [0.3, 0.7, 0.98])
def test_truncated_file(d4rl_home, fraction):
    path = write_d4rl(d4rl_path(TASK), d4rl_arrays())
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    _one_line_error(TASK, "truncated or corrupt")


def test_garbage_bytes(d4rl_home):
    d4rl_path(TASK).parent.mkdir(parents=True)
    d4rl_path(TASK).write_bytes(np.random.default_rng(0).bytes(4096))
    _one_line_error(TASK, "not a readable HDF5 file")


def test_damaged_data_block(d4rl_home):
    """Header intact, a checksummed data chunk overwritten: a clean one-line error."""
    path = d4rl_path(TASK)
    path.parent.mkdir(parents=True)
    arrays = d4rl_arrays()
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value, chunks=True, fletcher32=True)
    with h5py.File(path, "r") as f:
        offset = f["observations"].id.get_chunk_info(0).byte_offset
    raw = bytearray(path.read_bytes())
    raw[offset: offset + 64] = b"\xff" * 64
    path.write_bytes(bytes(raw))
    _one_line_error(TASK, "truncated or corrupt")


@pytest.mark.parametrize("key", ["observations", "actions", "rewards", "terminals", "timeouts"])
def test_missing_key(d4rl_home, key):
    arrays = d4rl_arrays()
    arrays.pop(key)
    write_d4rl(d4rl_path(TASK), arrays)
    _one_line_error(TASK, f"missing key {key}")


@pytest.mark.parametrize("key,change,match", [
    ("actions", lambda a: a[:-1], "actions has 24 rows, observations has 25"),
    ("next_observations", lambda a: a[:-3], "next_observations has 22 rows"),
    ("infos/qpos", lambda a: a[:-1], "infos/qpos has 24 rows"),
    ("rewards", lambda a: np.stack([a, a], axis=1), "rewards has shape (25, 2)"),
    ("observations", lambda a: a[:, :10], "observations has shape (25, 10), expected (25, 11) for hopper"),
    ("actions", lambda a: np.concatenate([a, a], axis=1), "actions has shape (25, 6), expected (25, 3)"),
])
def test_shape_mismatch(d4rl_home, key, change, match):
    arrays = d4rl_arrays()
    arrays[key] = change(arrays[key])
    write_d4rl(d4rl_path(TASK), arrays)
    _one_line_error(TASK, match)


@pytest.mark.parametrize("key,row,value", [("observations", 3, np.nan), ("rewards", 7, np.inf),
                                           ("next_observations", 9, -np.inf), ("actions", 0, np.nan)])
def test_nan_rows(d4rl_home, key, row, value):
    arrays = d4rl_arrays()
    arrays[key] = arrays[key].copy()
    if arrays[key].ndim == 2:
        arrays[key][row, 1] = value
    else:
        arrays[key][row] = value
    write_d4rl(d4rl_path(TASK), arrays)
    _one_line_error(TASK, f"NaN/inf in 1 of 25 rows (first: {key} row {row})")


def test_group_instead_of_array(d4rl_home):
    path = d4rl_path(TASK)
    arrays = d4rl_arrays()
    obs = arrays.pop("observations")
    write_d4rl(path, arrays)
    with h5py.File(path, "a") as f:
        f["observations/x"] = obs
    _one_line_error(TASK, "observations is an HDF5 group")


def test_read_d4rl_takes_an_explicit_path(tmp_path):
    path = write_d4rl(tmp_path / "anywhere.hdf5", d4rl_arrays(obs_dim=17, act_dim=6))
    ds = read_d4rl(path, "halfcheetah-expert-v2")
    assert ds.observations.shape[1] == 17 and ds.task == "halfcheetah-expert-v2"
    with pytest.raises(OceanBenchError, match="anywhere.hdf5: shape mismatch"):
        read_d4rl(path, "hopper-expert-v2")


# --- fetch ---------------------------------------------------------------------------------------

def _payload(tmp_path) -> bytes:
    return write_d4rl(tmp_path / "src.hdf5", d4rl_arrays(episodes=[(400, "timeout")] * 3)).read_bytes()


def test_fetch_downloads_checks_and_renames(d4rl_home, tmp_path):
    body = _payload(tmp_path)
    name = d4rl_filename(TASK)
    with FileServer({name: body}) as srv:
        seen = []
        path = fetch_d4rl(TASK, srv.base_url, progress=lambda done, total: seen.append((done, total)))
    assert path == d4rl_path(TASK) and path.read_bytes() == body
    assert not path.with_name(name + ".part").exists()
    assert seen[-1] == (len(body), len(body))
    assert srv.requests == [(name, None)]
    assert len(load_d4rl(TASK)) > 0
    with FileServer({}) as srv:  # already present: no request at all
        assert fetch_d4rl(TASK, srv.base_url) == path
    assert srv.requests == []


def test_fetch_resumes_an_interrupted_download(d4rl_home, tmp_path):
    body = _payload(tmp_path)
    name = d4rl_filename(TASK)
    part = d4rl_home / (name + ".part")
    cut = len(body) // 3
    with FileServer({name: body}, cut_first=cut) as srv:
        with pytest.raises(OceanBenchError, match=f"incomplete: {cut} of {len(body)} bytes; run again") as info:
            fetch_d4rl(TASK, srv.base_url)
        assert "\n" not in str(info.value)
        assert part.stat().st_size == cut and not d4rl_path(TASK).exists()
        path = fetch_d4rl(TASK, srv.base_url)
    assert srv.requests == [(name, None), (name, f"bytes={cut}-")]
    assert path.read_bytes() == body and not part.exists()


def test_fetch_restarts_when_the_server_ignores_range(d4rl_home, tmp_path):
    body = _payload(tmp_path)
    name = d4rl_filename(TASK)
    part = d4rl_home / (name + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(b"x" * 100)  # junk prefix: must be replaced, not appended to
    with FileServer({name: body}, ignore_range=True) as srv:
        path = fetch_d4rl(TASK, srv.base_url)
    assert srv.requests == [(name, "bytes=100-")]
    assert path.read_bytes() == body and not part.exists()


def test_fetch_finishes_a_complete_part(d4rl_home, tmp_path):
    body = _payload(tmp_path)
    name = d4rl_filename(TASK)
    part = d4rl_home / (name + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(body)  # downloaded before, not yet renamed
    with FileServer({name: body}) as srv:
        path = fetch_d4rl(TASK, srv.base_url)
    assert srv.requests == [(name, f"bytes={len(body)}-")]  # answered 416 with the full size
    assert path.read_bytes() == body and not part.exists()


def test_fetch_oversized_part_starts_over(d4rl_home, tmp_path):
    body = _payload(tmp_path)
    name = d4rl_filename(TASK)
    part = d4rl_home / (name + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(body + b"extra")
    with FileServer({name: body}) as srv:
        path = fetch_d4rl(TASK, srv.base_url)
    assert srv.requests == [(name, f"bytes={len(body) + 5}-"), (name, None)]
    assert path.read_bytes() == body and not part.exists()


def test_fetch_rejects_an_invalid_file_and_leaves_nothing(d4rl_home):
    name = d4rl_filename(TASK)
    with FileServer({name: b"<html>not found</html>" * 50}) as srv:
        with pytest.raises(OceanBenchError, match="not a valid D4RL file and was deleted") as info:
            fetch_d4rl(TASK, srv.base_url)
    assert "\n" not in str(info.value)
    assert list(d4rl_home.iterdir()) == []


def test_fetch_http_error_and_no_network(d4rl_home):
    with FileServer({}) as srv:
        with pytest.raises(OceanBenchError, match="HTTP 404"):
            fetch_d4rl(TASK, srv.base_url)
    with pytest.raises(OceanBenchError, match="cannot reach 127.0.0.1:.*no network") as info:
        fetch_d4rl(TASK, closed_port_url(), timeout=5)
    assert "\n" not in str(info.value)
    assert not d4rl_path(TASK).exists() and not d4rl_path(TASK).with_name(d4rl_filename(TASK) + ".part").exists()
