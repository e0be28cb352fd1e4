"""The compute record (what a run's numbers depend on beyond its config): in manifests, result rows and
dynamics models; a resumed or retrained run keeps its recorded thread count and grouping unless told
otherwise; status and report flag cells whose runs differ in it."""


import pandas as pd
import pytest
import torch
from report_fixtures import write_synthetic_run
from suite_fixtures import train_mopo_suite
from typer.testing import CliRunner

import ocean_bench.schedule.local as local
from ocean_bench.cli import app
from ocean_bench.config import RunSpec
from ocean_bench.record import COLUMNS, DEPENDS_ON, compute_record, differences, distinct
from ocean_bench.report.results import load_results
from ocean_bench.schedule import plan_threads, recorded_populations
from ocean_bench.store import manifest_path, move_aside, previous_manifest, read_manifest, run_path, write_manifest

runner = CliRunner()


def _spec(seed=0, suite="rec"):
    from ocean_bench.config import override

    return override(RunSpec(), suite=suite, seed=seed)


def test_the_record_names_threads_cpu_device_and_versions():
    import gymnasium
    import mujoco
    import numpy

    rec = compute_record()
    assert rec["torch_threads"] == torch.get_num_threads()
    assert rec["torch_interop_threads"] == torch.get_num_interop_threads()
    assert rec["cpu_model"] and rec["device_name"] == "cpu"
    assert (rec["torch"], rec["numpy"], rec["gymnasium"], rec["mujoco"]) == (
        torch.__version__, numpy.__version__, gymnasium.__version__, mujoco.__version__)
    assert set(DEPENDS_ON) <= set(rec)


def test_differences_and_distinct_compare_only_what_both_sides_recorded():
    a, b = {"torch_threads": 1, "cpu_model": "A"}, {"torch_threads": 2, "cpu_model": "A", "numpy": "2"}
    assert differences(a, b) == ["torch_threads 1 -> 2"]
    assert differences(None, b) == []
    assert distinct([a, b, {"torch_threads": 1}]) == {"torch_threads": [1, 2]}
    assert distinct([a, a]) == {}


def test_previous_manifest_is_the_runs_own_else_the_newest_moved_aside(tmp_path):
    spec = _spec()
    assert previous_manifest(tmp_path, spec.suite, spec.run_id) is None
    write_manifest(tmp_path, spec.suite, spec.run_id, {"status": "running", "record": {"torch_threads": 3}})
    assert previous_manifest(tmp_path, spec.suite, spec.run_id)["record"] == {"torch_threads": 3}
    move_aside(tmp_path, spec.suite, spec.run_id)
    assert not manifest_path(tmp_path, spec.suite, spec.run_id).exists()
    assert previous_manifest(tmp_path, spec.suite, spec.run_id)["record"] == {"torch_threads": 3}


def _previous(root, spec, **record):
    write_manifest(root, spec.suite, spec.run_id, {"status": "running", "population": [spec.seed],
                                                   "record": {**compute_record(), **record}})


def test_a_resumed_run_keeps_its_recorded_threads_unless_asked_and_then_says_so(tmp_path):
    fresh, old = _spec(0), _spec(1)
    _previous(tmp_path, old, torch_threads=1)
    threads, warnings = plan_threads(tmp_path, [[fresh], [old]], requested=None, default=4)
    assert threads == [4, 1] and warnings == []
    threads, warnings = plan_threads(tmp_path, [[fresh], [old]], requested=2, default=4)
    assert threads == [2, 2]
    assert len(warnings) == 1 and old.run_id in warnings[0] and "1 torch threads" in warnings[0]


def test_a_previous_record_of_another_cpu_or_version_is_warned_about(tmp_path):
    spec = _spec()
    _previous(tmp_path, spec, cpu_model="Some Other CPU", torch="1.0")
    threads, warnings = plan_threads(tmp_path, [[spec]], requested=None, default=2)
    assert len(warnings) == 1 and "cpu_model Some Other CPU ->" in warnings[0] and "torch 1.0 ->" in warnings[0]


def test_a_resumed_population_keeps_its_recorded_grouping_unless_asked(tmp_path):
    specs = [_spec(s) for s in range(3)]
    for sp, pop in zip(specs, ([0, 1], [0, 1], [2])):
        write_manifest(tmp_path, sp.suite, sp.run_id, {"status": "running", "population": pop})
    pops, warnings = recorded_populations(tmp_path, [specs], explicit=False)
    assert [[sp.seed for sp in p] for p in pops] == [[0, 1], [2]] and warnings == []
    pops, warnings = recorded_populations(tmp_path, [specs], explicit=True)
    assert [[sp.seed for sp in p] for p in pops] == [[0, 1, 2]] and len(warnings) == 3


def test_report_notes_a_cell_whose_runs_ran_under_different_records(tmp_path):
    for seed in (0, 1):
        run_id = write_synthetic_run(tmp_path, "mix", "hopper-medium-v2", "mopo", "ocean", seed, [1.0, 2.0])
        df = pd.read_parquet(run_path(tmp_path, "mix", run_id))
        df[COLUMNS["torch_threads"]] = seed + 1
        df[COLUMNS["cpu_model"]] = "AMD EPYC"
        df.to_parquet(run_path(tmp_path, "mix", run_id), index=False)
    write_synthetic_run(tmp_path, "mix", "hopper-medium-v2", "mopo", "mbpo", 0, [1.0, 2.0])
    notes = load_results(tmp_path, "mix").notes
    mixed = [n for n in notes if "different records" in n]
    assert len(mixed) == 1 and "MOPO+OCEAN" in mixed[0] and "torch_threads 1 / 2" in mixed[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One test-profile MOPO run trained at one torch thread: (suite file, results root, spec)."""
    suite, res, (spec,) = train_mopo_suite(tmp_path_factory.mktemp("record"), "rec", seeds=1)
    return suite, res, spec


def test_manifest_rows_and_dynamics_model_carry_the_record(trained):
    _, res, spec = trained
    man = read_manifest(res, spec.suite, spec.run_id)
    assert man["record"]["torch_threads"] == 1 and man["record"]["cpu_model"] == compute_record()["cpu_model"]
    assert man["dynamics"]["record"]["torch"] == torch.__version__
    df = pd.read_parquet(run_path(res, spec.suite, spec.run_id))
    assert (df[COLUMNS["torch_threads"]] == 1).all() and (df[COLUMNS["mujoco"]] == man["record"]["mujoco"]).all()


@pytest.mark.slow
def test_a_damaged_run_retrained_by_run_suite_keeps_its_threads_and_numbers(trained, tmp_path, monkeypatch):
    import shutil

    suite, res0, spec = trained
    res = tmp_path / "res"
    shutil.copytree(res0, res)
    original = pd.read_parquet(run_path(res, spec.suite, spec.run_id))
    monkeypatch.setattr(local, "threads_per_worker", lambda workers: 3)  # the default would be another count

    run_path(res, spec.suite, spec.run_id).write_bytes(b"")  # damaged: moved aside and trained again
    out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res)])
    assert out.exit_code == 0, out.output
    assert "torch threads" not in out.output  # it continued with its recorded count, nothing to warn about
    again = pd.read_parquet(run_path(res, spec.suite, spec.run_id))
    assert read_manifest(res, spec.suite, spec.run_id)["record"]["torch_threads"] == 1
    cols = ["step", "normalized_score_mean", "return_mean", "critic_loss", "actor_loss", "q_mean"]
    pd.testing.assert_frame_equal(again[cols], original[cols])  # bit for bit

    run_path(res, spec.suite, spec.run_id).write_bytes(b"")
    out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res), "--threads", "2"])
    assert out.exit_code == 0, out.output
    assert "ran with 1 torch threads before; it continues with 2 as --threads asks" in " ".join(out.output.split())
    man = read_manifest(res, spec.suite, spec.run_id)
    assert man["record"]["torch_threads"] == 2 and man["previous_record"]["torch_threads"] == 1


def test_status_flags_a_cell_whose_runs_ran_under_different_thread_counts(trained, tmp_path):
    import shutil

    suite, res0, spec = trained
    res = tmp_path / "res"
    shutil.copytree(res0, res)
    out = runner.invoke(app, ["status", str(suite), "--results", str(res)])
    assert out.exit_code == 0 and "different records" not in out.output
    man = read_manifest(res, spec.suite, spec.run_id)
    man.update(resumed_from_step=500, previous_record={**man["record"], "torch_threads": 2})
    write_manifest(res, spec.suite, spec.run_id, man)
    out = runner.invoke(app, ["status", str(suite), "--results", str(res)])
    assert out.exit_code == 0
    assert "different records (torch_threads 1 / 2)" in " ".join(out.output.split())
