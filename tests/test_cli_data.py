"""``ocean-bench data list | info | fetch``."""

import numpy as np
import pytest
from h5_fixtures import FileServer, closed_port_url, d4rl_arrays, minari_episodes, write_d4rl, write_minari
from typer.testing import CliRunner

from ocean_bench.cli import app
from ocean_bench.cli import data as cli_data
from ocean_bench.data.builtin import builtin_path, load_builtin
from ocean_bench.data.d4rl import d4rl_filename, d4rl_path, load_d4rl
from ocean_bench.data.dataset import cache_dir
from ocean_bench.data.minari import load_minari, minari_id
from ocean_bench.data.tasks import all_task_names, get_task

runner = CliRunner()


@pytest.fixture
def homes(tmp_path, monkeypatch):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    monkeypatch.setattr(cli_data.console, "width", 200)  # rows on one line each
    return tmp_path


def _score(task, ds):
    return f"{np.mean(get_task(task).normalize(ds.episode_returns())):.1f}"


def _rows(output):
    return {tuple(line.split()[:2]): line.split() for line in output.splitlines()
            if line.split() and line.split()[0] in all_task_names()}


def test_list_shows_every_task_and_what_is_present(homes):
    write_d4rl(d4rl_path("hopper-medium-replay-v2"), d4rl_arrays())
    write_minari(homes / "minari", minari_id("walker2d-medium-v2"), minari_episodes(obs_dim=17, act_dim=6))
    write_d4rl(d4rl_path("halfcheetah-expert-v2"), d4rl_arrays()).write_bytes(b"garbage" * 10)
    before = sorted((cache_dir() / "datasets").glob("*")) if (cache_dir() / "datasets").exists() else []
    res = runner.invoke(app, ["data", "list"])
    assert res.exit_code == 0, res.output
    rows = _rows(res.stdout)
    assert {task for task, _ in rows} == set(all_task_names())
    d4 = rows[("hopper-medium-replay-v2", "d4rl")]
    ds = load_d4rl("hopper-medium-replay-v2")
    assert d4[2] == "yes" and d4[3] == f"{len(ds):,}" and d4[4] == str(len(ds.episode_returns()))
    assert d4[5] == _score("hopper-medium-replay-v2", ds)
    mi = rows[("walker2d-medium-v2", "minari")]
    mds = load_minari("walker2d-medium-v2")
    assert mi[2:6] == ["yes", f"{len(mds):,}", "3", _score("walker2d-medium-v2", mds)]
    assert rows[("halfcheetah-expert-v2", "d4rl")][2] == "refused"
    assert "halfcheetah_expert-v2.hdf5" in res.stderr and "warning:" in res.stderr
    assert rows[("hopper-expert-v2", "builtin")][2] == "no"  # every built-in set has a row
    after = sorted((cache_dir() / "datasets").glob("*")) if (cache_dir() / "datasets").exists() else []
    assert after == before  # list never generates built-in data


def test_list_shows_cached_builtin_and_absent_rows(homes):
    ds = load_builtin("walker2d-random-v2", 700, seed=1)
    res = runner.invoke(app, ["data", "list", "--all"])
    assert res.exit_code == 0, res.output
    rows = _rows(res.stdout)
    name = builtin_path("walker2d-random-v2", 700, seed=1).name  # other tests may have cached other sizes
    b = next(line.split() for line in res.stdout.splitlines() if line.split()[:2] == ["walker2d-random-v2", "builtin"]
             and line.split()[-1] == name)
    assert b[2:6] == ["cached", "700", str(len(ds.episode_returns())), _score("walker2d-random-v2", ds)]
    assert rows[("hopper-medium-v2", "d4rl")][2] == "no" and rows[("hopper-medium-v2", "minari")][2] == "no"


def test_info_prints_fields_fingerprint_and_scores(homes):
    write_d4rl(d4rl_path("hopper-medium-replay-v2"), d4rl_arrays())
    ds = load_d4rl("hopper-medium-replay-v2")
    res = runner.invoke(app, ["data", "info", "hopper-medium-replay-v2", "--source", "d4rl"])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert f"source=d4rl  fingerprint={ds.fingerprint}" in out
    assert "(22, 11)" in out and "float32" in out and "bool" in out
    assert f"transitions {len(ds)}  episodes {len(ds.episode_returns())}" in out
    assert f"mean {_score('hopper-medium-replay-v2', ds)}" in out
    assert "metadata/algorithm: SAC" in out
    res = runner.invoke(app, ["data", "info", "hopper-medium-replay-v2"])  # auto finds the D4RL file
    assert res.exit_code == 0 and f"fingerprint={ds.fingerprint}" in res.stdout


@pytest.mark.parametrize("source", ["d4rl", "minari"])
def test_actions_outside_the_bounds_are_refused_by_info_list_and_run_alike(homes, source):
    """Actions at +-1000 for the tasks' [-1, 1]: `data info` refuses them as a run does, and `data list`
    marks the file refused with the same line as a warning (issue 32)."""
    task = "hopper-medium-replay-v2" if source == "d4rl" else "hopper-medium-v2"
    if source == "d4rl":
        arrays = d4rl_arrays()
        arrays["actions"] *= 1000
        where = str(write_d4rl(d4rl_path(task), arrays))
    else:
        eps = minari_episodes()
        eps[1]["actions"] *= 1000
        where = str(write_minari(homes / "minari", minari_id(task), eps) / "main_data.hdf5")
    res = runner.invoke(app, ["data", "info", task, "--source", source])
    _assert_one_line_error(res, f"{where}: actions lie in [")
    assert "outside the tasks' bounds [-1, 1]" in res.stderr
    res = runner.invoke(app, ["data", "list"])
    assert res.exit_code == 0, res.output
    assert _rows(res.stdout)[(task, source)][2] == "refused"
    assert f"warning: {where}: actions lie in [" in res.stderr
    res = runner.invoke(app, ["run", "single", "--task", task, "--source", source, "--profile", "test",
                              "--results", str(homes / "res")])
    _assert_one_line_error(res, f"{where}: actions lie in [", quiet_stdout=False)


def test_info_auto_without_data_says_builtin(homes):
    res = runner.invoke(app, ["data", "info", "hopper-random-v2", "--size", "400"])
    assert res.exit_code == 0, res.output
    assert "source=builtin" in res.stdout and "BUILT-IN" in res.stderr


def _assert_one_line_error(res, needle, quiet_stdout=True):
    """Exit 2 and one ``error:`` line on stderr (fetch prints its "downloading" line before)."""
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], lines
    if quiet_stdout:
        assert res.stdout.strip() == "", res.stdout


def _corrupt(kind, path):
    arrays = d4rl_arrays()
    if kind == "missing-key":
        arrays.pop("timeouts")
    elif kind == "shape":
        arrays["actions"] = arrays["actions"][:-1]
    elif kind == "nan":
        arrays["observations"][4, 0] = np.nan
    write_d4rl(path, arrays)
    raw = path.read_bytes()
    if kind == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif kind == "garbage":
        path.write_bytes(np.random.default_rng(1).bytes(len(raw)))


@pytest.mark.parametrize("kind", ["truncated", "garbage", "missing-key", "shape", "nan"])
def test_info_on_corrupt_d4rl_files_exits_2_with_one_line(homes, kind):
    _corrupt(kind, d4rl_path("hopper-medium-replay-v2"))
    res = runner.invoke(app, ["data", "info", "hopper-medium-replay-v2", "--source", "d4rl"])
    _assert_one_line_error(res, "hopper_medium_replay-v2.hdf5")


@pytest.mark.parametrize("kind", ["truncated", "missing-key", "shape"])
def test_info_on_corrupt_minari_exits_2_with_one_line(homes, kind):
    eps = minari_episodes()
    if kind == "missing-key":
        eps[0].pop("terminations")
    elif kind == "shape":
        eps[0]["actions"] = eps[0]["actions"][:-1]
    data = write_minari(homes / "minari", minari_id("hopper-medium-v2"), eps)
    if kind == "truncated":
        raw = (data / "main_data.hdf5").read_bytes()
        (data / "main_data.hdf5").write_bytes(raw[:300])
    res = runner.invoke(app, ["data", "info", "hopper-medium-v2", "--source", "minari"])
    _assert_one_line_error(res, "main_data.hdf5")


@pytest.mark.parametrize("args,needle", [
    (["info", "hopper-nope-v2"], "valid tasks"),
    (["info", "hopper-medium-v2", "--source", "hf"], "valid: builtin, d4rl, minari, auto"),
    (["info", "hopper-medium-v2", "--source", "d4rl"], "not found"),
    (["info", "hopper-medium-v2", "--source", "minari"], "Minari dataset not found"),
    (["fetch", "hopper-nope-v2"], "valid tasks"),
])
def test_bad_input_is_one_line_exit_2(homes, args, needle):
    _assert_one_line_error(runner.invoke(app, ["data", *args]), needle)


def test_fetch_command(homes, tmp_path):
    task = "walker2d-medium-v2"
    body = write_d4rl(tmp_path / "src.hdf5", d4rl_arrays(obs_dim=17, act_dim=6)).read_bytes()
    with FileServer({d4rl_filename(task): body}) as srv:
        res = runner.invoke(app, ["data", "fetch", task, "--base-url", srv.base_url])
        assert res.exit_code == 0, res.output
        assert "done:" in res.stdout and d4rl_path(task).read_bytes() == body
        res = runner.invoke(app, ["data", "fetch", task, "--base-url", srv.base_url])
        assert res.exit_code == 0 and "already present" in res.stdout
    assert len(srv.requests) == 1


@pytest.mark.parametrize("url", ["notaurl", "ftp://example.org/d4rl", "http://", "http://[::1", "http://h:99999"])
def test_fetch_base_url_that_is_no_http_url_is_one_line(homes, url):
    res = runner.invoke(app, ["data", "fetch", "hopper-medium-v2", "--base-url", url])
    _assert_one_line_error(res, "--base-url must be an http:// or https:// URL with a host (e.g. http://")
    assert repr(url) in res.stderr and not (homes / "d4rl").exists()


def test_fetch_without_network_leaves_nothing(homes):
    res = runner.invoke(app, ["data", "fetch", "hopper-expert-v2", "--base-url", closed_port_url()])
    _assert_one_line_error(res, "no network", quiet_stdout=False)
    d = homes / "d4rl"
    assert not d.exists() or list(d.iterdir()) == []


def test_fetch_bad_payload_leaves_nothing(homes):
    task = "hopper-expert-v2"
    with FileServer({d4rl_filename(task): b"\x89HDF\r\n" + b"\0" * 500}) as srv:
        res = runner.invoke(app, ["data", "fetch", task, "--base-url", srv.base_url])
    _assert_one_line_error(res, "not a valid D4RL file and was deleted", quiet_stdout=False)
    assert list((homes / "d4rl").iterdir()) == []


def test_list_shows_the_recorded_numbers_of_a_full_size_set_not_made_here(homes, monkeypatch):
    from ocean_bench.data.builtin import record_fingerprint

    monkeypatch.setenv("OCEAN_BENCH_BEHAVIOUR_DIR", str(homes / "ship"))
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(homes / "cache"))
    ds = load_builtin("hopper-random-v2", 900, seed=0)  # stands in for the full-size set when recording
    record_fingerprint(builtin_path("hopper-random-v2"), ds)
    res = runner.invoke(app, ["data", "list"])
    assert res.exit_code == 0, res.output
    lines = [line.split() for line in res.stdout.splitlines() if line.split()[:2] == ["hopper-random-v2", "builtin"]]
    assert lines[0][2:4] == ["cached", "900"]  # the small set made here
    assert lines[1][2:6] == ["no", "900", str(len(ds.episode_returns())), _score("hopper-random-v2", ds)]
    assert "as recorded; make it: ocean-bench data generate hopper-random-v2" in res.stdout
    assert _rows(res.stdout)[("walker2d-random-v2", "builtin")][2:6] == ["no", "-", "-", "-"]  # nothing recorded
    (homes / "ship" / "fingerprints.json").write_text("[1]")
    res = runner.invoke(app, ["data", "list"])
    assert res.exit_code == 2 and "fingerprints.json is malformed" in res.stderr
