"""The committed evidence (issue 20): ``results/evidence/`` holds finished runs of ``suites/evidence.toml``
as the code expands it now, ``baselines/evidence.parquet`` is exactly their final scores, and
``reports/evidence/`` is their rendering, and ``results/evidence/_dynamics/`` holds exactly the dynamics
models they used (so that a later session continues the suite with the same model). (The suite may be
only partly run: these check the runs that are there; the README says which cells are.)"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import torch

from ocean_bench import regress as rg
from ocean_bench.report import write_report
from ocean_bench.schedule import run_state
from ocean_bench.store import read_manifest, read_run
from ocean_bench.suites import load_suite

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "results"
RUNS = sorted((RESULTS / "evidence" / "runs").glob("*.parquet"))
MODELS = sorted((RESULTS / "evidence" / "_dynamics").glob("*.pt"))

# until the first evidence runs are committed (issue 20) there is nothing to check; the skip shows in -ra
pytestmark = pytest.mark.skipif(not RUNS, reason="no evidence runs committed yet (results/evidence/runs/)")


def test_committed_evidence_runs_are_finished_runs_of_the_current_suite():
    specs = {sp.run_id: sp for sp in load_suite("evidence").specs}
    assert RUNS, "results/evidence/runs/ holds no run"
    for f in RUNS:
        assert f.stem in specs, (f"{f.name} is not a run of suites/evidence.toml as the code expands it now (did a "
                                 "default change its config hash?): the committed evidence no longer describes "
                                 "this code; re-run `ocean-bench run suite evidence` and commit its results")
        assert run_state(RESULTS, specs[f.stem]).state == "done", f.name


def test_evidence_baseline_is_exactly_the_committed_runs_final_scores():
    base = rg.read_baseline(REPO / "baselines" / "evidence.parquet")
    current = rg.final_scores(pd.concat([read_run(f) for f in RUNS]))
    assert sorted(base["run_id"]) == sorted(current["run_id"])
    verdicts = rg.compare(base, current)
    assert verdicts and all(v.ok and v.delta == 0 for v in verdicts)


def test_committed_evidence_report_is_the_rendering_of_the_committed_runs(tmp_path):
    write_report(RESULTS, "evidence", tmp_path)
    committed = REPO / "reports" / "evidence"
    texts = ["report.md", *(f"tables/{p.name}" for p in sorted((tmp_path / "evidence" / "tables").glob("*.md")))]
    for name in texts:
        assert (tmp_path / "evidence" / name).read_text() == (committed / name).read_text(), (
            f"reports/evidence/{name} is not the rendering of results/evidence: `ocean-bench report evidence`")
    figures = {p.name for p in (tmp_path / "evidence" / "figures").glob("*.png")}
    assert figures and figures == {p.name for p in (committed / "figures").glob("*.png")}


def test_committed_dynamics_models_are_the_ones_the_committed_runs_used():
    specs = {sp.run_id: sp for sp in load_suite("evidence").specs}
    used: dict[str, set[str]] = {}  # task -> the holdout errors of the model its runs' manifests record
    for f in RUNS:
        dyn = read_manifest(RESULTS, "evidence", f.stem)["dynamics"]
        used.setdefault(specs[f.stem].data.task, set()).add(json.dumps(dyn["holdout_mse"]))
    by_task = {m.name.rsplit("-", 1)[0]: m for m in MODELS}  # <task>-<cache key>.pt, the cache's file name
    # each task with runs has its model, one per task, of the suite's tasks only (a task whose runs
    # are still to come may already have the model they will use)
    tasks = {sp.data.task for sp in specs.values()}
    assert len(by_task) == len(MODELS) and set(used) <= set(by_task) <= tasks, (
        "results/evidence/_dynamics/ must hold one model per task of the suite, and each task's with runs")
    for task, m in by_task.items():
        if task not in used:
            continue
        record = json.loads(torch.load(m, weights_only=True)["record"])
        assert used[task] == {json.dumps(record["holdout_mse"])}, f"{m.name} is not the model the runs used"
