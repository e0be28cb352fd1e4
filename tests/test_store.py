"""The store validates what it reads: a damaged run is shown as damaged, moved aside (never deleted)
and trained again by the next `run suite`; `report` and `regress` leave it out with a warning."""

import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from suite_fixtures import train_mopo_suite
from typer.testing import CliRunner

from ocean_bench.cli import app
from ocean_bench.schedule import run_lock_path, run_state
from ocean_bench.store import (
    DamagedRun,
    manifest_path,
    read_manifest,
    read_run,
    read_suite,
    run_path,
    write_manifest,
)
from ocean_bench.suites import load_suite

runner = CliRunner()


def _cut(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _no_final_row(path):
    df = pd.read_parquet(path)
    df.iloc[:-1].to_parquet(path, index=False)


#: name -> (which file, how it is damaged)
DAMAGES = {
    "manifest cut in half": ("manifest", _cut),
    "manifest 0 bytes": ("manifest", lambda p: p.write_bytes(b"")),
    "manifest not an object": ("manifest", lambda p: p.write_text("[1, 2]")),
    "manifest deleted": ("manifest", lambda p: p.unlink()),
    "parquet cut in half": ("parquet", _cut),
    "parquet 0 bytes": ("parquet", lambda p: p.write_bytes(b"")),
    "parquet without final row": ("parquet", _no_final_row),
    "parquet deleted": ("parquet", lambda p: p.unlink()),
}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A suite of two test-profile runs, trained once: (suite file, results root, specs)."""
    return train_mopo_suite(tmp_path_factory.mktemp("store"), "st", seeds=2)


def _files(res, spec):
    return {"manifest": manifest_path(res, spec.suite, spec.run_id), "parquet": run_path(res, spec.suite, spec.run_id)}


@pytest.mark.parametrize("damage", [d if d == "parquet cut in half" else pytest.param(d, marks=pytest.mark.slow)
                                    for d in DAMAGES])
def test_damaged_run_is_shown_moved_aside_and_trained_once_more(trained, tmp_path, damage):
    suite, res0, (hit, intact) = trained
    res = tmp_path / "res"
    shutil.copytree(res0, res)
    which, how = DAMAGES[damage]
    victim = _files(res, hit)[which]
    how(victim)
    damaged_bytes = victim.read_bytes() if victim.exists() else None
    intact_mtime = run_path(res, intact.suite, intact.run_id).stat().st_mtime_ns

    state = run_state(res, hit)
    assert state.state == "damaged" and state.error
    assert run_state(res, intact).state == "done"
    st = runner.invoke(app, ["status", str(suite), "--results", str(res)])
    assert st.exit_code == 0 and "1 done, 0 running, 0 interrupted, 0 failed, 1 damaged, 0 missing" in st.output

    out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res), "--threads", "1"])
    assert out.exit_code == 0, out.output
    assert "1 already done, 1 to run" in out.output and "moved its files to" in out.output
    # trained exactly once more: the intact run is untouched, the damaged one is done and readable
    assert run_path(res, intact.suite, intact.run_id).stat().st_mtime_ns == intact_mtime
    for sp in (hit, intact):
        assert run_state(res, sp).state == "done"
        assert read_manifest(res, sp.suite, sp.run_id)["status"] == "done"
    assert set(pd.read_parquet(res)["run_id"]) == {hit.run_id, intact.run_id}
    # nothing was deleted: the damaged file lies under _damaged/, byte for byte as it was
    moved = list((res / hit.suite / "_damaged").rglob(f"{victim.parent.name}-{victim.name}"))
    assert [m.read_bytes() for m in moved] == ([damaged_bytes] if damaged_bytes is not None else [])
    again = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res), "--threads", "1"])
    assert again.exit_code == 0 and "2 already done, 0 to run" in again.output


@pytest.mark.parametrize("damage", [d if d == "parquet cut in half" else pytest.param(d, marks=pytest.mark.slow)
                                    for d in DAMAGES if DAMAGES[d][0] == "parquet" and "deleted" not in d])
def test_report_and_regress_leave_a_damaged_run_out_with_one_warning(trained, tmp_path, damage):
    suite, res0, (hit, intact) = trained
    res = tmp_path / "res"
    shutil.copytree(res0, res)
    DAMAGES[damage][1](run_path(res, hit.suite, hit.run_id))
    with pytest.raises(DamagedRun, match=hit.run_id):
        read_run(run_path(res, hit.suite, hit.run_id))
    warnings = []
    assert set(read_suite(res, hit.suite, warn=warnings.append)["run_id"]) == {intact.run_id}
    assert len(warnings) == 1 and hit.run_id in warnings[0]

    rep = runner.invoke(app, ["report", "st", "--results", str(res), "--out", str(tmp_path / "rep")])
    assert rep.exit_code == 0, rep.output
    assert sum(hit.run_id in ln and ln.startswith("warning:") for ln in rep.output.splitlines()) == 1
    assert "Traceback" not in rep.output

    base = tmp_path / "base.parquet"
    pd.DataFrame({"x": [1]}).to_parquet(base)  # never read: the update is refused first
    up = runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(res),
                             "--update-baseline"])
    assert up.exit_code == 2 and "no readable results" in up.output
    good = tmp_path / "good"
    shutil.copytree(res0, good)
    assert runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(good),
                               "--update-baseline"]).exit_code == 0
    reg = runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(res)])
    assert reg.exit_code == 2, reg.output  # not 1: that code means "a score regressed"
    assert "Traceback" not in reg.output and "could not be read" in reg.output


def test_the_repositorys_results_folder_holds_only_run_files():
    """README: ``pandas.read_parquet("results")`` loads every run, so no other Parquet file (a regression
    baseline) may lie where that glob meets it; the committed baseline is in baselines/."""
    import pyarrow.parquet as pq

    import ocean_bench
    from ocean_bench.regress import read_baseline

    repo = Path(ocean_bench.__file__).resolve().parents[1]
    results = repo / "results"
    for p in results.rglob("*.parquet"):
        if not any(part.startswith(("_", ".")) for part in p.relative_to(results).parts):
            assert {"run_id", "step", "final"} <= set(pq.read_schema(p).names), p
    assert len(read_baseline(repo / "baselines" / "ci.parquet"))


def test_pandas_reads_the_repositorys_results_folder():
    """README: ``pandas.read_parquet("results")`` works on a fresh clone. pyarrow reads every file under
    the folder except those in a ``_``- or ``.``-prefixed file or folder (manifests, samples, models), so
    those must all be Parquet run files (issue 32: results/README.md made the call fail)."""
    import ocean_bench

    results = Path(ocean_bench.__file__).resolve().parents[1] / "results"
    seen = [p for p in results.rglob("*") if p.is_file()
            and not any(part.startswith(("_", ".")) for part in p.relative_to(results).parts)]
    assert seen and [p for p in seen if p.suffix != ".parquet"] == []
    df = pd.read_parquet(results)
    assert set(df["run_id"]) == {p.stem for p in seen} and df["final"].any()


def _suite_file(tmp_path, seeds=2):
    p = tmp_path / "cc.toml"
    p.write_text(f'profile = "test"\nseeds = {seeds}\n[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\n'
                 'rollout = "mbpo"\n')
    return p


def _cli(*args):
    return [sys.executable, "-m", "ocean_bench.cli", *args]


@pytest.mark.slow
def test_two_concurrent_suites_on_one_folder_train_each_run_once(tmp_path):
    suite, res = _suite_file(tmp_path), tmp_path / "res"
    cmd = _cli("run", "suite", str(suite), "--results", str(res), "--threads", "1")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    trained = [ln.split()[-1] for out, _ in outs for ln in out.splitlines() if re.match(r"\[\d+/\d+\] done ", ln)]
    specs = load_suite(str(suite)).specs
    assert sorted(trained) == sorted(sp.run_id for sp in specs)  # each run trained by exactly one process
    for sp in specs:
        assert run_state(res, sp).state == "done"
        assert read_manifest(res, sp.suite, sp.run_id)["resumed_from_step"] == 0
        read_run(run_path(res, sp.suite, sp.run_id))


def _hold_lock(path):
    """A process that holds ``path`` (flock) until killed; returns it once the lock is held."""
    code = ("import fcntl, sys, time; f = open(sys.argv[1], 'a'); fcntl.flock(f, fcntl.LOCK_EX); "
            "print('held', flush=True); time.sleep(600)")
    path.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.slow
def test_a_run_held_by_a_live_process_is_skipped_and_a_dead_holders_lock_is_taken_over(tmp_path):
    suite, res = _suite_file(tmp_path, seeds=1), tmp_path / "res"
    (spec,) = load_suite(str(suite)).specs
    holder = _hold_lock(Path(str(run_lock_path(res, spec)) + ".lock"))
    write_manifest(res, spec.suite, spec.run_id, {"run_id": spec.run_id, "status": "running",
                                                  "host": socket.gethostname(), "pid": holder.pid})
    args = ["run", "suite", str(suite), "--results", str(res), "--threads", "1"]
    live = runner.invoke(app, args)
    assert live.exit_code == 0 and "1 skipped (another process has them)" in live.output, live.output
    assert run_state(res, spec).state == "running" and not run_path(res, spec.suite, spec.run_id).exists()

    holder.kill()  # the holder dies: its lock is free, its manifest says running with a dead pid
    holder.wait()
    assert run_state(res, spec).state == "interrupted"
    out = runner.invoke(app, args)
    assert out.exit_code == 0 and "1 finished, 0 failed" in out.output, out.output
    assert run_state(res, spec).state == "done"
    read_run(run_path(res, spec.suite, spec.run_id))


def test_a_failed_final_write_is_recorded_in_the_manifest(tmp_path, monkeypatch):
    """The folders are writable when the run starts (checked), but the final Parquet write fails: the
    run is not reported done, and its manifest says failed with the reason (not 'running' forever)."""
    from test_end_to_end import tiny_spec

    import ocean_bench.train as train
    from ocean_bench.store import StoreWriteError

    def refuse(root, suite, run_id, df):
        raise StoreWriteError(f"cannot write {run_path(root, suite, run_id)} (No space left on device)")

    monkeypatch.setattr(train, "write_run", refuse)
    spec = tiny_spec(seed=7)
    with pytest.raises(StoreWriteError, match="No space left"):
        train.run(spec, tmp_path)
    man = read_manifest(tmp_path, spec.suite, spec.run_id)
    assert man["status"] == "failed" and "No space left on device" in man["error"]
    assert run_state(tmp_path, spec).state == "failed" and not run_path(tmp_path, spec.suite, spec.run_id).exists()


def test_a_run_file_holding_another_runs_rows_is_damaged(tmp_path):
    from report_fixtures import write_synthetic_run

    rid = write_synthetic_run(tmp_path, "s", "hopper-random-v2", "mopo", "mbpo", 0, [1.0, 2.0])
    src = run_path(tmp_path, "s", rid)
    read_run(src)
    copy = src.with_name("hopper-random-mopo-mbpo-s1-000000000000.parquet")
    shutil.copy(src, copy)
    with pytest.raises(DamagedRun, match=f"holds rows of {rid}"):
        read_run(copy)


def _check_writable_many(root: str) -> int:
    from ocean_bench.store import check_writable

    for _ in range(200):
        check_writable(Path(root), "race")
    return 0


def test_concurrent_writability_checks_do_not_trip_each_other(tmp_path):
    """Two worker processes starting their populations at once each check the same folders; each
    uses its own probe file, so neither deletes the other's (found as a FileNotFoundError)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        assert list(pool.map(_check_writable_many, [str(tmp_path)] * 4)) == [0, 0, 0, 0]
    assert not any(p.name.startswith(".write-check") for p in (tmp_path / "race").rglob("*"))
