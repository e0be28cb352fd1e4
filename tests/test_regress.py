"""The regression check: tolerance rule, verdicts, JUnit, and the CLI's exit codes."""

import math
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from typer.testing import CliRunner

from ocean_bench import regress as rg
from ocean_bench.cli import app
from ocean_bench.store import write_run
from ocean_bench.suites import load_suite

runner = CliRunner()


def _cell_rows(scores, rollout="mbpo", hashes=None, task="hopper-random-v2", explored=None):
    return pd.DataFrame({
        "task": task, "algo": "mopo", "rollout": rollout, "n": 10, "delta": "0.5", "u_T": "mean",
        "selection": "min", "estimator": "max_aleatoric", "lam": 1.0, "profile": "test",
        "seed": range(len(scores)), "config_hash": hashes or [f"h{i}" for i in range(len(scores))],
        "run_id": [f"r{rollout}{i}" for i in range(len(scores))], "score": scores,
        "frac_explored": explored if explored is not None else [0.0] * len(scores)})


def test_tolerance_is_the_welch_interval_with_a_floor():
    b, c = np.array([10.0, 12.0, 14.0, 11.0]), np.array([9.0, 15.0, 13.0, 17.0])
    vb, vc = b.var(ddof=1) / 4, c.var(ddof=1) / 4
    nu = (vb + vc) ** 2 / (vb**2 / 3 + vc**2 / 3)
    want = stats.t.ppf(0.975, nu) * math.sqrt(vb + vc)
    assert rg.tolerance(b, c, 0.5, 0.05) == pytest.approx(want)
    assert rg.tolerance(b, c, 100.0, 0.05) == 100.0
    assert rg.tolerance(np.array([1.0]), c, 3.0, 0.05) == 3.0  # one seed: only the floor


@pytest.mark.parametrize("current,verdict", [
    ([10.0, 11.0, 12.0, 11.0], "ok"),
    ([1.0, 2.0, 3.0, 2.0], "regressed"),
    ([30.0, 31.0, 32.0, 31.0], "improved"),
])
def test_score_verdicts(current, verdict):
    base = _cell_rows([10.0, 11.0, 12.0, 11.5])
    (v,) = rg.compare(base, _cell_rows(current))
    assert v.verdict == verdict and v.ok == (verdict == "ok")
    assert v.delta == pytest.approx(np.mean(current) - 11.125)


def test_a_change_in_exploration_fails_even_when_the_scores_hide_it():
    """OCEAN storing no exploration transitions any more (the planted no-exploration break) moves the
    score by less than its tolerance at CI scale but its explored fraction from ~0.4 to 0."""
    base = _cell_rows([10.0, 11.0, 12.0, 11.5], rollout="ocean", explored=[0.41, 0.43, 0.40, 0.42])
    same = _cell_rows([11.0, 10.0, 12.5, 11.0], rollout="ocean", explored=[0.42, 0.40, 0.43, 0.41])
    dead = _cell_rows([11.0, 10.0, 12.5, 11.0], rollout="ocean", explored=[0.0, 0.0, 0.0, 0.0])
    assert rg.compare(base, same)[0].verdict == "ok"
    (v,) = rg.compare(base, dead)
    assert v.verdict == "rollouts changed" and not v.ok
    assert (v.explored_baseline, v.explored_current) == (pytest.approx(0.415), 0.0)
    # a tiny drift within the floor is fine; NaN (a model-free run has no rollouts) is not judged
    assert rg.compare(base, _cell_rows([11.0] * 4, rollout="ocean", explored=[0.44] * 4))[0].verdict == "ok"
    nan = _cell_rows([11.0] * 4, rollout="ocean", explored=[float("nan")] * 4)
    assert rg.compare(nan, nan)[0].verdict == "ok"


def test_config_change_and_missing_are_their_own_verdicts():
    base = pd.concat([_cell_rows([5.0, 6.0]), _cell_rows([5.0, 6.0], rollout="ocean")])
    cur = _cell_rows([5.0, 6.0], hashes=["h0", "CHANGED"])
    verdicts = {v.cell[2]: v.verdict for v in rg.compare(base, cur)}
    assert verdicts == {"mbpo": "config changed", "ocean": "missing"}
    fewer = _cell_rows([5.0])
    assert rg.compare(_cell_rows([5.0, 6.0]), fewer)[0].verdict == "missing"


def test_junit_has_one_case_per_cell_and_failures():
    base = pd.concat([_cell_rows([5.0, 6.0, 5.5, 6.5]), _cell_rows([5.0, 6.0, 5.5, 6.5], rollout="ocean")])
    cur = pd.concat([_cell_rows([5.0, 6.0, 5.5, 6.5]), _cell_rows([50.0, 60.0, 55.0, 58.0], rollout="ocean")])
    assert [v.verdict for v in rg.compare(base, cur)] == ["ok", "improved"]
    root = ET.fromstring(rg.junit_xml(rg.compare(base, cur), "ci"))
    assert root.get("tests") == "2" and root.get("failures") == "1"
    failed = [tc.get("name") for tc in root.iter("testcase") if tc.find("failure") is not None]
    assert failed == ["hopper-random-v2 mopo+ocean"]


# -- the CLI, on a results store written for a small suite ---------------------------------


def _store(tmp_path, scores_by_rollout, extra: str = ""):
    tmp_path.mkdir(parents=True, exist_ok=True)
    suite = tmp_path / "reg.toml"
    suite.write_text(textwrap.dedent("""
        profile = "test"
        seeds = 3
        [[matrix]]
        task = ["hopper-random-v2"]
        algo = ["mopo"]
        rollout = ["mbpo", "ocean"]
    """) + extra)
    res = tmp_path / "res"
    for sp in load_suite(str(suite)).specs:
        r = sp.rollout
        if r.strategy not in scores_by_rollout:  # a suite only partly run
            continue
        score = scores_by_rollout[r.strategy][sp.seed]
        df = pd.DataFrame([{"run_id": sp.run_id, "task": sp.data.task, "algo": sp.agent.algo, "rollout": r.strategy,
                            "n": r.n, "delta": str(r.delta), "u_T": str(r.u_T), "selection": r.selection,
                            "estimator": r.estimator, "lam": r.lam, "profile": sp.profile, "seed": sp.seed,
                            "config_hash": sp.config_hash, "step": 1000, "final": True,
                            "normalized_score_mean": score}])
        write_run(res, sp.suite, sp.run_id, df)
    return suite, res


def test_cli_update_then_pass_then_fail(tmp_path):
    good = {"mbpo": [10.0, 11.0, 12.0], "ocean": [20.0, 21.0, 22.0]}
    suite, res = _store(tmp_path, good)
    base = tmp_path / "baselines" / "reg.parquet"
    up = runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(res),
                             "--update-baseline"])
    assert up.exit_code == 0 and base.exists(), up.output
    same = runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(res)])
    assert same.exit_code == 0, same.output
    assert "2 of 2 cells within tolerance" in same.output

    bad = {"mbpo": [10.0, 11.0, 12.0], "ocean": [2.0, 1.0, 3.0]}
    suite, res2 = _store(tmp_path / "b", bad)
    junit = tmp_path / "j.xml"
    out = runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(res2),
                              "--junit", str(junit)])
    assert out.exit_code == 1 and "regressed" in out.output
    assert ET.parse(junit).getroot().get("failures") == "1"


def test_cli_usage_errors_exit_2(tmp_path):
    suite, res = _store(tmp_path, {"mbpo": [1.0] * 3, "ocean": [1.0] * 3})
    missing = runner.invoke(app, ["regress", str(suite), "--baseline", str(tmp_path / "nope.parquet"),
                                  "--results", str(res)])
    assert missing.exit_code == 2 and "--update-baseline" in missing.output
    junk = tmp_path / "junk.parquet"
    junk.write_text("not parquet")
    out = runner.invoke(app, ["regress", str(suite), "--baseline", str(junk), "--results", str(res)])
    assert out.exit_code == 2 and "junk.parquet" in out.output
    partial = runner.invoke(app, ["regress", str(suite), "--baseline", str(tmp_path / "x.parquet"),
                                  "--results", str(tmp_path / "empty"), "--update-baseline"])
    assert partial.exit_code == 2 and "run the suite first" in partial.output


def _flat(result) -> str:
    """The CLI's output with rich's line wrapping undone (it wraps at the terminal's width, and a long
    tmp_path moves the breaks)."""
    return " ".join(result.output.split())


def test_cli_only_makes_and_judges_the_baseline_of_the_cells_it_selects(tmp_path):
    """A suite partly run (only its mbpo cell): the baseline of the finished cells is made with --only, and
    regress judges the baseline's cells (with --only: those it selects)."""
    suite, res = _store(tmp_path, {"mbpo": [10.0, 11.0, 12.0]})
    base = tmp_path / "partial.parquet"
    args = ["regress", str(suite), "--baseline", str(base), "--results", str(res)]
    whole = runner.invoke(app, [*args, "--update-baseline"])
    assert whole.exit_code == 2 and "3 of 6 runs" in _flat(whole)
    up = runner.invoke(app, [*args, "--update-baseline", "--only", "rollout=mbpo"])
    assert up.exit_code == 0 and "3 runs in 1 cells" in _flat(up), up.output
    assert set(pd.read_parquet(base)["rollout"]) == {"mbpo"}
    for extra in ([], ["--only", "rollout=mbpo"]):
        out = runner.invoke(app, [*args, *extra])
        assert out.exit_code == 0 and "1 of 1 cells within tolerance" in _flat(out), out.output
    none = runner.invoke(app, [*args, "--only", "rollout=ocean"])  # no baseline cell selected: nothing to judge
    assert none.exit_code == 2 and "has no cell to judge among the runs --only rollout=ocean" in _flat(none)
    nothing = runner.invoke(app, [*args, "--only", "rollout=greedy"])
    assert nothing.exit_code == 2 and "no run matches --only rollout=greedy" in _flat(nothing)


def test_cell_of_a_spec_is_the_cell_of_its_result_rows(tmp_path):
    suite, res = _store(tmp_path, {"mbpo": [1.0] * 3, "ocean": [2.0] * 3})
    scores = rg.final_scores(pd.concat([pd.read_parquet(f) for f in sorted((res / "reg" / "runs").glob("*.parquet"))]))
    by_run = {row.run_id: tuple(getattr(row, c) for c in rg.CELL) for row in scores.itertuples()}
    for sp in load_suite(str(suite)).specs:
        assert rg.cell_of(sp) == by_run[sp.run_id]


def _recorded(scores, cpu="AMD EPYC", numerics="portable-v2"):
    rows = _cell_rows(scores)
    record = {"numerics": numerics, "torch_threads": 1, "torch_interop_threads": 1, "cpu_model": cpu,
              "device_name": "cpu", "torch": "2.13.0+cpu", "numpy": "2.4.6", "gymnasium": "1.4.0", "mujoco": "4.2.0"}
    for k, v in record.items():
        rows[f"record_{k}"] = v
    return rows


def test_exact_judging_names_the_cpu_models_and_the_path_when_numbers_differ():
    base = _recorded([10.0, 11.0, 12.0])
    (same,) = rg.compare(base, _recorded([10.0, 11.0, 12.0], cpu="Intel Xeon"))
    assert same.mode == "exact" and same.verdict == "ok" and same.why == ""
    (drift,) = rg.compare(base, _recorded([10.0, 11.0, 12.000001], cpu="Intel Xeon"))
    assert drift.mode == "exact" and drift.verdict == "numbers differ under the same record"
    assert drift.why == "baseline on AMD EPYC, current on Intel Xeon, numeric path portable-v2"
    assert "baseline on AMD EPYC, current on Intel Xeon" in rg.junit_xml([drift], "ci")


def test_a_baseline_of_the_portable_path_of_before_is_judged_statistically_and_says_why(tmp_path):
    (v,) = rg.compare(_recorded([10.0, 11.0, 12.0], numerics="portable"), _recorded([10.0, 11.0, 12.000001]))
    assert v.mode == "statistical" and v.verdict == "ok"
    assert v.why == "their records differ from the baseline's: numerics portable -> portable-v2"
    (old,) = rg.compare(_cell_rows([10.0, 11.0, 12.0]), _recorded([10.0, 11.0, 12.0]))
    assert old.mode == "statistical" and old.why == "the baseline has no compute record"


def test_a_baseline_that_is_a_folder_or_of_another_suite_says_so_and_missing_cells_are_not_judged(tmp_path):
    suite, res = _store(tmp_path, {"mbpo": [10.0, 11.0, 12.0], "ocean": [20.0, 21.0, 22.0]})
    args = ["regress", str(suite), "--results", str(res)]
    folder = runner.invoke(app, [*args, "--baseline", str(tmp_path)])
    assert folder.exit_code == 2 and f"baseline {tmp_path} is a folder; a baseline is one Parquet file" in _flat(folder)

    ci = Path(__file__).resolve().parents[1] / "baselines" / "ci.parquet"  # the ci suite's, not this one's
    other = runner.invoke(app, [*args, "--baseline", str(ci)])
    assert other.exit_code == 2, other.output
    assert (f"baseline {ci} has no cell of suite reg: its runs are of profile ci on halfcheetah-random-v2; pass "
            "suite reg's own baseline") in _flat(other)

    base = tmp_path / "reg.parquet"
    assert runner.invoke(app, [*args, "--baseline", str(base), "--update-baseline"]).exit_code == 0
    _, part = _store(tmp_path / "part", {"mbpo": [10.0, 11.0, 12.0]})  # the ocean cell not run
    out = runner.invoke(app, ["regress", str(suite), "--results", str(part), "--baseline", str(base)])
    assert "1 of 2 cells within tolerance (0 judged exactly, 1 by the statistical tolerance, 1 missing: not judged)" \
        in _flat(out), out.output


def test_config_changed_names_the_keys_that_changed(tmp_path):
    """The baseline keeps each run's hashed config: a cell whose runs now have another config (a setting
    outside the cell key) says which keys changed, and from what to what; a baseline without configs says
    it cannot name them."""
    scores = {"mbpo": [10.0, 11.0, 12.0], "ocean": [20.0, 21.0, 22.0]}
    suite, res = _store(tmp_path / "a", scores)
    base = tmp_path / "base.parquet"
    up = runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(res),
                             "--update-baseline"])
    assert up.exit_code == 0, up.output
    assert pd.read_parquet(base)["config"].str.startswith("{").all()
    changed = '"agent.penalty_coef" = 2.5\n"dynamics.logvar_loss_coef" = 0.03\n'
    suite, res = _store(tmp_path / "b", scores, extra=changed)
    out = runner.invoke(app, ["regress", str(suite), "--baseline", str(base), "--results", str(res)],
                        env={"COLUMNS": "400"})
    assert out.exit_code == 1, out.output
    text = _flat(out)
    assert text.count("config changed (changed: agent.penalty_coef None -> 2.5; dynamics.logvar_loss_coef ") == 2, text
    assert "-> 0.03)" in text
    old = tmp_path / "old.parquet"
    pd.read_parquet(base).drop(columns="config").to_parquet(old)
    out = runner.invoke(app, ["regress", str(suite), "--baseline", str(old), "--results", str(res)],
                        env={"COLUMNS": "400"})
    assert out.exit_code == 1 and "config changed (the baseline keeps no configs to name the keys" in _flat(out)
