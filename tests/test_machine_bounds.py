"""Bounds on what oversubscribes the machine: --workers and --threads against its cores, network widths,
a recorded thread count that the machine cannot give, and a dry run that says when workers x threads
exceed the cores."""

import os
import textwrap

import pytest
from typer.testing import CliRunner

from ocean_bench.cli import app

runner = CliRunner()
SUITE = '''profile = "test"
seeds = 1
[[matrix]]
task = "hopper-random-v2"
algo = "mopo"
rollout = "mbpo"
'''


@pytest.fixture
def two_cores(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 2)


def _suite(tmp_path, extra=""):
    p = tmp_path / "b.toml"
    p.write_text(SUITE + textwrap.dedent(extra))
    return str(p)


def _one_error(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


@pytest.mark.parametrize("args, needle", [
    (["--threads", "9999"], "--threads must be in [1, 2] (this machine's cores), got 9999"),
    (["--threads", "3"], "--threads must be in [1, 2] (this machine's cores), got 3"),
    (["--threads", "0"], "--threads must be in [1, 2]"),
    (["--workers", "3"], "--workers must be in [1, 2] (this machine's cores), got 3"),
    (["--workers", "0"], "--workers must be in [1, 2]"),
])
def test_workers_and_threads_are_bounded_by_the_cores(tmp_path, two_cores, args, needle):
    """Before: --threads 9999 was accepted (a 20-second run did not finish in 240 s) and recorded."""
    res = runner.invoke(app, ["run", "suite", _suite(tmp_path), "--results", str(tmp_path / "res"), *args])
    assert needle in _one_error(res)
    assert not (tmp_path / "res").exists()


@pytest.mark.parametrize("key", ["agent.hidden", "dynamics.hidden", "agent.combo_critic_hidden"])
def test_network_widths_are_bounded(tmp_path, key):
    section, name = key.split(".")
    res = runner.invoke(app, ["run", "suite", _suite(tmp_path, f"[defaults.{section}]\n{name} = [256, 100000]\n"),
                              "--dry-run"])
    assert f"{key} must be in [1, 4096] (each value), got (256, 100000)" in _one_error(res)


def test_a_dry_run_warns_when_workers_times_threads_exceed_the_cores(tmp_path, two_cores):
    res = runner.invoke(app, ["run", "suite", _suite(tmp_path), "--dry-run", "--workers", "2", "--threads", "2"])
    assert res.exit_code == 0, res.output
    assert "--workers 2 x --threads 2 = 4 threads on 2 cores" in " ".join(res.output.split())
    ok = runner.invoke(app, ["run", "suite", _suite(tmp_path), "--dry-run", "--workers", "2", "--threads", "1"])
    assert ok.exit_code == 0 and "oversubscribed" not in ok.output


def test_a_recorded_thread_count_above_the_cores_is_not_resumed_with(tmp_path):
    """Before: the manifest recorded 9999 and a plain rerun resumed with it."""
    from ocean_bench.schedule import plan_threads
    from ocean_bench.store import write_manifest
    from ocean_bench.suites import load_suite

    (sp,) = load_suite(_suite(tmp_path)).specs
    write_manifest(tmp_path / "res", sp.suite, sp.run_id, {"run_id": sp.run_id, "status": "failed",
                                                            "record": {"torch_threads": 9999}})
    threads, lines = plan_threads(tmp_path / "res", [[sp]], None, 1, max_threads=2)
    assert threads == [1] and any("recorded 9999 torch threads, more than this machine's 2 cores" in ln
                                  for ln in lines), lines
    threads, _ = plan_threads(tmp_path / "res", [[sp]], None, 1)  # Ray: the cluster's cores are not ours
    assert threads == [9999]
