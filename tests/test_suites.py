"""Suite files: expansion, filters, and one-line errors for malformed files."""

import textwrap

import pytest
import torch
from typer.testing import CliRunner

from ocean_bench import OceanBenchError
from ocean_bench.cli import app
from ocean_bench.suites import filter_specs, load_suite, parse_seeds


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


GOOD = """
    description = "test"
    profile = "smoke"
    seeds = 2

    [defaults.rollout]
    delta = 0.3

    [[matrix]]
    task = ["hopper-random-v2", "walker2d-random-v2"]
    algo = ["mopo"]
    rollout = ["mbpo", "ocean"]

    [[matrix]]
    task = "hopper-random-v2"
    rollout = ["ocean"]
    "rollout.u_T" = [1, "mean"]

    [overrides."walker2d-random-v2".agent]
    penalty_coef = 9.0
"""


def test_expansion_matrix_dedupe_defaults_overrides(tmp_path):
    s = load_suite(str(write(tmp_path, GOOD)))
    # block 1: 2 tasks x 2 rollouts x 2 seeds = 8; block 2: 2 u_T x 2 seeds, of which u_T=mean duplicates block 1
    assert len(s.specs) == 8 + 2
    assert len({sp.run_id for sp in s.specs}) == len(s.specs)
    assert all(sp.rollout.delta == 0.3 and sp.profile == "smoke" and sp.total_steps == 2000 for sp in s.specs)
    assert {sp.rollout.u_T for sp in s.specs if sp.rollout.strategy == "ocean"} == {1.0, "mean"}
    walker = [sp for sp in s.specs if sp.data.task == "walker2d-random-v2"]
    assert walker and all(sp.agent.penalty_coef == 9.0 for sp in walker)
    assert all(sp.agent.penalty_coef is None for sp in s.specs if sp.data.task == "hopper-random-v2")
    assert s.name == "s" and all(sp.suite == "s" for sp in s.specs)


def test_ids_are_deterministic_and_int_equals_float(tmp_path):
    a = load_suite(str(write(tmp_path, GOOD)))
    b = load_suite(str(write(tmp_path, GOOD.replace('[1, "mean"]', '[1.0, "mean"]'), "t.toml")))
    assert [x.config_hash for x in a.specs] == [x.config_hash for x in b.specs]


def test_seeds_profile_and_only(tmp_path):
    p = str(write(tmp_path, GOOD))
    s = load_suite(p, profile="mini", seeds=parse_seeds("0,5"))
    assert {sp.seed for sp in s.specs} == {0, 5} and all(sp.profile == "mini" for sp in s.specs)
    kept = filter_specs(s.specs, ["task=walker2d-random-v2", "rollout=ocean", "seed=5"])
    assert len(kept) == 1 and kept[0].rollout.strategy == "ocean"
    assert len(filter_specs(s.specs, ["rollout.u_T=1.0"])) == 2
    # a key given twice keeps either value; different keys must all match
    both = filter_specs(s.specs, ["task=hopper-random-v2", "rollout=mbpo", "task=walker2d-random-v2"])
    assert len(both) == 4 and {sp.data.task for sp in both} == {"hopper-random-v2", "walker2d-random-v2"}
    assert {sp.rollout.strategy for sp in both} == {"mbpo"}
    assert len(filter_specs(s.specs, ["seed=0", "seed=5", "seed=7"])) == len(s.specs) == 10
    assert filter_specs(s.specs, ["task=hopper-random-v2", "task=nope-v2", "seed=7"]) == []
    with pytest.raises(OceanBenchError, match="unknown key"):
        filter_specs(s.specs, ["nope=1"])
    assert parse_seeds("3") == [0, 1, 2]


def test_paper_suites_expand_to_the_published_protocol():
    t1 = load_suite("table1")
    mopo = filter_specs(t1.specs, ["algo=mopo"])
    assert len(mopo) == 9 * 2 * 8 and {sp.total_steps for sp in mopo} == {2_000_000}
    baselines = [sp for sp in t1.specs if sp.agent.algo != "mopo"]  # CQL, TD3+BC, IQL: 1M (OfflineRL-Kit)
    assert len(baselines) == 9 * 3 * 8 and {sp.total_steps for sp in baselines} == {1_000_000}
    assert {sp.final_eval_episodes for sp in t1.specs} == {100}



def test_evidence_suite_is_the_papers_defaults_untuned():
    """Issue 20: MOPO and MOPO+OCEAN at the paper's OCEAN defaults and OfflineRL-Kit's per-task MOPO
    settings, on built-in data, 5 seeds, under `evidence`; nothing in the suite file tunes them."""
    from ocean_bench.config import RolloutConfig
    from ocean_bench.train import resolved_settings

    ev = load_suite("evidence")
    tasks = {"halfcheetah-medium-v2": (5, 0.5), "hopper-medium-v2": (5, 5.0), "walker2d-medium-replay-v2": (1, 2.5)}
    assert len(ev.specs) == 3 * 2 * 5 and ev.seeds == tuple(range(5)) and ev.profile == "evidence"
    cells = {(sp.data.task, sp.rollout.strategy) for sp in ev.specs}
    assert cells == {(t, r) for t in tasks for r in ("mbpo", "ocean")}
    for sp in ev.specs:
        assert sp.agent.algo == "mopo" and sp.data.source == "builtin" and sp.total_steps == 50_000
        assert sp.dynamics.max_epochs == 150  # 5x mini's 30; the paper's (until no improvement) costs too much here
        assert sp.rollout == RolloutConfig(strategy=sp.rollout.strategy)  # n 10, delta 0.5, u_T mean, min, lambda 1
        r = sp.rollout
        assert (r.n, r.delta, r.u_T, r.selection, r.lam) == (10, 0.5, "mean", "min", 1.0)
        s = resolved_settings(sp)
        assert (s["rollout_length"], s["penalty_coef"]) == tasks[sp.data.task]

@pytest.mark.parametrize("body,needles", [
    ("profile = \n", ["not valid TOML"]),
    ("colour = 1\n[[matrix]]\ntask = ['hopper-random-v2']\n", ["colour", "allowed: description"]),
    ("[[matrix]]\ntask = ['hopper-nope-v2']\n", ["matrix[0].task", "unknown task", "hopper-random-v2"]),
    ("[[matrix]]\n'rollout.colour' = [1]\n", ["matrix[0].rollout.colour", "allowed in rollout", "u_T"]),
    ("[[matrix]]\n'rollout.n' = ['ten']\n", ["matrix[0].rollout.n", "wrong type", "int"]),
    ("[[matrix]]\nrollout = ['greedy']\n", ["matrix[0]", "unknown rollout", "ocean"]),
    ("[[matrix]]\nalgo = ['dqn']\n", ["matrix[0]", "unknown algo", "mopo"]),
    ("[[matrix]]\ntotal_steps = 5\n", ["total_steps", "decided by the profile"]),
    ("[defaults.agent]\nactor_lr = 'fast'\n[[matrix]]\nalgo = ['mopo']\n", ["defaults.agent.actor_lr", "wrong type"]),
    ("seeds = 0\n[[matrix]]\nalgo = ['mopo']\n", ["seeds"]),
    ("[defaults.agent]\nprecision = 'fp16'\n[[matrix]]\nalgo = ['mopo']\n", ["agent precision", "'fp16'"]),
    ("profile = 'huge'\n[[matrix]]\nalgo = ['mopo']\n", ["profile", "smoke"]),
    ("description = 'no matrix'\n", ["matrix", "at least one"]),
])
def test_malformed_suite_is_one_line_naming_file_and_key(tmp_path, body, needles):
    p = write(tmp_path, body, "bad.toml")
    with pytest.raises(OceanBenchError) as err:
        load_suite(str(p))
    msg = str(err.value)
    assert "\n" not in msg and str(p) in msg
    for needle in needles:
        assert needle in msg, msg
    # the CLI: one line, exit 2, nothing run
    res = CliRunner().invoke(app, ["run", "suite", str(p), "--results", str(tmp_path / "res")])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "res").exists()


def test_unknown_suite_name_lists_known():
    with pytest.raises(OceanBenchError, match="table1"):
        load_suite("tabel1")


def test_dry_run_prints_matrix_and_cost(tmp_path, monkeypatch):
    import collections

    from ocean_bench import estimate

    # the matrix and the cost line are under test, not the rates (test_bench_prints_the_throughput_table
    # measures those): measuring them at the populations' sizes took minutes on a CPU without native bf16
    # (an AMD EPYC here: a bf16 matmul 27x slower than fp32)
    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: collections.defaultdict(lambda: 100.0))
    res = CliRunner().invoke(app, ["run", "suite", str(write(tmp_path, GOOD)), "--dry-run",
                                   "--results", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    assert "10 runs" in res.output and "CPU-hours" in res.output and not (tmp_path / "res").exists()


def test_auto_source_is_resolved_into_the_run_id(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    p = write(tmp_path, GOOD.replace("[defaults.rollout]", "[defaults.data]\nsource = 'auto'\n[defaults.rollout]"))
    specs = load_suite(str(p)).specs
    assert {sp.data.source for sp in specs} == {"builtin"}
    err = capsys.readouterr().err
    assert err.count("BUILT-IN") == 2  # one notice per task, not per run
    # with a D4RL file present, the same suite names other runs
    (tmp_path / "d4rl").mkdir()
    (tmp_path / "d4rl" / "hopper_random-v2.hdf5").write_bytes(b"")
    again = load_suite(str(p)).specs
    hopper = {sp.run_id for sp in specs if sp.data.task == "hopper-random-v2"}
    assert {sp.data.source for sp in again if sp.data.task == "hopper-random-v2"} == {"d4rl"}
    assert hopper.isdisjoint({sp.run_id for sp in again})


def test_bench_prints_the_rates_it_measured_and_keeps_them(tmp_path, monkeypatch):
    """The fast companion of the measuring test below: the table and the kept file, at fixed rates."""
    from ocean_bench import estimate

    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(estimate, "measured_rates", lambda device, seconds, population: _fake_rates(10.0 * population))
    monkeypatch.setattr(estimate, "measured_rates_on", lambda numerics, device, seconds, population:
                        _fake_rates(10.0 * population))  # both paths (the portable one measures in a child)
    monkeypatch.setattr(estimate, "load_per_core", lambda: 0.9)
    res = CliRunner().invoke(app, ["bench", "--population", "4"])
    assert res.exit_code == 0, res.output
    out = " ".join(res.output.split())
    assert "SAC update" in out and "160" in out  # P = 4: 40 updates/s of 4 seeds = 160 seed-steps/s
    assert "load 0.90 per core" in out and "the load was high" in out
    assert estimate.kept_rates("cpu", 4)["rates"] == _fake_rates(40.0)
    assert estimate.kept_rates("cpu", 1)["load_per_core"] == 0.9


@pytest.mark.slow
def test_bench_prints_the_throughput_table_and_keeps_its_rates(tmp_path, monkeypatch):
    from ocean_bench.estimate import _model_rates, kept_rates, measured_rates

    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))  # the kept rates must not reach other tests
    measured_rates.cache_clear()
    _model_rates.cache_clear()
    res = CliRunner().invoke(app, ["bench", "--seconds", "0.05", "--population", "2"])  # P = 8: ~40 s
    assert res.exit_code == 0, res.output
    assert "SAC update" in res.output and "OfflineRL-Kit" in res.output
    # the dynamics items do not depend on the population: measured once for both columns (their bf16
    # model step alone took 30 s a call on a CPU without native bf16)
    assert _model_rates.cache_info().misses == 1
    # the rates the command measured (the cache's key is the command's call), not measured again
    assert all(v > 0 for v in measured_rates("cpu", 0.05, population=1).values())
    assert measured_rates.cache_info().hits >= 1
    for p in (1, 2):
        entry = kept_rates("cpu", p)
        assert entry["torch_threads"] == torch.get_num_threads() and entry["load_per_core"] >= 0
        assert entry["measured"][:4].isdigit() and entry["rates"]["sac_steps_per_s"] > 0
    assert "kept in" in res.output


def test_cost_estimate_uses_the_rates_of_the_runs_precisions(monkeypatch):
    """estimate_seconds: steps at the (bf16) update rate + model rows at the (bf16) row rate."""
    import dataclasses

    from ocean_bench import estimate
    from ocean_bench.config import AgentConfig, RolloutConfig, RunSpec
    from ocean_bench.train import resolved_settings

    rates = {"sac_steps_per_s": 100.0, "sac_bf16_steps_per_s": 200.0, "combo_steps_per_s": 10.0,
             "combo_bf16_steps_per_s": 20.0, "dynamics_steps_per_s": 50.0, "dynamics_bf16_steps_per_s": 100.0,
             "model_rows_per_s": 1e5, "model_rows_bf16_per_s": 4e5}
    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: rates)
    spec = RunSpec(total_steps=10_000)
    settings = resolved_settings(spec)
    rows = 10_000 / settings["rollout_freq"] * spec.agent.rollout_batch_size * settings["rollout_length"]
    assert estimate.estimate_seconds(spec) == pytest.approx(10_000 / 100 + rows / 1e5)
    fast = dataclasses.replace(spec, agent=AgentConfig(precision="bf16"),
                               rollout=RolloutConfig(model_precision="bf16"))
    assert estimate.estimate_seconds(fast) == pytest.approx(10_000 / 200 + rows / 4e5)
    combo = dataclasses.replace(spec, agent=AgentConfig(algo="combo", precision="bf16"))
    rows_c = 10_000 / resolved_settings(combo)["rollout_freq"] * spec.agent.rollout_batch_size \
        * resolved_settings(combo)["rollout_length"]
    assert estimate.estimate_seconds(combo) == pytest.approx(10_000 / 20 + rows_c / 1e5)
    # in a population of 4 at (here) the same population rate, a run's share of the updates is a
    # quarter; its rollout rows cost the same per row
    assert estimate.estimate_seconds(spec, population=4) == pytest.approx(10_000 / 100 / 4 + rows / 1e5)


def test_rate_is_the_median_of_its_windows(monkeypatch):
    """A slow phase in one window (a shared machine) does not lower the measured rate."""
    import types

    from ocean_bench import estimate

    clock, calls = [0.0], [0]

    def fn():  # the warm-up and the next two calls take 0.1 s each, then 1 ms each
        calls[0] += 1
        clock[0] += 0.1 if calls[0] <= 3 else 0.001

    monkeypatch.setattr(estimate, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    assert estimate._rate(fn, 1.0, "cpu", windows=5) == pytest.approx(1000.0, rel=0.01)


def test_a_call_slower_than_a_window_is_timed_once_after_its_warm_up(monkeypatch):
    """bf16 on a CPU without native bf16 (30 s a model step here): two calls, not six, and the rate is
    the second call's, so a slow first call (one-off costs) does not decide it."""
    import types

    from ocean_bench import estimate

    clock, calls = [0.0], [0]

    def fn():  # warm-up 3 s, then 2 s a call
        calls[0] += 1
        clock[0] += 3.0 if calls[0] == 1 else 2.0

    monkeypatch.setattr(estimate, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    assert estimate._rate(fn, 1.0, "cpu", windows=5) == pytest.approx(0.5)
    assert calls[0] == 2

# --- the paper suites against the published protocol (the reference CSV and the paper's text) -------


def _paper_rows(table: str) -> list[dict]:
    import csv
    from importlib import resources

    text = resources.files("ocean_bench.reference").joinpath("ocean_paper_results.csv").read_text()
    return [r for r in csv.DictReader(text.splitlines()) if r["table"] == table and r["score_std"]
            and r["task"] != "average"]


def _expand(name: str, tmp_path, monkeypatch) -> list:
    """The suite's runs with every task's D4RL file present, so that source "auto" picks D4RL's data."""
    from ocean_bench.data.d4rl import d4rl_filename
    from ocean_bench.report.paper import PAPER_TASKS

    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    (tmp_path / "d4rl").mkdir(exist_ok=True)
    for task in PAPER_TASKS:
        (tmp_path / "d4rl" / d4rl_filename(task)).write_bytes(b"")
    specs = load_suite(name).specs
    assert {sp.data.source for sp in specs} == {"d4rl"} and {sp.profile for sp in specs} == {"paper"}
    assert all(sp.final_eval_episodes == 100 for sp in specs)
    return list(specs)


def _cells(specs) -> dict[tuple, tuple[list[int], set[int]]]:
    """(task, algo, strategy, u_T, delta, estimator, selection) -> (sorted seeds, total steps)."""
    from ocean_bench.report.paper import norm_value

    out: dict[tuple, tuple[list[int], set[int]]] = {}
    for sp in specs:
        r = sp.rollout
        key = (sp.data.task, sp.agent.algo, r.strategy, norm_value(r.u_T), norm_value(r.delta), r.estimator,
               r.selection)
        seeds, steps = out.setdefault(key, ([], set()))
        seeds.append(sp.seed)
        steps.add(sp.total_steps)
    return {k: (sorted(s), st) for k, (s, st) in out.items()}


def _published(table: str) -> dict[tuple, set[int]]:
    """The CSV's cells of ``table`` as suite cells (OCEAN at the paper's defaults except the grid's
    parameter) -> {gradient steps}; every one of them says 8 seeds."""
    out = {}
    for r in _paper_rows(table):
        assert r["seeds"] == "8"
        u_T = r["value"] if r["param"] == "u_T" else "mean"
        delta = r["value"] if r["param"] == "delta" else "0.5"
        key = (r["task"], r["algo"], "ocean" if r["ocean"] == "1" else "mbpo", u_T, delta, "max_aleatoric", "min")
        out[key] = {int(r["gradient_steps"])}
    return out


@pytest.mark.parametrize("table", ["table1", "table2", "table3", "table4"])
def test_paper_table_suites_expand_to_the_published_cells(table, tmp_path, monkeypatch):
    """Tables 1-4: exactly the CSV's cells (tasks, methods, grid values), 8 seeds (0-7) each, and the
    CSV's gradient steps per cell. The paper's text: Table 1 MOPO 2M; Table 2 all 1M; Table 3 MOPO 2M,
    others 1M; Table 4 MOPO 3M, others 1M; 8 seeds and 100 final episodes / last 10 evaluations."""
    from ocean_bench.config import MODEL_FREE
    from ocean_bench.report.paper import norm_value

    got = _cells(_expand(table, tmp_path, monkeypatch))
    # Table 1's model-free columns: the paper quotes them (no steps, std or seeds in the CSV); ours
    # run on every task of the table (test_table1_has_the_baselines_as_a_block_of_its_nine_tasks)
    got = {k: v for k, v in got.items() if k[1] not in MODEL_FREE}
    want = _published(table)
    assert {k: st for k, (_, st) in got.items()} == want
    assert all(seeds == list(range(8)) for seeds, _ in got.values())
    steps = {(k[1], next(iter(s))) for k, s in want.items()}
    assert steps == {"table1": {("mopo", 2_000_000)}, "table2": {("combo", 1_000_000), ("rambo", 1_000_000)},
                     "table3": {("mopo", 2_000_000), ("combo", 1_000_000), ("rambo", 1_000_000)},
                     "table4": {("mopo", 3_000_000), ("combo", 1_000_000), ("rambo", 1_000_000)}}[table]
    grid = {"table3": (3, ["1", "2", "3", "mean"]), "table4": (4, ["0.1", "0.3", "0.5", "0.7", "1", "random"])}
    if table in grid:
        i, values = grid[table]
        assert {k[0] for k in got} == {"walker2d-medium-replay-v2"}
        assert sorted({k[i] for k in got}, key=values.index) == [norm_value(v) for v in values]


def test_table2_covers_the_nine_tasks_of_table1(tmp_path, monkeypatch):
    from ocean_bench.report.paper import PAPER_TASKS

    for table in ("table1", "table2"):
        assert {k[0] for k in _cells(_expand(table, tmp_path, monkeypatch))} == set(PAPER_TASKS)


def test_figure3_suite_expands_to_the_four_panels(tmp_path, monkeypatch):
    """Figure 3 on walker2d-medium-replay-v2, 8 seeds, MOPO 2M and RAMBO 1M steps: (a) MOPO, MOPO+noise,
    MOPO+OCEAN, noise and OCEAN both with delta 0.5; (b) MOPO+OCEAN, MOPO+truncation; (c) RAMBO+OCEAN with
    each estimator; (d) RAMBO+OCEAN with each selection (c and d share RAMBO+OCEAN at the defaults)."""
    got = _cells(_expand("fig3", tmp_path, monkeypatch))
    t = "walker2d-medium-replay-v2"
    want = {(t, "mopo", s, "mean", "0.5", "max_aleatoric", "min"): {2_000_000}
            for s in ("mbpo", "noise", "ocean", "truncation")}
    want |= {(t, "rambo", "ocean", "mean", "0.5", e, "min"): {1_000_000}
             for e in ("max_aleatoric", "max_pairwise_diff", "ensemble_std")}
    want |= {(t, "rambo", "ocean", "mean", "0.5", "max_aleatoric", s): {1_000_000} for s in ("median", "random")}
    assert {k: st for k, (_, st) in got.items()} == want
    assert all(seeds == list(range(8)) for seeds, _ in got.values())


def _fake_rates(value):
    from ocean_bench.estimate import RATE_KEYS

    return dict.fromkeys(RATE_KEYS, value)


def test_a_dry_run_uses_the_kept_rates_and_says_where_they_came_from(tmp_path, monkeypatch):
    from ocean_bench import estimate

    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))
    estimate.keep_rates("cpu", 1, _fake_rates(100.0), load=0.05)
    estimate.keep_rates("cpu", 1, _fake_rates(80.0), load=0.05, numerics="portable")  # kept apart per path

    def no_measuring(*a, **k):
        raise AssertionError("a dry run measured though rates are kept")

    monkeypatch.setattr(estimate, "measured_rates", no_measuring)
    monkeypatch.setattr(estimate, "load_per_core", lambda: 3.0)  # the load of the moment does not matter
    rates, line = estimate.rates_for_estimate("cpu", 1)
    assert rates == _fake_rates(100.0)
    assert "kept by `ocean-bench bench`" in line and "load 0.05 per core" in line
    rates, line = estimate.rates_for_estimate("cpu", 1, "portable")
    assert rates == _fake_rates(80.0) and "portable numerics" in line
    res = CliRunner().invoke(app, ["run", "suite", "smoke", "--dry-run", "--population", "1"])  # a portable suite
    assert res.exit_code == 0, res.output
    assert "P = 1: rates kept by `ocean-bench bench`" in " ".join(res.output.split())
    assert "portable numerics" in " ".join(res.output.split())


def test_a_dry_run_measures_only_when_none_are_kept_and_flags_a_high_load(tmp_path, monkeypatch):
    from ocean_bench import estimate

    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))
    calls = []
    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: calls.append(1) or _fake_rates(50.0))
    monkeypatch.setattr(estimate, "load_per_core", lambda: 1.5)
    rates, line = estimate.rates_for_estimate("cpu", 1)
    assert calls == [1] and rates == _fake_rates(50.0)
    assert "measured now" in line and "the load was high (1.50 per core)" in line
    assert estimate.kept_rates("cpu", 1) is None  # a dry run's measurement is not kept
    monkeypatch.setattr(estimate, "load_per_core", lambda: 0.1)
    assert "load was high" not in estimate.rates_for_estimate("cpu", 1)[1]


def test_kept_rates_of_another_thread_count_or_a_damaged_file_are_not_used(tmp_path, monkeypatch):
    from ocean_bench import estimate

    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))
    estimate.keep_rates("cpu", 1, _fake_rates(100.0), load=0.0)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(threads + 1)
        assert estimate.kept_rates("cpu", 1) is None
    finally:
        torch.set_num_threads(threads)
    assert estimate.kept_rates("cpu", 1) is not None
    estimate.rates_path().write_text("{not json")
    assert estimate.kept_rates("cpu", 1) is None
    estimate.keep_rates("cpu", 1, {**_fake_rates(100.0), "sac_steps_per_s": 0.0}, load=0.0)
    assert estimate.kept_rates("cpu", 1) is None


def test_a_setting_outside_the_run_id_cannot_be_an_axis(tmp_path):
    """Two numeric paths (or devices) of one config are one run id: not two runs, and not one silently."""
    p = write(tmp_path, """
        profile = "test"
        seeds = 1
        [[matrix]]
        task = ["hopper-random-v2"]
        algo = ["mopo"]
        numerics = ["default", "portable"]
    """)
    with pytest.raises(OceanBenchError, match=r"matrix\[0\]: numerics default and portable give one run id "
                                              r"\(hopper-random-mopo-mbpo-s0-\w+\): numerics is not part of a run id"):
        load_suite(str(p))
    same = write(tmp_path, """
        profile = "test"
        seeds = 1
        [[matrix]]
        task = ["hopper-random-v2"]
        [[matrix]]
        task = ["hopper-random-v2"]
    """, name="same.toml")
    assert len(load_suite(str(same)).specs) == 1  # the same run twice is one run
