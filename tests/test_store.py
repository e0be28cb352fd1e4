"""The store validates what it reads: a damaged run is shown as damaged, moved aside (never deleted)
and trained again by the next `run suite`; `report` and `regress` leave it out with a warning."""

import shutil
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from ocean_bench.cli import app
from ocean_bench.schedule import run_state
from ocean_bench.store import DamagedRun, manifest_path, read_manifest, read_run, read_suite, run_path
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
    d = tmp_path_factory.mktemp("store")
    suite = d / "st.toml"
    suite.write_text(textwrap.dedent("""
        profile = "test"
        seeds = 2
        [[matrix]]
        task = "hopper-random-v2"
        algo = "mopo"
        rollout = "mbpo"
    """))
    res = d / "res"
    out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res), "--threads", "1"])
    assert out.exit_code == 0, out.output
    return suite, res, load_suite(str(suite)).specs


def _files(res, spec):
    return {"manifest": manifest_path(res, spec.suite, spec.run_id), "parquet": run_path(res, spec.suite, spec.run_id)}


@pytest.mark.slow
@pytest.mark.parametrize("damage", list(DAMAGES))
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


@pytest.mark.slow
@pytest.mark.parametrize("damage", [d for d in DAMAGES if DAMAGES[d][0] == "parquet" and "deleted" not in d])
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
