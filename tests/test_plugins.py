"""Plugins by entry points (ocean_bench.plugins): listing, identity in the run id, parameters, bad input,
the --check rules, failures that stay the plugin's own, and the built-in run ids unchanged."""

from __future__ import annotations

import collections
import hashlib
import json
import os
import textwrap
from pathlib import Path

import pytest
from plugin_fixtures import EXAMPLE_ENTRY_POINTS, EXAMPLES, reset_plugins, use_plugins
from typer.testing import CliRunner

from ocean_bench.cli import app

runner = CliRunner()

#: sha256 (16 hex) of the sorted run ids of every committed suite, and their count, computed on the
#: code before plugins existed: plugins change no built-in run id
SUITE_RUN_IDS = {"ci": ("bcadb4c3005c8289", 6), "evidence": ("03d4325a54a095b8", 30),
                 "fig3": ("1ac99e9fb7adf3ab", 72), "minari": ("d5d96e0ee1bdab86", 144),
                 "smoke": ("7ff8bdec05280dac", 6), "table1": ("ecc82ed669fb9800", 360),
                 "table2": ("20d1fa1e39ef01f1", 288), "table3": ("58285e6887193066", 96),
                 "table4": ("5b731952ca3fa33c", 144)}


@pytest.fixture
def example(tmp_path, monkeypatch):
    """The example package's two plugins, plus broken ones, as the installed plugins."""
    eps = {"ocean_bench.rollouts": {**EXAMPLE_ENTRY_POINTS["ocean_bench.rollouts"],
                                    "item_cautious": "brokenplug:ItemRollout",
                                    "global_rng": "brokenplug:GlobalRNGRollout",
                                    "stateful": "brokenplug:StatefulRollout",
                                    "raising": "brokenplug:RaisingRollout",
                                    "typed": "brokenplug:TypedRollout",
                                    "not_a_strategy": "brokenplug:NotAStrategy",
                                    "fails_import": "failplug:Thing"},
           "ocean_bench.agents": {**EXAMPLE_ENTRY_POINTS["ocean_bench.agents"], "no_like": "brokenplug:NoLikeMOPO",
                                  "rollout_as_agent": "ocean_bench_examples.cautious:CautiousRollout"}}
    use_plugins(monkeypatch, tmp_path / "site", {"ocean-bench-examples": eps})
    yield tmp_path
    monkeypatch.undo()
    reset_plugins()


def _one_line_error(out, needles) -> str:
    lines = [ln for ln in out.output.splitlines() if ln.strip()]
    assert out.exit_code == 2, out.output
    assert "Traceback" not in out.output
    assert len(lines) == 1 and lines[0].startswith("error: "), out.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _suite(folder: Path, body: str, name: str = "plug") -> Path:
    p = folder / f"{name}.toml"
    p.write_text('profile = "test"\nseeds = 1\n' + textwrap.dedent(body))
    return p


def _plugins_for_workers(monkeypatch, tmp_path: Path, dists: dict) -> None:
    """:func:`use_plugins`, and the worker processes of ``run suite`` find them too (on ``PYTHONPATH``, as an
    installed package)."""
    use_plugins(monkeypatch, tmp_path / "site", dists)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path / "site"), str(EXAMPLES),
                                                      os.environ.get("PYTHONPATH", "")]))


def test_builtin_run_ids_are_unchanged():
    from ocean_bench.suites import load_suite

    for name, (digest, count) in SUITE_RUN_IDS.items():
        ids = sorted(sp.run_id for sp in load_suite(name).specs)
        assert len(ids) == count and hashlib.sha256(" ".join(ids).encode()).hexdigest()[:16] == digest, name


def test_listing_shows_each_plugin_and_the_broken_ones_with_their_error(example):
    out = runner.invoke(app, ["plugins"], env={"COLUMNS": "400"})
    assert out.exit_code == 0, out.output
    rows = {ln.split("│")[1].strip(): ln for ln in out.output.splitlines() if ln.count("│") > 3}
    assert "rollout" in rows["cautious"] and "ocean-bench-examples 1.0" in rows["cautious"]
    assert "quantile=0.5" in rows["cautious"] and "not run" in rows["cautious"]
    assert "agent" in rows["mopo_std"] and "coef=None" in rows["mopo_std"]
    assert "failed to import: ImportError" in rows["fails_import"]
    assert "not a subclass of ocean_bench.rollout.base.RolloutStrategy" in rows["not_a_strategy"]
    assert "not a subclass of ocean_bench.agents.sac.SAC" in rows["rollout_as_agent"]
    assert "`like` must name the built-in algorithm" in rows["no_like"]


def test_an_agent_plugin_must_say_which_builtin_it_is_like(example, tmp_path):
    _one_line_error(runner.invoke(app, ["run", "single", "--algo", "no_like", "--profile", "test",
                                        "--results", str(tmp_path / "res")]),
                    ["agent plugin 'no_like'", "`like` must name", "mopo, combo, rambo", "got None"])


FIXED_RATES = collections.defaultdict(lambda: 100.0)


def test_a_broken_plugin_breaks_only_its_own_runs(example, tmp_path, monkeypatch):
    from ocean_bench import estimate
    from ocean_bench.config import AgentConfig, RolloutConfig, RunSpec

    monkeypatch.setattr(estimate, "rates_for_estimate", lambda dev, p, numerics="default": (FIXED_RATES, "fixed rates"))
    ok = _suite(tmp_path, '[[matrix]]\ntask = "hopper-random-v2"\nalgo = ["mopo", "mopo_std"]\n'
                          'rollout = ["mbpo", "cautious"]\n"rollout.cautious.quantile" = 0.3\n')
    out = runner.invoke(app, ["run", "suite", str(ok), "--dry-run"], env={"COLUMNS": "200"})
    assert out.exit_code == 0, out.output
    matrix = [ln.replace(" ", "") for ln in out.output.splitlines() if "hopper-random-v2" in ln and "│" in ln]
    assert len(matrix) == 4 and any("│mopo_std│cautious│quantile=0.3│0│" in ln for ln in matrix), out.output
    assert "4 runs in 4 populations" in out.output
    # costed as the algorithm it is like, one model row per state
    mbpo, cautious = RunSpec(), RunSpec(rollout=RolloutConfig(strategy="cautious"), agent=AgentConfig(algo="mopo_std"))
    assert estimate.estimate_seconds(cautious, rates=FIXED_RATES) == estimate.estimate_seconds(mbpo, rates=FIXED_RATES)
    assert RunSpec(rollout=RolloutConfig(strategy="ocean")).run_id  # built-ins need no plugin import
    for name, needle in (("fails_import", "failed to import: ImportError"),
                         ("not_a_strategy", "is not a subclass of ocean_bench.rollout.base.RolloutStrategy")):
        bad = _suite(tmp_path, f'[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\nrollout = "{name}"\n', name)
        _one_line_error(runner.invoke(app, ["run", "suite", str(bad), "--results", str(tmp_path / "res")]),
                        [str(bad), name, needle])
        _one_line_error(runner.invoke(app, ["run", "single", "--rollout", name, "--profile", "test",
                                            "--results", str(tmp_path / "res")]), [name, needle])
    assert not (tmp_path / "res").exists()


def test_two_plugins_of_one_name_or_one_named_like_a_builtin_are_refused(tmp_path, monkeypatch):
    eps = {"ocean_bench.rollouts": {"cautious": "ocean_bench_examples.cautious:CautiousRollout",
                                    "ocean": "ocean_bench_examples.cautious:CautiousRollout"}}
    use_plugins(monkeypatch, tmp_path / "site", {"first-dist": eps, "second-dist": {
        "ocean_bench.rollouts": {"cautious": "ocean_bench_examples.cautious:CautiousRollout"}}})
    try:
        line = _one_line_error(runner.invoke(app, ["run", "single", "--rollout", "cautious", "--profile", "test",
                                                   "--results", str(tmp_path / "res")]),
                               ["'cautious'", "two distributions", "first-dist 1.0", "second-dist 1.0"])
        assert "uninstall one" in line
        out = runner.invoke(app, ["plugins"], env={"COLUMNS": "400"})
        assert out.exit_code == 0
        shadow = next(ln for ln in out.output.splitlines() if ln.startswith("│ ocean "))
        assert "first-dist 1.0" in shadow and "named like the built-in rollout 'ocean' of ocean-bench" in shadow
        from ocean_bench.config import RolloutConfig
        from ocean_bench.rollout import make_rollout
        from ocean_bench.rollout.ocean import OceanRollout

        assert type(make_rollout(RolloutConfig(strategy="ocean"), 1)) is OceanRollout  # the built-in wins
    finally:
        monkeypatch.undo()
        reset_plugins()


def test_a_plugin_run_id_hashes_its_name_parameters_distribution_and_version(example, tmp_path, monkeypatch):
    from ocean_bench.config import AgentConfig, RolloutConfig, RunSpec

    def rid(**kw):
        return RunSpec(rollout=RolloutConfig(strategy="cautious", **kw)).run_id

    base = rid()
    assert base.startswith("hopper-random-mopo-cautious-s0-")
    assert rid(params=(("quantile", 0.5),)) == base  # the default, given or not
    assert rid(params=(("quantile", 0.3),)) != base
    spec = RunSpec(rollout=RolloutConfig(strategy="cautious", params=(("quantile", 0.3),)),
                   agent=AgentConfig(algo="mopo_std", params=(("coef", 1),)))
    assert spec.rollout.params == (("quantile", 0.3),) and spec.agent.params == (("coef", 1.0),)
    assert (spec.algo_label, spec.rollout_label) == ("mopo_std coef=1.0", "cautious quantile=0.3")
    assert spec.rollout.plugin == spec.agent.plugin == "ocean-bench-examples 1.0"
    # the same plugin from another distribution version: another run id
    other = tmp_path / "site2"
    use_plugins(monkeypatch, other, {"ocean-bench-examples": {
        "ocean_bench.rollouts": EXAMPLE_ENTRY_POINTS["ocean_bench.rollouts"]}})
    (info,) = other.glob("*.dist-info")
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ocean-bench-examples\nVersion: 2.0\n")
    from ocean_bench import plugins

    plugins.declared.cache_clear()
    assert rid() != base


@pytest.mark.parametrize("body, needles", [
    ('rollout = "cautous"\n', ["unknown rollout 'cautous'", "valid: mbpo, ocean, noise, truncation",
                               "installed plugins: cautious"]),
    ('algo = "mopo_sdt"\n', ["unknown algo 'mopo_sdt'", "installed plugins: mopo_std"]),
    ('rollout = "cautious"\n"rollout.cautious.quantil" = 0.3\n', ["unknown parameter 'quantil'", "allowed: quantile"]),
    ('rollout = "cautious"\n"rollout.cautious.quantile" = "half"\n', ["rollout.cautious.quantile", "wrong type",
                                                                        "expected float"]),
    ('rollout = "cautious"\n"rollout.cautious.quantile" = 1.5\n', ["rollout.cautious.quantile must be in (0, 1]",
                                                                     "1.5"]),
    ('rollout = "typed"\n"rollout.typed.word" = "c"\n', ["rollout.typed.word must be one of a, b"]),
    ('rollout = "typed"\n"rollout.typed.k" = 1.5\n', ["rollout.typed.k", "expected int"]),
    ('rollout = "mbpo"\n"rollout.params" = []\n', ["'rollout.params' is set from the installed plugin"]),
    ('rollout = "mbpo"\n"rollout.nosuch.q" = 1\n', ["unknown rollout 'nosuch'"]),
])
def test_bad_plugin_settings_in_a_suite_file_give_one_line(example, tmp_path, body, needles):
    suite = _suite(tmp_path, '[[matrix]]\ntask = "hopper-random-v2"\n' + ('algo = "mopo"\n' * ("algo" not in body))
                   + body)
    res = tmp_path / "res"
    for cmd in (["run", "suite", str(suite), "--results", str(res)], ["status", str(suite), "--results", str(res)],
                ["run", "suite", str(suite), "--dry-run"]):
        _one_line_error(runner.invoke(app, cmd), [str(suite), *needles])
    assert not res.exists()


def test_plugin_parameters_from_suite_tables_and_the_cli(example, tmp_path):
    from ocean_bench.suites import load_suite

    suite = _suite(tmp_path, """
        [defaults.rollout.cautious]
        quantile = 0.25
        [[matrix]]
        task = "hopper-random-v2"
        algo = ["mopo", "mopo_std"]
        rollout = ["mbpo", "cautious"]
        "agent.mopo_std.coef" = [0.5, 2]
    """)
    specs = load_suite(str(suite)).specs
    got = sorted((sp.agent.algo, sp.rollout.strategy, sp.rollout.params, sp.agent.params) for sp in specs)
    assert got == [("mopo", "cautious", (("quantile", 0.25),), ()), ("mopo", "mbpo", (), ()),
                   ("mopo_std", "cautious", (("quantile", 0.25),), (("coef", 0.5),)),
                   ("mopo_std", "cautious", (("quantile", 0.25),), (("coef", 2.0),)),
                   ("mopo_std", "mbpo", (), (("coef", 0.5),)), ("mopo_std", "mbpo", (), (("coef", 2.0),))]
    res = tmp_path / "res"
    for args, needles in (
            (["--rollout", "cautious", "--rollout-param", "quantile=2"],
             ["rollout.cautious.quantile must be in (0, 1]"]),
            (["--rollout", "cautious", "--rollout-param", "q=0.2"], ["unknown parameter 'q'", "allowed: quantile"]),
            (["--rollout", "cautious", "--rollout-param", "quantile"], ["--rollout-param expects KEY=VALUE"]),
            (["--rollout", "ocean", "--rollout-param", "quantile=0.2"], ["rollout 'ocean' is built in"]),
            (["--algo", "mopo_std", "--agent-param", "coef=-1"], ["agent.mopo_std.coef must be >= 0"]),
            (["--rollout", "typed", "--rollout-param", "flag=maybe"], ["rollout.typed.flag", "expected bool"])):
        _one_line_error(runner.invoke(app, ["run", "single", "--profile", "test", "--results", str(res), *args]),
                        needles)
    assert not res.exists()
    from ocean_bench.cli.common import plugin_params

    assert plugin_params("rollout", "typed", ["k=4", "flag=true", "word=b"]) == (("k", 4), ("flag", True),
                                                                                 ("word", "b"))


def test_check_passes_the_example_and_fails_broken_copies(example):
    out = runner.invoke(app, ["plugins", "--check", "cautious"])
    assert out.exit_code == 0 and "3 of 3 rules hold" in out.output, out.output
    expected = {"item_cautious": {"host_reads"}, "global_rng": {"population", "resume"}, "stateful": {"resume"}}
    for name, failing in expected.items():
        out = runner.invoke(app, ["plugins", "--check", name], env={"COLUMNS": "300"})
        assert out.exit_code == 1, out.output
        failed = {ln.split()[1].rstrip(":") for ln in out.output.splitlines() if ln.startswith("fails ")}
        assert failed == failing, (name, out.output)
    out = runner.invoke(app, ["plugins"], env={"COLUMNS": "400"})
    rows = {ln.split("│")[1].strip(): ln for ln in out.output.splitlines() if ln.count("│") > 3}
    assert "3/3 hold" in rows["cautious"] and "2/3 hold" in rows["item_cautious"]
    status = json.loads((Path(os.environ["OCEAN_BENCH_CACHE"]) / "plugin_checks.json").read_text())
    assert status["rollout:cautious"]["identity"] == "ocean-bench-examples 1.0"
    _one_line_error(runner.invoke(app, ["plugins", "--check", "nosuch"]), ["no installed plugin is named 'nosuch'"])


def test_check_passes_the_agent_example(example):
    out = runner.invoke(app, ["plugins", "--check", "mopo_std"])
    assert out.exit_code == 0 and "agent plugin mopo_std: 3 of 3 rules hold" in out.output, out.output


def test_plugins_are_built_with_their_parameters_and_the_loop_takes_their_like(example):
    from ocean_bench_examples.cautious import CautiousRollout
    from ocean_bench_examples.std_penalty import StdPenaltyMOPO

    from ocean_bench.agents import make_agent
    from ocean_bench.config import AgentConfig, RolloutConfig, RunSpec, resolve_agent, resolve_dynamics
    from ocean_bench.rollout import make_rollout
    from ocean_bench.train import base_manifest, plugin_record, resolved_settings

    spec = RunSpec(agent=AgentConfig(algo="mopo_std"), rollout=RolloutConfig(strategy="cautious",
                                                                            params=(("quantile", 0.3),)))
    strat = make_rollout(spec.rollout, 5, "ensemble_std")
    assert isinstance(strat, CautiousRollout) and strat.params.quantile == 0.3
    settings = resolved_settings(spec)
    mopo = resolved_settings(RunSpec())
    assert settings == mopo  # MOPO's loop, per-task values and dynamics settings (like = "mopo")
    assert resolve_agent(spec.agent).real_ratio == 0.05 and resolve_dynamics(spec.dynamics, "mopo_std").lr == 1e-3
    agent = make_agent(spec.agent, 11, 3, settings)
    assert isinstance(agent, StdPenaltyMOPO) and agent.penalty_coef == settings["penalty_coef"]
    assert agent.penalty_estimator == "ensemble_std"
    rec = plugin_record(spec)
    assert rec["rollout"] | {"source_sha256": None} == {"name": "cautious", "dist": "ocean-bench-examples",
                                                          "version": "1.0", "params": {"quantile": 0.3},
                                                          "source_sha256": None}
    assert len(rec["rollout"]["source_sha256"]) == 16 and rec["agent"]["params"] == {"coef": None}
    assert base_manifest(spec)["plugins"] == rec
    assert "plugins" not in base_manifest(RunSpec())


def test_the_cautious_rule_stores_the_rows_at_or_below_the_live_median(example):
    import torch

    from ocean_bench.config import RolloutConfig
    from ocean_bench.plugin_check import _linear_policy, _start, small_model
    from ocean_bench.rng import SeedGenerators
    from ocean_bench.rollout import make_rollout

    model, (policy, _) = small_model(), _linear_policy()
    strat = make_rollout(RolloutConfig(strategy="cautious", estimator="max_pairwise_diff"), 1)
    obs = _start(2)
    alive = torch.ones(2, obs.shape[1], dtype=torch.bool)
    alive[:, :10] = False
    r = strat.step(obs, alive, policy, model, SeedGenerators([0, 1]))
    for p in range(2):
        live_u = r.u_policy[p][alive[p]]
        assert torch.equal(r.keep[p], r.u_policy[p] <= live_u.quantile(0.5))
        assert r.keep[p][alive[p]].sum() == (live_u.numel() + 1) // 2  # the median's half of the live rows


def test_a_plugin_that_raises_fails_its_run_with_a_failed_manifest(example, tmp_path):
    from ocean_bench.config import RolloutConfig, RunSpec
    from ocean_bench.profiles import apply_profile
    from ocean_bench.store import read_manifest
    from ocean_bench.train import run

    spec = apply_profile(RunSpec(rollout=RolloutConfig(strategy="raising")), "test")
    with pytest.raises(RuntimeError, match="the strategy broke"):
        run(spec, tmp_path / "res")
    man = read_manifest(tmp_path / "res", spec.suite, spec.run_id)
    assert man["status"] == "failed" and man["error"] == "RuntimeError: the strategy broke"
    assert man["plugins"]["rollout"]["name"] == "raising"


def test_resume_under_other_plugin_code_warns(example, tmp_path):
    from ocean_bench.config import RolloutConfig, RunSpec
    from ocean_bench.schedule import plugin_warnings
    from ocean_bench.store import write_manifest
    from ocean_bench.train import base_manifest

    spec = RunSpec(rollout=RolloutConfig(strategy="cautious"), suite="s")
    man = base_manifest(spec)
    write_manifest(tmp_path, "s", spec.run_id, man)
    assert plugin_warnings(tmp_path, [spec]) == []
    man["plugins"]["rollout"]["source_sha256"] = "0" * 16
    write_manifest(tmp_path, "s", spec.run_id, man)
    (line,) = plugin_warnings(tmp_path, [spec])
    assert spec.run_id in line and "rollout plugin cautious" in line and "other code" in line


@pytest.mark.slow
def test_a_suite_with_plugins_runs_reports_and_goes_on_past_a_failing_plugin(tmp_path, monkeypatch):
    """MOPO, MOPO+cautious, mopo_std and a raising strategy at the test profile, trained by worker
    processes (which find the plugins on sys.path, as an installed package): the raising run fails
    with its error, the others finish, their rows name the plugins, and the report shows them."""
    import pandas as pd

    from ocean_bench.store import read_manifest
    from ocean_bench.suites import load_suite

    # names no installed package uses: the workers see this distribution and any real one side by side
    _plugins_for_workers(monkeypatch, tmp_path, {"fixture-plugins": {
        "ocean_bench.rollouts": {"fx_cautious": "ocean_bench_examples.cautious:CautiousRollout",
                                 "fx_raising": "brokenplug:RaisingRollout"},
        "ocean_bench.agents": {"fx_std": "ocean_bench_examples.std_penalty:StdPenaltyMOPO"}}})
    try:
        suite = _suite(tmp_path, '[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\n'
                                 'rollout = ["mbpo", "fx_cautious", "fx_raising"]\n'
                                 '[[matrix]]\ntask = "hopper-random-v2"\nalgo = "fx_std"\nrollout = "mbpo"\n')
        res, out_dir = tmp_path / "res", tmp_path / "reports"
        out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res), "--threads", "1"])
        assert out.exit_code == 1 and "3 finished, 1 failed" in out.output, out.output
        status = runner.invoke(app, ["status", str(suite), "--results", str(res)])
        assert "3 done, 0 running, 0 interrupted, 1 failed" in status.output, status.output
        (raising,) = [sp for sp in load_suite(str(suite)).specs if sp.rollout.strategy == "fx_raising"]
        assert read_manifest(res, "plug", raising.run_id)["error"] == "RuntimeError: the strategy broke"
        rows = pd.concat([pd.read_parquet(f) for f in sorted((res / "plug" / "runs").glob("*.parquet"))])
        by_rollout = rows.groupby(["algo", "rollout"])["plugin_rollout"].first().to_dict()
        assert by_rollout[("mopo", "fx_cautious")] == "fixture-plugins 1.0"
        assert pd.isna(by_rollout[("mopo", "mbpo")])
        assert rows[rows["algo"] == "fx_std"]["plugin_agent"].eq("fixture-plugins 1.0").all()
        rep = runner.invoke(app, ["report", "plug", "--results", str(res), "--out", str(out_dir)])
        assert rep.exit_code == 0, rep.output
        text = (out_dir / "plug" / "report.md").read_text()
        for method in ("MOPO+fx_cautious", "FX_STD"):
            assert method in text, text
        assert "and a plugin's parameters other than its defaults beside its name" in text  # named as what they are
    finally:
        monkeypatch.undo()
        reset_plugins()


def test_listing_without_plugins_says_so(tmp_path, monkeypatch):
    use_plugins(monkeypatch, tmp_path / "site", {})
    try:
        out = runner.invoke(app, ["plugins"])
        assert out.exit_code == 0 and "no plugins installed" in out.output and "ocean_bench.rollouts" in out.output
    finally:
        monkeypatch.undo()
        reset_plugins()


@pytest.mark.parametrize("name", ["../../evil", "has space", "dot.ted"])
def test_a_plugin_name_that_is_no_task_id_word_is_refused_naming_its_distribution(tmp_path, monkeypatch, name):
    eps = {"ocean_bench.rollouts": {name: "ocean_bench_examples.cautious:CautiousRollout"}}
    use_plugins(monkeypatch, tmp_path / "site", {"evil-dist": eps})
    try:
        _one_line_error(runner.invoke(app, ["run", "single", "--rollout", name, "--profile", "test", "--results",
                                            str(tmp_path / "res")], env={"COLUMNS": "400"}),
                        [f"rollout plugin {name!r} of evil-dist 1.0 has a name ocean-bench cannot use",
                         "rename its entry point in group ocean_bench.rollouts"])
        assert not (tmp_path / "res").exists() or not list((tmp_path / "res").rglob("*.parquet"))
    finally:
        monkeypatch.undo()
        reset_plugins()


def test_an_agent_plugin_with_an_estimator_of_its_own_is_refused_in_one_line(tmp_path, monkeypatch):
    use_plugins(monkeypatch, tmp_path / "site", {"own-dist": {"ocean_bench.agents": {
        "own_est": "brokenplug:OwnEstimatorMOPO"}}})
    try:
        _one_line_error(runner.invoke(app, ["run", "single", "--algo", "own_est", "--profile", "test", "--results",
                                            str(tmp_path / "res")], env={"COLUMNS": "400"}),
                        ["agent plugin 'own_est' (own-dist 1.0): penalty_estimator 'my_estimator' is none of "
                         "max_aleatoric, max_pairwise_diff, ensemble_std", "cannot add an uncertainty estimator"])
    finally:
        monkeypatch.undo()
        reset_plugins()


def test_a_failed_run_keeps_its_traceback_and_status_errors_prints_it(tmp_path, monkeypatch):
    """A plugin that raises: the manifest keeps the error line and the last frames (file:line of the plugin's
    raise); ``status`` shows the line, ``status --errors`` the frames."""
    _plugins_for_workers(monkeypatch, tmp_path, {"fixture-plugins": {
        "ocean_bench.rollouts": {"fx_raising": "brokenplug:RaisingRollout"}}})
    try:
        suite = _suite(tmp_path, '[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\nrollout = "fx_raising"\n')
        res = tmp_path / "res"
        out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res), "--threads", "1"])
        assert out.exit_code == 1 and "0 finished, 1 failed" in out.output, out.output
        env = {"COLUMNS": "400"}
        plain = runner.invoke(app, ["status", str(suite), "--results", str(res)], env=env)
        assert "RuntimeError: the strategy broke" in plain.output and "Traceback" not in plain.output
        full = runner.invoke(app, ["status", str(suite), "--results", str(res), "--errors"], env=env)
        assert full.exit_code == 0, full.output
        assert "failed hopper-random-mopo-fx_raising-s0" in full.output
        assert "Traceback (most recent call last)" in full.output
        assert "brokenplug.py\", line" in full.output and 'raise RuntimeError("the strategy broke")' in full.output
    finally:
        monkeypatch.undo()
        reset_plugins()


def test_a_plugin_that_stops_importing_leaves_status_and_regress_to_the_other_cells(tmp_path, monkeypatch):
    """A suite of MOPO and MOPO+plugin trained and its baseline written; then the plugin's import fails.
    ``status`` and ``regress`` show the MOPO cell as before and the plugin's cell with its one-line problem
    (regress: not judged, so the check fails); ``run suite`` still refuses the suite in one line."""
    _plugins_for_workers(monkeypatch, tmp_path, {"fixture-plugins": {
        "ocean_bench.rollouts": {"fx_cautious": "ocean_bench_examples.cautious:CautiousRollout"}}})
    try:
        suite = _suite(tmp_path, '[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\n'
                                 'rollout = ["mbpo", "fx_cautious"]\n"rollout.fx_cautious.quantile" = 0.3\n')
        res, base = tmp_path / "res", tmp_path / "base.parquet"
        common = ["--results", str(res)]
        out = runner.invoke(app, ["run", "suite", str(suite), *common, "--threads", "1"])
        assert out.exit_code == 0, out.output
        out = runner.invoke(app, ["regress", str(suite), *common, "--baseline", str(base), "--update-baseline"])
        assert out.exit_code == 0, out.output
        eps = next((tmp_path / "site").glob("fixture_plugins-*.dist-info")) / "entry_points.txt"
        eps.write_text("[ocean_bench.rollouts]\nfx_cautious = failplug:Thing\n")
        reset_plugins()
        env = {"COLUMNS": "400"}
        problem = "rollout plugin 'fx_cautious' (fixture-plugins 1.0, failplug:Thing) failed to import: ImportError"

        st = runner.invoke(app, ["status", str(suite), *common], env=env)
        assert st.exit_code == 0, st.output
        rows = [ln.replace(" ", "") for ln in st.output.splitlines() if "hopper-random-v2" in ln]
        assert any("│mopo│mbpo│" in r and "│1│" in r for r in rows), st.output
        assert any("│mopo│fx_cautious│" in r and problem.replace(" ", "") in r for r in rows), st.output
        assert "1 done, 0 running, 0 interrupted, 0 failed, 0 damaged, 0 missing" in st.output
        assert "1 run(s) of 1 cell(s) not read: their plugin cannot be used here" in " ".join(st.output.split())
        only = runner.invoke(app, ["status", str(suite), *common, "--only", "rollout=mbpo"], env=env)
        assert only.exit_code == 0 and "fx_cautious" not in only.output, only.output

        rg = runner.invoke(app, ["regress", str(suite), *common, "--baseline", str(base)], env=env)
        assert rg.exit_code == 1, rg.output
        text = " ".join(rg.output.split())
        assert f"plugin unusable ({problem}" in text, rg.output
        assert ("1 of 2 cells within tolerance (1 judged exactly, 0 by the statistical tolerance, 1 not judged: "
                "their plugin cannot be used here)") in text, rg.output
        rg = runner.invoke(app, ["regress", str(suite), *common, "--baseline", str(base), "--only",
                                 "rollout=fx_cautious"], env=env)
        assert rg.exit_code == 1 and "0 of 1 cells within tolerance" in " ".join(rg.output.split()), rg.output

        _one_line_error(runner.invoke(app, ["run", "suite", str(suite), *common]), [str(suite), problem])
    finally:
        monkeypatch.undo()
        reset_plugins()


def test_after_a_plugin_version_changes_the_dry_run_and_run_suite_say_which_runs_are_new(tmp_path, monkeypatch):
    """Two seeds of MOPO+plugin trained under fixture-plugins 1.0; at 1.1 their run ids are new, and both the
    dry run and ``run suite`` say why: "2 runs new: plugin fixture-plugins 1.0 → 1.1 (rollout fx_cautious)"."""
    from ocean_bench import estimate

    monkeypatch.setattr(estimate, "rates_for_estimate", lambda dev, p, numerics="default": (FIXED_RATES, "fixed rates"))
    _plugins_for_workers(monkeypatch, tmp_path, {"fixture-plugins": {
        "ocean_bench.rollouts": {"fx_cautious": "ocean_bench_examples.cautious:CautiousRollout"}}})
    try:
        suite = _suite(tmp_path, '[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\nrollout = "fx_cautious"\n')
        suite.write_text(suite.read_text().replace("seeds = 1", "seeds = 2"))
        common = ["--results", str(tmp_path / "res")]
        out = runner.invoke(app, ["run", "suite", str(suite), *common, "--threads", "1"])
        assert out.exit_code == 0 and "runs new" not in out.output, out.output
        info = next((tmp_path / "site").glob("fixture_plugins-*.dist-info"))
        (info / "METADATA").write_text((info / "METADATA").read_text().replace("Version: 1.0", "Version: 1.1"))
        info.rename(info.with_name("fixture_plugins-1.1.dist-info"))
        reset_plugins()
        line = "2 runs new: plugin fixture-plugins 1.0 → 1.1 (rollout fx_cautious); the runs of fixture-plugins 1.0"
        dry = runner.invoke(app, ["run", "suite", str(suite), *common, "--dry-run"], env={"COLUMNS": "400"})
        assert dry.exit_code == 0 and line in dry.output, dry.output
        out = runner.invoke(app, ["run", "suite", str(suite), *common, "--threads", "1", "--only", "seed=1"],
                            env={"COLUMNS": "400"})
        assert out.exit_code == 0, out.output
        assert line.replace("2 runs", "1 run") in out.output and "0 already done, 1 to run" in out.output
        again = runner.invoke(app, ["run", "suite", str(suite), *common, "--dry-run"], env={"COLUMNS": "400"})
        assert line.replace("2 runs", "1 run") in again.output, again.output  # seed 1 is done at 1.1
    finally:
        monkeypatch.undo()
        reset_plugins()
