"""Ids and paths that would leave their folder, and an export that leaves nothing behind when it stops:
every task id is checked against one grammar before a path is built from it, and every file written is
checked to lie under its folder."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ocean_bench import OceanBenchError, inside
from ocean_bench.cli import app
from ocean_bench.config import DataSpec
from ocean_bench.data.tasks import check_task_id

runner = CliRunner()
ESCAPING = ["mujoco/../../outside-v0", "mujoco/hopper/../../../x-v0", "./hopper/medium-v0", "mujoco//medium-v0",
            "mujoco/hopper/.hidden-v0", "../hopper-random-v2", "hopper random-v2", "/abs/hopper/x-v0"]


@pytest.mark.parametrize("task", ESCAPING)
def test_a_task_id_that_is_no_minari_id_or_d4rl_name_is_refused(task):
    with pytest.raises(OceanBenchError, match="is malformed"):
        check_task_id(task)
    with pytest.raises(OceanBenchError, match="is malformed"):
        DataSpec(task=task, source="minari")


@pytest.mark.parametrize("task", ["hopper-medium-replay-v2", "mujoco/hopper/simple-v0", "team/hopper/replay-v1",
                                  "mujoco/hopper/medium-replay-d4rl-v0", "a/b/c/name-v12"])
def test_the_grammar_keeps_every_valid_id(task):
    assert check_task_id(task) == task


def _outside_dataset(root: Path) -> Path:
    """A Minari-shaped folder two levels above ``root``'s ``mujoco`` folder: what the id would reach."""
    data = root.parent / "outside-v0" / "data"
    data.mkdir(parents=True)
    (data / "metadata.json").write_text(json.dumps({"env_spec": json.dumps({"id": "Hopper-v5"})}))
    return data


@pytest.mark.parametrize("args", [
    ["run", "single", "--task", "mujoco/../../outside-v0", "--profile", "test"],
    ["data", "info", "mujoco/../../outside-v0"],
    ["data", "export", "mujoco/../../outside-v0", "--format", "minari"],
    ["data", "fetch", "mujoco/../../outside-v0"],
    ["data", "export", "hopper-random-v2", "--format", "minari", "--id", "mujoco/../../outside-v0"],
])
def test_an_id_that_climbs_out_of_the_minari_root_is_refused_by_every_command(tmp_path, monkeypatch, args):
    """Before: ``run single`` trained on the dataset two levels above the Minari root and wrote its
    dynamics model to ``<cache>/outside-v0-<hash>.pt``, outside ``<cache>/dynamics``."""
    root = tmp_path / "deep" / "minari"
    root.mkdir(parents=True)
    _outside_dataset(tmp_path / "deep" / "minari" / "mujoco")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    cache = Path(os.environ["OCEAN_BENCH_CACHE"])
    before = set(cache.rglob("*")) if cache.exists() else set()
    res = runner.invoke(app, [*args, *(["--results", str(tmp_path / "res")] if args[0] == "run" else [])])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "mujoco/../../outside-v0" in lines[0], res.output
    assert "malformed" in lines[0] or "is not a Minari dataset id" in lines[0], lines[0]
    assert (set(cache.rglob("*")) if cache.exists() else set()) == before
    assert not (tmp_path / "res").exists()


def test_inside_refuses_a_path_that_leaves_its_folder(tmp_path):
    assert inside(tmp_path, "a", "b.pt") == tmp_path / "a" / "b.pt"
    for parts in (("..", "x"), ("a/../../x",), ("/etc/passwd",), (".",)):
        with pytest.raises(OceanBenchError, match="must lie inside"):
            inside(tmp_path, *parts)
    # the rule for links: a folder on the way that is a link is followed; the file an id names may not be a
    # link out of its folder
    elsewhere = tmp_path.parent / f"{tmp_path.name}-elsewhere"
    elsewhere.mkdir()
    (tmp_path / "link").symlink_to(elsewhere)
    assert inside(tmp_path, "link", "x") == tmp_path / "link" / "x"
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "out.json").symlink_to(elsewhere / "target.json")
    with pytest.raises(OceanBenchError, match=r"a link to .*target.json, outside .*a; a store's and a cache's files"):
        inside(tmp_path, "a", "out.json")
    (tmp_path / "a" / "in.json").symlink_to(tmp_path / "a" / "real.json")  # a link within its folder is fine
    assert inside(tmp_path, "a", "in.json") == tmp_path / "a" / "in.json"


def test_the_store_and_the_caches_build_their_files_inside_their_folders(tmp_path):
    from ocean_bench.store import manifest_path, run_path

    assert run_path(tmp_path, "smoke", "abc") == tmp_path / "smoke" / "runs" / "abc.parquet"
    with pytest.raises(OceanBenchError, match="must lie inside"):
        run_path(tmp_path, "../elsewhere", "abc")
    with pytest.raises(OceanBenchError, match="must lie inside"):
        manifest_path(tmp_path, "../../x", "abc")


def test_every_file_of_a_run_and_its_report_lies_inside_the_results_folder(tmp_path):
    """Checkpoints, progress files, locks and rollouts (as the store's runs, manifests and samples above):
    each path is built by ``inside``, so a suite name or run id that climbs out is refused, never written."""
    import dataclasses

    from ocean_bench.config import RunSpec
    from ocean_bench.schedule import progress_path, run_lock_path
    from ocean_bench.store import rollouts_path
    from ocean_bench.train import checkpoint_path

    good = dataclasses.replace(RunSpec(), suite="s")
    assert checkpoint_path(tmp_path, good) == tmp_path / "s" / "_checkpoints" / f"{good.run_id}.pt"
    bad = dataclasses.replace(RunSpec(), suite="../../out")
    for build in (lambda: checkpoint_path(tmp_path, bad), lambda: progress_path(tmp_path, bad),
                  lambda: run_lock_path(tmp_path, bad), lambda: rollouts_path(tmp_path, "../x", "r")):
        with pytest.raises(OceanBenchError):
            build()
    assert not (tmp_path.parent / "out").exists() and not (tmp_path.parent / "x").exists()


# -- item: an interrupted export --------------------------------------------------------------------
def test_an_interrupted_export_leaves_nothing_at_its_id_and_says_so(tmp_path, monkeypatch):
    """Ctrl-C while Minari writes: before, 7 MB of 147 MB stayed at the final id (``total_episodes``
    0), ``data list`` showed it and the same export again said "already exists"."""
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    real = minari.create_dataset_from_buffers

    def cut(*args, **kwargs):  # Minari has begun writing under its root, then the user presses Ctrl-C
        root = Path(os.environ["MINARI_DATASETS_PATH"]) / kwargs["dataset_id"] / "data"
        root.mkdir(parents=True)
        (root / "main_data.hdf5").write_bytes(b"\0" * 1000)
        raise KeyboardInterrupt

    monkeypatch.setattr(minari, "create_dataset_from_buffers", cut)
    args = ["data", "export", "hopper-random-v2", "--format", "minari", "--source", "builtin", "--size", "500"]
    res = runner.invoke(app, args)
    assert res.exit_code == 130 and "interrupted: nothing was written at" in res.output, res.output
    assert "mujoco/hopper/random-builtin-v0" in res.output
    assert not any((tmp_path / "minari").rglob("*.hdf5")), list((tmp_path / "minari").rglob("*"))
    monkeypatch.setattr(minari, "create_dataset_from_buffers", real)
    res = runner.invoke(app, args)  # the same export again: no "already exists"
    assert res.exit_code == 0, res.output
    assert (tmp_path / "minari" / "mujoco/hopper/random-builtin-v0" / "data" / "main_data.hdf5").exists()
    assert [p.name for p in (tmp_path / "minari").iterdir()] == ["mujoco"]  # no staging folder left


def _zero_step(eps):
    eps[1] = {k: (v[:1] if k == "observations" else v[:0]) for k, v in eps[1].items()}
    return eps


def _wide_actions(eps):
    eps[0]["actions"] = np.zeros((len(eps[0]["actions"]), 5), np.float32)
    return eps


@pytest.mark.parametrize("damage, needle", [
    ("no data file", "main_data.hdf5: missing"),
    (_zero_step, "episode_1: no steps"),
    (_wide_actions, "episode_0: shape mismatch: actions has shape"),
])
def test_data_list_flags_a_local_dataset_whose_data_are_unusable(tmp_path, monkeypatch, damage, needle):
    """Before: only metadata problems were warned about; a dataset without its data file, with an
    empty episode or with actions of the wrong size was listed without a word."""
    from h5_fixtures import minari_episodes, write_minari

    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    monkeypatch.setenv("COLUMNS", "200")
    did = "mujoco/hopper/bad-v0"
    eps = minari_episodes()
    data = write_minari(root, did, eps if damage == "no data file" else damage(eps))
    if damage == "no data file":
        (data / "main_data.hdf5").unlink()
    res = runner.invoke(app, ["data", "list"])
    out = " ".join(res.output.split())
    assert res.exit_code == 0 and did in out, res.output
    assert needle in out and "a run on it is refused" in out, res.output


def test_a_store_whose_folders_are_links_is_read_and_a_file_linked_out_is_one_line(tmp_path):
    """``results/reg`` a link to a copy on another disk, and its ``_manifests`` a link too: status and regress
    read it (report builds its paths the same way); a manifest that is a link out of its folder is that run's
    one-line problem."""
    import shutil

    from test_regress import _store

    from ocean_bench.store import write_manifest
    from ocean_bench.suites import load_suite

    suite, res = _store(tmp_path / "made", {"mbpo": [10.0, 11.0, 12.0], "ocean": [20.0, 21.0, 22.0]})
    specs = load_suite(str(suite)).specs
    for sp in specs:
        write_manifest(res, sp.suite, sp.run_id, {"run_id": sp.run_id, "status": "done"})
    disk = tmp_path / "other-disk"
    shutil.move(str(res / "reg"), disk / "reg")
    shutil.move(str(disk / "reg" / "_manifests"), disk / "manifests")
    (disk / "reg" / "_manifests").symlink_to(disk / "manifests")
    (res / "reg").symlink_to(disk / "reg")
    env = {"COLUMNS": "400"}
    st = runner.invoke(app, ["status", str(suite), "--results", str(res)], env=env)
    assert st.exit_code == 0 and "6 done, 0 running" in st.output, st.output
    base = tmp_path / "reg.parquet"
    up = runner.invoke(app, ["regress", str(suite), "--results", str(res), "--baseline", str(base),
                             "--update-baseline"])
    assert up.exit_code == 0, up.output

    victim = disk / "manifests" / f"{specs[0].run_id}.json"
    victim.unlink()
    victim.symlink_to(tmp_path / "outside.json")
    st = runner.invoke(app, ["status", str(suite), "--results", str(res)], env=env)
    assert st.exit_code == 0 and "Traceback" not in st.output, st.output
    assert "5 done, 0 running, 0 interrupted, 0 failed, 1 damaged" in st.output
    assert "outside.json, outside" in " ".join(st.output.split())
