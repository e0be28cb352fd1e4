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
    # OCEAN: all tasks; (522 - 64 + 61.5) / 9; std as the paper's: sqrt(8 * 5.25 + 2/3) / 9 = 0.73;
    # hopper-m-e has 3 of 8 seeds
    assert avg[4].text == "57.7 (0.7) [3/8 seeds]" and avg[4].bold
    assert avg[5].text == "92.5 (2.7)" and avg[5].bold
    assert avg[6].text == f"{(522 - 2.5) / 9 - 92.5:+.1f}"
    assert [e.text for e in avg[7:]] == ["80.35", "75.71", "79.13"]
    assert len(g.rows) - 1 in g.rules


def test_table1_caption_and_formats(table1):
    res = table1
    g = _grid(res, "table1")
    assert "final evaluation row" in g.caption and "paper profile" in g.caption
    assert "NOT the paper protocol" not in g.caption and "Δ only where" not in g.caption  # all D4RL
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


# --- the paper's Average std, its duplicated cells, Δ only on D4RL data, rollout statistics ----------


def _paper_csv() -> list[dict]:
    import csv
    from importlib import resources

    text = resources.files("ocean_bench.reference").joinpath("ocean_paper_results.csv").read_text()
    return list(csv.DictReader(text.splitlines()))


def test_paper_average_std_is_root_summed_variance_over_tasks():
    """Each of the paper's six Average stds (Tables 1-2) is sqrt(sum_t sigma_t^2) / 9 of its task rows to
    the printed digit (not, e.g., the mean of the stds); the mean is the mean of its task means."""
    rows = _paper_csv()
    averages = [r for r in rows if r["task"] == "average" and r["score_std"]]
    assert len(averages) == 6
    for a in averages:
        tasks = [r for r in rows if (r["table"], r["algo"], r["ocean"]) == (a["table"], a["algo"], a["ocean"])
                 and r["task"] in PAPER_TASKS]
        assert len(tasks) == 9
        stds = [float(r["score_std"]) for r in tasks]
        assert f"{stats.average_std(stds):.1f}" == f"{float(a['score_std']):.1f}", a
        assert f"{np.mean(stds):.1f}" != f"{float(a['score_std']):.1f}"
        assert f"{np.mean([float(r['score_mean']) for r in tasks]):.1f}" == f"{float(a['score_mean']):.1f}"


@pytest.fixture
def two_tasks(tmp_path, monkeypatch):
    """MOPO and MOPO+OCEAN on hopper-m and walker2d-m, 2 seeds; MOPO's seeds are anti-correlated across the
    tasks (40, 50 and 50, 40), so every seed's task average is 45 and the std of per-seed averages is 0."""
    monkeypatch.chdir(tmp_path)
    write_suite_file(tmp_path, "two", """
profile = "paper"
seeds = 2
[[matrix]]
task = ["hopper-medium-v2", "walker2d-medium-v2"]
algo = ["mopo"]
rollout = ["mbpo", "ocean"]
""")
    root = tmp_path / "results"

    def write(ocean_walker_source: str = "d4rl", source: str = "d4rl") -> None:
        for task, mopo in (("hopper-medium-v2", (40.0, 50.0)), ("walker2d-medium-v2", (50.0, 40.0))):
            for seed in (0, 1):
                write_synthetic_run(root, "two", task, "mopo", "mbpo", seed, [mopo[seed]], source=source)
                write_synthetic_run(root, "two", task, "mopo", "ocean", seed, [60.0 + seed], source=(
                    ocean_walker_source if task == "walker2d-medium-v2" else source))
    return root, write


def test_our_average_std_is_the_papers_formula(two_tasks):
    root, write = two_tasks
    write()
    avg = _row(_grid(load_results(root, "two"), "table1"), "Average")["_"]
    # MOPO: per-task stds 5 and 5 -> sqrt(25 + 25) / 2 = 3.54 (the per-seed averages would give 0.0)
    assert avg[1].text == "45.0 (3.5)"
    assert avg[4].text == "60.5 (0.4)"  # per-task stds 0.5 and 0.5 -> sqrt(0.5) / 2 = 0.35


def test_delta_only_where_the_data_are_d4rls(two_tasks):
    root, write = two_tasks
    write(ocean_walker_source="builtin")  # MOPO+OCEAN walker2d-m on built-in data, the rest D4RL
    g = _grid(load_results(root, "two"), "table1")
    assert g.header == ["Task", "MOPO", "paper", "Δ", "MOPO+OCEAN", "paper", "Δ", "CQL (paper)",
                        "TD3+BC (paper)", "IQL (paper)"]
    hopper, walker = _row(g, "hopper-m")["_"], _row(g, "walker2d-m")["_"]
    assert hopper[6].text == f"{60.5 - 87.4:+.1f}" and walker[3].text == f"{45.0 - 87.3:+.1f}"
    assert walker[4].text == "60.5 (0.5)" and walker[5].text == "89.9 (2.1)" and walker[6].text == "—"
    assert "on builtin data a difference would compare different datasets" in g.caption
    # all built-in: no Δ column at all, the paper's numbers still shown
    write(source="builtin", ocean_walker_source="builtin")
    g = _grid(load_results(root, "two"), "table1")
    assert g.header == ["Task", "MOPO", "paper", "MOPO+OCEAN", "paper", "CQL (paper)", "TD3+BC (paper)",
                        "IQL (paper)"]
    assert "Δ only where our data are D4RL's" in g.caption and "Δ" not in markdown(g).split("\n")[2]


def test_paper_duplicated_cells_found_in_the_csv():
    """Groups of published cells with the same mean (std), recomputed here from the CSV by brute force."""
    from ocean_bench.report.paper import duplicated_cells

    groups: dict = {}
    for r in _paper_csv():
        if r["score_std"] and r["task"] != "average":
            groups.setdefault((float(r["score_mean"]), float(r["score_std"])), []).append(
                (r["table"], r["algo"], r["value"]))
    expected = {k: v for k, v in groups.items() if len(v) > 1}
    found = {(d.mean, d.std): [(p.where[0], p.where[1], p.where[5]) for p in d.cells] for d in duplicated_cells()}
    assert found == expected
    # the two the issue names: 90.7 (3.3) in Table 1, Table 3 'mean' and Table 4 delta = 1; and COMBO+OCEAN
    # walker2d-m-r of Table 2 = Table 3 u_T = 2
    assert found[90.7, 3.3] == [("table1", "mopo", ""), ("table3", "mopo", "mean"), ("table4", "mopo", "1")]
    assert ("table2", "combo", "") in found[76.4, 17.2] and ("table3", "combo", "2") in found[76.4, 17.2]
    text = {(d.mean, d.std): d.text for d in duplicated_cells()}
    assert "differ in δ and gradient steps" in text[90.7, 3.3] and "differ in u_T and δ" in text[76.4, 17.2]
    assert "one setting printed twice (consistent)" in text[74.5, 12.0]


def test_duplicate_notes_under_the_tables_that_show_them(table1, grid_store, tmp_path):
    (note,) = _grid(table1, "table1").notes  # Table 1 shows one duplicated cell: MOPO+OCEAN walker2d-m-r
    assert note.startswith("The paper prints 90.7 (3.3) for MOPO+OCEAN walker2d-m-r in Table 1")
    md = markdown(_grid(table1, "table1"))
    assert md.endswith(f"*Paper note.* {note}\n")
    from ocean_bench.report.formats import tex_escape

    assert r"\textit{Paper note.} " + tex_escape(note) in latex(_grid(table1, "table1"), "t")
    # Table 3 of MOPO only: the MOPO group, not the COMBO / RAMBO ones
    (note3,) = _grid(load_results(grid_store, "grid3"), "table3").notes
    assert note3 == note
    out = write_report(grid_store, "grid3", tmp_path / "rep")
    page = next(p for p in out if p.name == "index.html").read_text()
    assert "<i>Paper note.</i> The paper prints 90.7 (3.3)" in page
    # a table without paper cells has no note
    assert _grid(load_results(grid_store, "grid3"), "table3").notes and not [
        t for t in build_tables(load_results(grid_store, "grid3")) if t.notes and not t.paper]


def _roll(h, length, trunc, expl) -> dict:
    return {"rollout_length": h, "rollout_mean_length": length, "rollout_frac_truncated": trunc,
            "rollout_frac_explored": expl}


def test_rollout_statistics_beside_table3_cells(grid_store):
    g = _grid(load_results(grid_store, "grid3"), "table3")  # a store without rollout columns: none shown
    assert "len (h)" not in g.header and "With h = 1" not in g.caption
    # u_T = 1: h = 1 (as OfflineRL-Kit's MOPO on walker2d-m-r); rows at steps 1k and 4k, so the run's mean
    # weights the second row 3:1 -> length 1, truncated (0.2 + 3 * 0.0) / 4 = 5%, explored (0.4 + 3 * 0.8) / 4
    for seed in (0, 1):
        write_synthetic_run(grid_store, "grid3", "walker2d-medium-replay-v2", "mopo", "ocean", seed, [80.0, 90.0],
                            steps=[1000, 4000], rollout_stats=_roll(1, 1.0, [0.2, 0.0], [0.4, 0.8]), u_T="1.0")
    write_synthetic_run(grid_store, "grid3", "walker2d-medium-replay-v2", "mopo", "ocean", 0, [70.0],
                        rollout_stats=_roll(5, 3.5, 0.25, 0.5), u_T="2.0")  # seed 1 of u_T = 2 has no statistics
    g = _grid(load_results(grid_store, "grid3"), "table3")
    assert g.header == ["u_T", "MOPO+OCEAN", "paper", "Δ", "len (h)", "trunc", "expl"]
    rows = {r[0].text: [e.text for e in r[4:]] for r in g.rows}
    assert rows == {"1": ["1.00 (1)", "5.0%", "70.0%"], "2": ["3.50 (5)", "25.0%", "50.0%"],
                    "mean": ["—", "—", "—"]}
    assert "len (h): model-rollout steps stored per trajectory" in g.caption
    assert "With h = 1 (MOPO+OCEAN) a model trajectory is one step" in g.caption


def test_figure3_legends_show_rollout_statistics(smoke_store):
    write_synthetic_run(smoke_store, "mini4", "hopper-random-v2", "mopo", "ocean", 0, [8.0, 9.0], profile="smoke",
                        source="builtin", rollout_stats=_roll(1, 1.0, 0.1, 0.3))
    write_synthetic_run(smoke_store, "mini4", "hopper-random-v2", "mopo", "truncation", 0, [2.0, 3.0],
                        profile="smoke", source="builtin", rollout_stats=_roll(1, 0.9, 0.1, 0.0))
    f3 = figure3(load_results(smoke_store, "mini4"))
    legend = [t.get_text() for t in f3.figure.axes[0].get_legend().get_texts()]
    assert legend == ["MOPO+OCEAN (1 seed)\nlen 1.00 (1), trunc 10.0%, expl 30.0%",
                      "MOPO+truncation (2 seeds)\nlen 0.90 (1), trunc 10.0%, expl 0.0%"]
    assert "Legend: each line's rollout statistics" in f3.caption
    assert "With h = 1 (MOPO+OCEAN, MOPO+truncation)" in f3.caption


def test_table1_shows_our_baseline_runs_beside_the_quoted_numbers(tmp_path):
    """A baseline with runs gets our column (mean (std) over seeds) with the paper's quoted number
    beside it, headed "paper (quoted)"; baselines without runs keep their quoted-only column."""
    root = tmp_path / "results"
    for task in PAPER_TASKS:
        for rollout in ("mbpo", "ocean"):
            write_synthetic_run(root, "table1", task, "mopo", rollout, 0, [50.0])
    for s, score in enumerate((30.0, 34.0)):
        write_synthetic_run(root, "table1", "hopper-medium-v2", "td3bc", "none", s, [score])
    res = load_results(root, "table1")
    (t1,) = [t for t in build_tables(res) if t.name == "table1"]
    g = to_grid(t1)
    assert g.header == ["Task", "MOPO", "paper", "Δ", "MOPO+OCEAN", "paper", "Δ", "TD3+BC", "paper (quoted)", "Δ",
                        "CQL (paper)", "IQL (paper)"]
    j = t1.columns.index("TD3+BC")
    (hopper,) = [r for r in t1.rows if r.label == short_task("hopper-medium-v2")]
    cell = hopper.cells[j]
    assert (cell.mean, cell.std, cell.n) == (32.0, 2.0, 2)
    assert cell.paper == paper_score("table1", "td3bc", False, "hopper-medium-v2") and cell.paper is not None
    assert "quoted from OfflineRL-Kit" in t1.caption and "our TD3+BC columns are our runs" in t1.caption


def test_improvement_compares_ocean_with_each_baseline(tmp_path):
    """P(MOPO+OCEAN > TD3+BC) over the tasks both have: on one task OCEAN's seeds all beat the
    baseline's (1), on the other all lose (0): 0.5; and MOPO+OCEAN vs MOPO as before."""
    root = tmp_path / "results"
    tasks = ("hopper-medium-v2", "walker2d-medium-v2")
    for s in range(2):
        for task, ocean, base in zip(tasks, (60.0, 20.0), (50.0, 40.0)):
            write_synthetic_run(root, "table1", task, "mopo", "ocean", s, [ocean + s])
            write_synthetic_run(root, "table1", task, "mopo", "mbpo", s, [ocean - 5 + s])
            write_synthetic_run(root, "table1", task, "td3bc", "none", s, [base + s])
    write_synthetic_run(root, "table1", "hopper-medium-v2", "iql", "none", 0, [10.0])
    imps = {(i.method, i.base): i for i in improvements(load_results(root, "table1"))}
    assert set(imps) == {("MOPO+OCEAN", "MOPO"), ("MOPO+OCEAN", "TD3+BC"), ("MOPO+OCEAN", "IQL")}
    assert imps[("MOPO+OCEAN", "TD3+BC")].p.point == pytest.approx(0.5) and imps[("MOPO+OCEAN", "TD3+BC")].tasks == 2
    assert imps[("MOPO+OCEAN", "IQL")].p.point == 1.0 and imps[("MOPO+OCEAN", "IQL")].tasks == 1


def test_baseline_runs_without_mopo_pairs_show_the_quoted_number_in_other_cells(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_suite_file(tmp_path, "base", '[[matrix]]\ntask = ["hopper-medium-v2"]\nalgo = ["iql"]\n')
    root = tmp_path / "results"
    write_synthetic_run(root, "base", "hopper-medium-v2", "iql", "none", 0, [40.0])
    (cells,) = build_tables(load_results(root, "base"))
    assert cells.name == "cells" and to_grid(cells).header[:3] == ["Task", "IQL", "paper (quoted)"]
    assert cells.rows[0].cells[0].paper == paper_score("table1", "iql", False, "hopper-medium-v2")


# --- issue 32: a damaged samples file, and a report that fails part way -------------------------------
def _snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _done_store(tmp_path):
    """Suite mini4's mbpo and ocean seed 0 as done runs under their spec run ids, each with samples; the
    ocean run's samples file (of the pair the coverage figure draws) is returned."""
    import pandas as pd

    from ocean_bench.store import run_path, write_manifest, write_run
    from ocean_bench.suites import load_suite

    write_suite_file(tmp_path, "mini4", 'profile = "smoke"\nseeds = 1\n[[matrix]]\ntask = "hopper-random-v2"\n'
                                        'algo = "mopo"\nrollout = ["mbpo", "ocean"]\n')
    root = tmp_path / "results"
    data = np.random.default_rng(0).normal(size=(300, 4))
    for sp in load_suite("mini4").specs:
        rid = write_synthetic_run(tmp_path / "src", "mini4", "hopper-random-v2", "mopo", sp.rollout.strategy, 0,
                                  [1.0, 2.0], profile="smoke", source="builtin")
        df = pd.read_parquet(run_path(tmp_path / "src", "mini4", rid))
        write_run(root, "mini4", sp.run_id, df.assign(run_id=sp.run_id))
        write_manifest(root, "mini4", sp.run_id, {"status": "done"})
        write_synthetic_samples(root, "mini4", sp.run_id, data, data[:100] * 0.5)
        if sp.rollout.strategy == "ocean":
            samples = root / "mini4" / "_samples" / f"{sp.run_id}.parquet"
    return root, samples


def test_a_damaged_samples_file_is_flagged_and_its_figure_left_out(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    root, samples = _done_store(tmp_path)
    samples.write_bytes(samples.read_bytes()[:300])
    r = runner.invoke(app, ["status", "mini4", "--results", str(root)], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "2 done" in r.stdout and f"warning: samples file {samples} is unreadable" in r.stderr
    r = runner.invoke(app, ["report", "mini4", "--results", str(root), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 0 and "Traceback" not in r.output, r.output
    assert f"warning: samples file {samples} is unreadable" in r.stderr and "coverage figure is left out" in r.stderr
    rep = tmp_path / "rep" / "mini4"
    assert (rep / "index.html").exists() and not (rep / "figures" / "coverage.png").exists()
    assert "the coverage figure is left out" in (rep / "report.md").read_text()


def test_a_failing_report_leaves_no_partial_folder_and_the_last_good_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    root, _ = _done_store(tmp_path)
    out = tmp_path / "rep"

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device", str(out / "mini4" / "index.html"))

    with monkeypatch.context() as m:  # the first report fails: no folder at all
        m.setattr("ocean_bench.report.build.page", disk_full)
        r = runner.invoke(app, ["report", "mini4", "--results", str(root), "--out", str(out)])
        assert r.exit_code == 2 and r.stderr.startswith("error: cannot write the report"), r.output
        assert not out.exists() or list(out.iterdir()) == []
    assert runner.invoke(app, ["report", "mini4", "--results", str(root), "--out", str(out)]).exit_code == 0
    good = _snapshot(out)
    assert "mini4/index.html" in good and "mini4/figures/coverage.png" in good
    write_synthetic_run(root, "mini4", "hopper-random-v2", "mopo", "mbpo", 1, [30.0, 40.0], profile="smoke",
                        source="builtin")  # the next report's tables differ
    with monkeypatch.context() as m:
        m.setattr("ocean_bench.report.build.page", disk_full)
        r = runner.invoke(app, ["report", "mini4", "--results", str(root), "--out", str(out)])
        assert r.exit_code == 2, r.output
    assert _snapshot(out) == good  # the earlier report as it was, nothing beside it
    assert runner.invoke(app, ["report", "mini4", "--results", str(root), "--out", str(out)]).exit_code == 0
    assert _snapshot(out) != good and sorted(p.name for p in out.iterdir()) == ["mini4"]


def test_identical_curves_are_drawn_dashed_and_named(tmp_path):
    """Two methods with the same numbers at every evaluation: one line would hide the other."""
    from ocean_bench.report.figures import learning_curves

    for seed in (0, 1):
        for rollout in ("mbpo", "noise"):
            write_synthetic_run(tmp_path, "same", "hopper-medium-v2", "mopo", rollout, seed, [10.0 + seed, 20.0])
        write_synthetic_run(tmp_path, "same", "hopper-medium-v2", "mopo", "ocean", seed, [11.0, 25.0 + seed])
    res = load_results(tmp_path, "same")
    for plot in (learning_curves(res), figure3(res)):
        assert "Identical curves, drawn dashed over the one they equal: MOPO+noise = MOPO (hopper-medium-v2)" \
            in plot.caption, plot.caption
        assert "OCEAN" not in plot.caption.split("Identical curves")[1].split(".")[0]
        dashed = [line.get_label() for ax in plot.figure.axes for line in ax.get_lines()
                  if line.get_linestyle() == "--"]
        assert len(dashed) == 1 and "identical to MOPO (dashed over it)" in dashed[0]
