"""``ocean-bench report``: tables cell by cell on a synthetic store with known numbers, the
statistics on hand-checkable cases, figures, formats, determinism and the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from report_fixtures import OFFSETS, write_suite_file, write_synthetic_run, write_synthetic_samples
from typer.testing import CliRunner

from ocean_bench import OceanBenchError
from ocean_bench.cli import app
from ocean_bench.report import stats, write_report
from ocean_bench.report.figures import DensityRegion, coverage, figure3, pca_fit
from ocean_bench.report.formats import latex, markdown, to_grid
from ocean_bench.report.paper import PAPER_TASKS, norm_value, paper_score, short_task
from ocean_bench.report.results import load_results
from ocean_bench.report.summary import improvements, method_aggregates
from ocean_bench.report.tables import build_tables

runner = CliRunner()


def _grid(res, name):
    (table,) = [t for t in build_tables(res) if t.name == name]
    return to_grid(table)


def _row(grid, label):
    (row,) = [r for r in grid.rows if r[0].text == label]
    return {h: e for h, e in zip(grid.header, row)} | {"_": row}


# --- Table 1 on the repository's table1 suite (9 tasks x 2 methods x 8 seeds) --------------------


@pytest.fixture(scope="module")
def table1(tmp_path_factory):
    """MOPO scores 40 + 2i on the i-th paper task, MOPO+OCEAN 50 + 2i, + OFFSETS[seed]; the final
    evaluation is the second, 10 above the first. Hopper-m-e +OCEAN has seeds 0-2 only; walker2d-m-e
    MOPO has no run."""
    root = tmp_path_factory.mktemp("t1") / "results"
    for i, task in enumerate(PAPER_TASKS):
        for rollout, base in (("mbpo", 40 + 2 * i), ("ocean", 50 + 2 * i)):
            seeds = range(8)
            if task == "hopper-medium-expert-v2" and rollout == "ocean":
                seeds = range(3)
            if task == "walker2d-medium-expert-v2" and rollout == "mbpo":
                seeds = range(0)
            for s in seeds:
                score = base + OFFSETS[s]
                write_synthetic_run(root, "table1", task, "mopo", rollout, s, [score - 10, score])
    return load_results(root, "table1")


def test_table1_cells_paper_and_difference(table1):
    g = _grid(table1, "table1")
    assert g.header == ["Task", "MOPO", "paper", "Δ", "MOPO+OCEAN", "paper", "Δ", "CQL (paper)",
                        "TD3+BC (paper)", "IQL (paper)"]
    assert [r[0].text for r in g.rows] == [short_task(t) for t in PAPER_TASKS] + ["Average"]
    row = _row(g, "hopper-m")["_"]
    # ours: mean (std ddof 0) of the final rows: 42 + OFFSETS -> 42.0 (2.3); paper 31.4 (25.7)
    assert [e.text for e in row] == ["hopper-m", "42.0 (2.3)", "31.4 (25.7)", "+10.6", "52.0 (2.3)",
                                     "87.4 (22.8)", "-35.4", "59.1", "60.8", "65.7"]
    assert [e.bold for e in row] == [False, False, False, False, True, True, False, False, False, False]


def test_table1_partial_and_missing_cells(table1):
    g = _grid(table1, "table1")
    row = _row(g, "hopper-m-e")["_"]
    # seeds 0-2 of 64 + OFFSETS: 61.5, std sqrt(2/3)
    assert row[4].text == "61.5 (0.8) [3/8 seeds]" and row[4].bold
    assert row[7].text == "111.4" and row[7].bold  # the paper's best in this row is CQL's
    row = _row(g, "walker2d-m-e")["_"]
    assert row[1].text == "— (0/8)" and row[1].missing and not row[1].bold
    assert row[3].text == "—"  # no difference without our number
    assert row[4].text == "66.0 (2.3)" and row[4].bold


def test_table1_average_row(table1):
    g = _grid(table1, "table1")
    avg = _row(g, "Average")["_"]
    # MOPO: 8 of 9 tasks, mean of 40..54 step 2 = 47; partial, so no std, no difference, not bold
    assert avg[1].text == "47.0 [8/9 tasks]" and not avg[1].bold
    assert avg[2].text == "77.4 (5.9)" and avg[3].text == "—"
    # OCEAN: all tasks; (522 - 64 + 61.5) / 9; std over the 3 common seeds of their task averages
    assert avg[4].text == "57.7 (0.8) [3/8 seeds]" and avg[4].bold
    assert avg[5].text == "92.5 (2.7)" and avg[5].bold
    assert avg[6].text == f"{(522 - 2.5) / 9 - 92.5:+.1f}"
    assert [e.text for e in avg[7:]] == ["80.35", "75.71", "79.13"]
    assert len(g.rows) - 1 in g.rules


def test_table1_caption_and_formats(table1):
    res = table1
    g = _grid(res, "table1")
    assert "final evaluation row" in g.caption and "paper profile" in g.caption
    assert "NOT the paper protocol" not in g.caption
    assert "d4rl f00dfeed00000000" in g.caption and "seeds per cell: 8 expected, 0-8 in the store" in g.caption
    md = markdown(g)
    assert "| hopper-m | 42.0 (2.3) | 31.4 (25.7) | +10.6 | **52.0 (2.3)** | **87.4 (22.8)** |" in md
    tex = latex(g, "tab:x")
    assert r"\textbf{52.0 (2.3)}" in tex and r"--- (0/8)" in tex and r"$\Delta$" in tex
    assert "\\midrule\nAverage" in tex


def test_caption_names_the_evaluation_env_and_model_file(tmp_path):
    import pandas as pd

    from ocean_bench.report.provenance import describe
    from ocean_bench.store import run_path

    new = write_synthetic_run(tmp_path, "s", "walker2d-medium-v2", "mopo", "mbpo", 0, [50.0])
    write_synthetic_run(tmp_path, "s", "hopper-medium-v2", "mopo", "mbpo", 0, [40.0])  # made before the columns
    path = run_path(tmp_path, "s", new)
    df = pd.read_parquet(path)
    df["eval_env_id"], df["eval_model_file"] = "Walker2d-v4", "walker2d.xml"
    df.to_parquet(path, index=False)
    text = describe(load_results(tmp_path, "s"))
    assert "data (task, source, fingerprint on evaluation env (model file)): " in text
    assert "walker2d-medium-v2 d4rl f00dfeed00000000 on Walker2d-v4 (walker2d.xml)" in text
    assert "hopper-medium-v2 d4rl f00dfeed00000000 on eval env not recorded" in text


def test_aggregates_table1(table1):
    res = table1
    aggs = {a.method: a for a in method_aggregates(res)}
    ocean = aggs["MOPO+OCEAN"]
    assert ocean.tasks == 9 and ocean.runs == 8 * 8 + 3
    pooled = np.concatenate([50 + 2 * i + OFFSETS[: 3 if i == 7 else 8] for i in range(9)])
    assert ocean.mean.point == pytest.approx(pooled.mean())
    assert ocean.iqm.point == pytest.approx(stats.iqm(pooled))
    assert ocean.mean.lo < ocean.mean.point < ocean.mean.hi
    (imp,) = improvements(res)
    # every task: each OCEAN seed (50 + 2i + o) vs each MOPO seed (40 + 2i + o'): always higher
    assert (imp.method, imp.base, imp.tasks) == ("MOPO+OCEAN", "MOPO", 8)
    assert imp.p.point == 1.0 and imp.p.lo == 1.0


# --- Table 3 (last-10 rule) on a small grid suite --------------------------------------------------


@pytest.fixture
def grid_store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_suite_file(tmp_path, "grid3", """
profile = "paper"
seeds = 2
[[matrix]]
task = "walker2d-medium-replay-v2"
algo = ["mopo"]
rollout = ["ocean"]
"rollout.u_T" = [1.0, 2.0, "mean"]
""")
    root = tmp_path / "results"
    for u_t, base in (("1.0", 80), ("2.0", 70), ("mean", 75)):
        for seed, off in ((0, -1.0), (1, 1.0)):
            scores = [base + off + k for k in range(1, 13)]  # last 10: base + off + 7.5; final: + 12
            write_synthetic_run(root, "grid3", "walker2d-medium-replay-v2", "mopo", "ocean", seed, scores, u_T=u_t)
    return root


def test_table3_last10_rule_and_paper(grid_store):
    res = load_results(grid_store, "grid3")
    tables = build_tables(res)
    assert [t.name for t in tables] == ["table3"]
    g = to_grid(tables[0])
    assert g.header == ["u_T", "MOPO+OCEAN", "paper", "Δ"]
    rows = {r[0].text: [e.text for e in r[1:]] for r in g.rows}
    assert rows == {"1": ["87.5 (1.0)", "86.3 (2.8)", "+1.2"], "2": ["77.5 (1.0)", "87.7 (4.0)", "-10.2"],
                    "mean": ["82.5 (1.0)", "90.7 (3.3)", "-8.2"]}
    assert [r[0].text for r in g.rows] == ["1", "2", "mean"]  # the paper's order
    assert [r[1].bold for r in g.rows] == [True, False, False]  # best u_T of our column
    assert [r[2].bold for r in g.rows] == [False, False, True]  # best u_T of the paper's column
    assert "last 10 evaluations" in g.caption and "Average" not in [r[0].text for r in g.rows]


# --- a suite no paper table covers (the smoke shape) -----------------------------------------------


@pytest.fixture
def smoke_store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_suite_file(tmp_path, "mini4", """
profile = "smoke"
seeds = 2
[[matrix]]
task = ["hopper-random-v2"]
algo = ["mopo"]
rollout = ["mbpo", "ocean", "noise", "truncation"]
""")
    root = tmp_path / "results"
    ids = {}
    for rollout, finals in (("mbpo", [5.0, 7.0]), ("ocean", [9.0]), ("truncation", [3.0, 3.0])):
        for seed, score in enumerate(finals):
            ids[rollout, seed] = write_synthetic_run(root, "mini4", "hopper-random-v2", "mopo", rollout, seed,
                                                     [score - 1, score], profile="smoke", source="builtin")
    rng = np.random.default_rng(0)
    data = rng.normal(size=(300, 4)) * np.array([3.0, 1.0, 0.5, 0.1])
    write_synthetic_samples(root, "mini4", ids["mbpo", 0], data, data[:100] * 0.5)
    write_synthetic_samples(root, "mini4", ids["ocean", 0], data, data[:100] * 1.5)
    return root


def test_generic_table_and_flags(smoke_store):
    res = load_results(smoke_store, "mini4")
    tables = build_tables(res)
    assert [t.name for t in tables] == ["cells"]
    g = to_grid(tables[0])
    assert g.title == "Results by cell"
    assert g.header == ["Task", "MOPO", "MOPO+OCEAN", "MOPO+noise", "MOPO+truncation"]  # no paper cell here
    (row,) = g.rows
    assert [e.text for e in row] == ["hopper-r", "6.0 (1.0)", "9.0 [1/2 seeds]", "— (0/2)", "3.0 (0.0)"]
    assert [e.bold for e in row] == [False, False, True, False, False]
    assert "NOT the paper protocol: smoke profile; builtin data, not D4RL." in g.caption


def test_figures_from_store(smoke_store):
    res = load_results(smoke_store, "mini4")
    f3 = figure3(res)  # no noise run: panel a (about noise) is left out
    assert f3 is not None and "Panels b:" in f3.caption and "not the paper's walker2d-medium-replay-v2" in f3.caption
    assert len(f3.figure.axes) == 1
    write_synthetic_run(smoke_store, "mini4", "hopper-random-v2", "mopo", "noise", 0, [1.0], profile="smoke",
                        source="builtin")
    f3 = figure3(load_results(smoke_store, "mini4"))
    assert "Panels a, b:" in f3.caption and len(f3.figure.axes) == 2
    assert [t.get_text() for t in f3.figure.axes[0].get_legend().get_texts()] == [
        "MOPO (2 seeds)", "MOPO+noise (1 seed)", "MOPO+OCEAN (1 seed)"]
    cov = coverage(res)
    assert cov is not None and len(cov.figure.axes) == 2
    legends = [t.get_text() for ax in cov.figure.axes for t in ax.get_legend().get_texts()]
    assert legends == ["dataset (300)", "model buffer (100)"] * 2


def test_pca_on_a_line():
    t = np.linspace(-1, 1, 50)
    x = np.stack([t, 2 * t, np.zeros_like(t)], axis=1)
    mu, scale, comps, ratio = pca_fit(x)
    assert ratio[0] == pytest.approx(1.0) and np.allclose(scale[2], 1.0)
    assert np.allclose(np.abs(comps[0]), [2 ** -0.5, 2 ** -0.5, 0], atol=1e-9)


def test_density_region_by_hand():
    # a standard normal: the 90% region is about the disc of radius sqrt(-2 ln 0.1) = 2.15
    pts = np.random.default_rng(0).normal(size=(20000, 2))
    region = DensityRegion(pts, np.array([-5.0, -5.0]), np.array([5.0, 5.0]))
    probe = np.array([[0.0, 0.0], [1.5, 0.0], [0.0, -3.0], [10.0, 0.0]])
    assert region.outside(probe, 0.9).tolist() == [False, False, True, True]
    assert np.mean(region.outside(pts, 0.9)) == pytest.approx(0.1, abs=0.02)


def test_report_files_html_and_determinism(smoke_store, tmp_path):
    a = write_report(smoke_store, "mini4", tmp_path / "out1")
    b = write_report(smoke_store, "mini4", tmp_path / "out2")
    rel = sorted(p.relative_to(tmp_path / "out1") for p in a)
    assert rel == sorted(p.relative_to(tmp_path / "out2") for p in b)
    names = {str(p) for p in rel}
    assert {"mini4/index.html", "mini4/report.md", "mini4/tables/cells.md", "mini4/tables/cells.tex",
            "mini4/tables/aggregates.md", "mini4/figures/figure3.png", "mini4/figures/figure3.svg",
            "mini4/figures/coverage.png", "mini4/figures/curves.svg"} <= names
    for p in rel:
        assert (tmp_path / "out1" / p).read_bytes() == (tmp_path / "out2" / p).read_bytes(), p
    page = (tmp_path / "out1" / "mini4" / "index.html").read_text()
    assert page.count("data:image/png;base64,") == 4
    assert "http://" not in page.replace("http://www.w3.org", "") and "<link" not in page and "<script" not in page
    assert "NOT the paper protocol" in page and "9.0 [1/2 seeds]" in page


def test_results_without_a_suite_file(tmp_path):
    root = tmp_path / "results"
    write_synthetic_run(root, "adhoc", "hopper-medium-v2", "mopo", "ocean", 3, [1.0, 2.0])
    res = load_results(root, "adhoc")
    assert any("suite file not usable" in n for n in res.notes)
    (t,) = build_tables(res)
    # a Table 1 cell, so the paper's number is there; expected seeds = what the store has
    assert [e.text for e in to_grid(t).rows[0]] == ["hopper-m", "2.0 [1 seed]", "87.4 (22.8)", "-85.4"]


def test_mixed_profiles_need_a_choice(smoke_store):
    write_synthetic_run(smoke_store, "mini4", "hopper-random-v2", "mopo", "mbpo", 0, [1.0], profile="test")
    with pytest.raises(OceanBenchError, match="mix profiles smoke, test"):
        load_results(smoke_store, "mini4")
    res = load_results(smoke_store, "mini4", profile="test")
    assert len(res.runs) == 1


# --- statistics --------------------------------------------------------------------------------------


def test_iqm_by_hand():
    assert stats.iqm(np.arange(1, 9)) == pytest.approx(np.mean([3, 4, 5, 6]))
    assert stats.iqm(np.array([[1, 2, 3, 100]])) == pytest.approx([2.5])


def test_stratified_bootstrap_keeps_each_task():
    # two tasks, each with constant seeds: any within-task resample has the same pooled mean
    iv = stats.stratified_bootstrap([np.zeros(4), np.full(4, 10.0)], stats.mean)
    assert (iv.point, iv.lo, iv.hi) == (5.0, 5.0, 5.0)


def test_bootstrap_matches_scipy_on_one_task():
    from scipy.stats import bootstrap

    x = np.random.default_rng(1).normal(50, 10, size=30)
    ours = stats.stratified_bootstrap([x], stats.mean, n_resamples=4000)
    ref = bootstrap((x,), np.mean, n_resamples=4000, method="percentile", random_state=0).confidence_interval
    assert ours.point == pytest.approx(x.mean())
    assert ours.lo == pytest.approx(ref.low, abs=0.5) and ours.hi == pytest.approx(ref.high, abs=0.5)
    again = stats.stratified_bootstrap([x], stats.mean, n_resamples=4000)
    assert again == ours  # fixed seed


def test_probability_of_improvement_by_hand():
    # task 1: pairs (1>0, 1<3, 2>0, 2<3) -> 0.5; task 2: a tie -> 0.5; task 3: always better -> 1
    iv = stats.probability_of_improvement([np.array([1, 2]), np.array([4.0]), np.array([9.0, 8.0])],
                                          [np.array([0, 3]), np.array([4.0]), np.array([1.0])])
    assert iv.point == pytest.approx((0.5 + 0.5 + 1.0) / 3)
    assert 0 <= iv.lo <= iv.point <= iv.hi <= 1


def test_paper_lookup_and_values():
    assert norm_value("1.0") == norm_value(1) == "1" and norm_value("mean") == "mean"
    assert paper_score("table4", "rambo", True, "walker2d-medium-replay-v2", "delta", "0.5").mean == 93.2
    assert paper_score("table1", "cql", False, "average").mean == 80.35
    assert paper_score("table1", "mopo", True, "hopper-random-v2") is None


# --- CLI -------------------------------------------------------------------------------------------


def test_cli_errors_and_file_list(smoke_store, tmp_path):
    r = runner.invoke(app, ["report", "no-such-suite", "--results", str(smoke_store)])
    assert r.exit_code == 2 and r.stderr.startswith("error:") and "unknown suite" in r.stderr
    r = runner.invoke(app, ["report", "smoke", "--results", str(tmp_path / "empty")])
    assert r.exit_code == 2 and "no results for suite 'smoke'" in r.stderr
    root, out = tmp_path / "one", tmp_path / "rep"
    write_synthetic_run(root, "mini4", "hopper-random-v2", "mopo", "mbpo", 0, [1.0, 2.0], profile="smoke")
    r = runner.invoke(app, ["report", "mini4", "--results", str(root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert str(out / "mini4" / "index.html") in r.stdout.splitlines()
