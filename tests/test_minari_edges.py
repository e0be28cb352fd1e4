"""Minari, the rough edges: a suite's Minari id defaults to Minari's data as run single does; reading a
store never needs the data; the minari extra can download; a name Minari does not publish is said to
be one; --size that an export cannot honour is refused; hints with paths can be pasted."""

import sys
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ocean_bench.cli import app

runner = CliRunner()
LOCAL = "team/hopper/replay-v1"
SUITE = f'profile = "test"\nseeds = 1\n[[matrix]]\ntask = "{LOCAL}"\nalgo = "mopo"\nrollout = "mbpo"\n'


@pytest.fixture
def empty_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    return tmp_path / "minari"


def test_a_suite_with_a_minari_id_and_no_source_reads_minari(tmp_path):
    """Before: refused ("must be minari, got 'builtin'") while run single defaulted to minari."""
    from ocean_bench.suites import load_suite

    p = tmp_path / "m.toml"
    p.write_text(SUITE.replace(LOCAL, "mujoco/hopper/simple-v0"))
    (sp,) = load_suite(str(p)).specs
    assert sp.data.source == "minari"


def test_status_and_regress_of_a_minari_suite_do_not_need_its_data(tmp_path, empty_root):
    """Before: both refused ("unknown Minari dataset id") when the dataset was not under the root."""
    p = tmp_path / "m.toml"
    p.write_text(SUITE + '[defaults.data]\nsource = "minari"\n')
    res = runner.invoke(app, ["status", str(p), "--results", str(tmp_path / "res")])
    assert res.exit_code == 0 and "1 missing" in res.output, res.output
    res = runner.invoke(app, ["regress", str(p), "--results", str(tmp_path / "res"), "--baseline",
                              str(Path(__file__).parents[1] / "baselines" / "ci.parquet")])
    assert "unknown Minari dataset id" not in res.output, res.output
    res = runner.invoke(app, ["run", "suite", str(p), "--results", str(tmp_path / "res")])  # training needs it
    assert res.exit_code == 2 and "unknown Minari dataset id" in res.output


def test_the_minari_extra_brings_minaris_hf_client():
    """Before: ``pip install -e '.[minari]'`` gave a Minari that could not download (no huggingface_hub)."""
    meta = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert any(dep.startswith("minari[hf]") for dep in meta["project"]["optional-dependencies"]["minari"])


def test_fetch_without_the_hf_client_says_which_install_fixes_it(empty_root, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)  # not installed
    res = runner.invoke(app, ["data", "fetch", "mujoco/hopper/simple-v0"])
    out = " ".join(res.output.split())
    assert res.exit_code == 2 and "needs Minari's hf extra" in out, res.output
    assert "pip install 'minari[hf]'" in out and "pip install minari &&" not in out


def test_a_d4rl_name_minari_does_not_publish_is_said_to_be_one(empty_root):
    """Before: --source minari for hopper-medium-replay-v2 said "download it with minari"."""
    res = runner.invoke(app, ["data", "info", "hopper-medium-replay-v2", "--source", "minari"])
    out = " ".join(res.output.split())
    assert res.exit_code == 2 and "Minari publishes no dataset mujoco/hopper/medium-replay-v0" in out, res.output
    assert "download it with minari" not in out


@pytest.mark.parametrize("task, source", [("mujoco/hopper/simple-v0", "minari"), ("hopper-random-v2", "d4rl"),
                                          ("mujoco/hopper/simple-v0", "auto")])
def test_export_refuses_a_size_it_cannot_honour(empty_root, task, source):
    """Before: ``data export --source minari --size 5`` ignored --size without a word."""
    res = runner.invoke(app, ["data", "export", task, "--format", "minari", "--source", source, "--size", "5"])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "--size is for built-in data" in lines[0], res.output
    assert not empty_root.exists()


def test_an_export_hint_with_a_space_in_its_path_can_be_pasted(tmp_path, empty_root):
    pytest.importorskip("minari")
    out = tmp_path / "with space"
    res = runner.invoke(app, ["data", "export", "hopper-random-v2", "--format", "minari", "--source", "builtin",
                              "--size", "300", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert f"MINARI_DATASETS_PATH='{out}' ocean-bench run single" in " ".join(res.output.split())


def test_a_done_run_whose_local_dataset_was_replaced_is_flagged(tmp_path, empty_root):
    """Before: ``run suite`` and ``status`` reported it "done" with no word that the data changed."""
    import pandas as pd
    from h5_fixtures import minari_episodes, write_minari
    from report_fixtures import write_synthetic_run

    from ocean_bench.config import DataSpec
    from ocean_bench.data import load_dataset
    from ocean_bench.store import write_manifest, write_run
    from ocean_bench.suites import load_suite

    did = "mujoco/hopper/tiny-v0"
    write_minari(empty_root, did, minari_episodes(seed=1))
    old = load_dataset(DataSpec(task=did, source="minari")).fingerprint
    p = tmp_path / "m.toml"
    p.write_text(SUITE.replace(LOCAL, did))
    (sp,) = load_suite(str(p)).specs
    res = tmp_path / "res"
    rid = write_synthetic_run(res, sp.suite, did, "mopo", "mbpo", 0, [1.0, 2.0], profile="test", source="minari")
    df = pd.read_parquet(res / sp.suite / "runs" / f"{rid}.parquet")
    (res / sp.suite / "runs" / f"{rid}.parquet").unlink()
    write_run(res, sp.suite, sp.run_id, df.assign(run_id=sp.run_id, config_hash=sp.config_hash))
    write_manifest(res, sp.suite, sp.run_id, {"run_id": sp.run_id, "status": "done",
                                               "data": {"source": "minari", "fingerprint": old}})
    for args in (["status", str(p)], ["run", "suite", str(p)]):
        out = runner.invoke(app, [*args, "--results", str(res)])
        assert out.exit_code == 0 and "warning" not in out.output, out.output
    write_minari(empty_root, did, minari_episodes(seed=2))  # replaced under the same id
    new = load_dataset(DataSpec(task=did, source="minari")).fingerprint
    for args in (["status", str(p)], ["run", "suite", str(p)]):
        out = runner.invoke(app, [*args, "--results", str(res)])
        text = " ".join(out.output.split())
        assert out.exit_code == 0 and f"trained on data of fingerprint {old}" in text, out.output
        assert f"the dataset there now has {new}" in text


def _write_maze(root, monkeypatch, **meta_changes):
    import json

    from test_maze import write_minari_maze

    from ocean_bench import maze

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    write_minari_maze(root, maze.generate(500, seed=3), maze_map=meta_changes.pop("maze_map", None))
    path = root / "D4RL" / "pointmaze" / "umaze-v2" / "data" / "metadata.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **meta_changes}))


@pytest.mark.parametrize("change, needle", [
    ({"maze_map": 5}, "its maze_map 5 is not a list of rows"),
    ({"maze_map": [1, 1, 1, 1, 1]}, "its maze_map [1, 1, 1, 1, 1] is not a list of rows"),
    ({"total_episodes": -3}, "total_episodes is -3; it must be a whole number >= 1"),
])
def test_bad_minari_metadata_is_one_line_and_one_row_of_the_listing(tmp_path, monkeypatch, change, needle):
    _write_maze(tmp_path / "minari", monkeypatch, **change)
    for args in (["data", "info", "maze2d-umaze-v1", "--source", "minari"],
                 ["run", "single", "--task", "maze2d-umaze-v1", "--source", "minari", "--profile", "test",
                  "--results", str(tmp_path / "res")]):
        out = runner.invoke(app, args, env={"COLUMNS": "400"})
        assert out.exit_code == 2 and "Traceback" not in out.output, out.output
        lines = [ln for ln in out.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0], out.output
    listing = runner.invoke(app, ["data", "list"], env={"COLUMNS": "400"})
    assert listing.exit_code == 0, listing.output
    assert "D4RL/pointmaze/umaze-v2" in listing.output and needle in " ".join(listing.output.split())


def test_a_mazes_minari_dataset_is_named_by_its_task_and_an_empty_folder_says_what_it_lacks(tmp_path, monkeypatch):
    _write_maze(tmp_path / "minari", monkeypatch)
    listing = runner.invoke(app, ["data", "list"], env={"COLUMNS": "400"})
    assert "runs name it as task maze2d-umaze-v1 (--source minari)" in listing.output, listing.output
    assert "is not supported" not in listing.output  # the run trains: the listing does not say it is refused
    info = runner.invoke(app, ["data", "info", "D4RL/pointmaze/umaze-v2"], env={"COLUMNS": "400"})
    assert info.exit_code == 2 and "is the data of task maze2d-umaze-v1: name the task" in info.output
    empty = tmp_path / "minari" / "someone" / "thing-v0" / "data"
    empty.mkdir(parents=True)
    out = runner.invoke(app, ["data", "info", "someone/thing-v0"], env={"COLUMNS": "400"})
    assert out.exit_code == 2 and f"{empty} holds no metadata.json" in " ".join(out.output.split()), out.output
