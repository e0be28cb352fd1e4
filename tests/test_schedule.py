"""The scheduler: SIGKILL and resume, failure isolation, status, and the Ray backend."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pandas as pd
import pytest
from typer.testing import CliRunner

from ocean_bench.cli import app
from ocean_bench.schedule import run_state
from ocean_bench.store import read_manifest
from ocean_bench.suites import load_suite

pytestmark = pytest.mark.slow
runner = CliRunner()


def _suite(tmp_path, rollouts, extra=""):
    p = tmp_path / "sched.toml"
    p.write_text(textwrap.dedent(f"""
        profile = "test"
        seeds = 1
        [[matrix]]
        task = ["hopper-random-v2"]
        algo = ["mopo"]
        rollout = {rollouts!r}
        {extra}
    """).replace("'", '"'))
    return p


def _cli(*args):
    """The CLI in a subprocess; one torch thread per run so a busy core cannot stall it."""
    if args[:2] == ("run", "suite"):
        args = (*args, "--threads", "1")
    return [sys.executable, "-m", "ocean_bench.cli", *args]


def test_sigkill_midway_then_rerun_resumes_without_repeating(tmp_path):
    suite = _suite(tmp_path, ["mbpo", "noise"])
    res = tmp_path / "res"
    specs = load_suite(str(suite)).specs
    first, second = specs
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_cli("run", "suite", str(suite), "--results", str(res), "--workers", "1"), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    ckpt = res / "sched" / "_checkpoints" / f"{second.run_id}.pt"
    deadline = time.time() + 300
    while time.time() < deadline and not ckpt.exists():
        assert proc.poll() is None, "the suite ended before it could be killed"
        time.sleep(0.2)
    assert ckpt.exists(), "no checkpoint of the second run appeared"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 10  # the worker dies asynchronously
    while run_state(res, second).state == "running" and time.time() < deadline:
        time.sleep(0.1)
    assert run_state(res, first).state == "done"
    assert run_state(res, second).state == "interrupted"
    first_file = res / "sched" / "runs" / f"{first.run_id}.parquet"
    mtime = first_file.stat().st_mtime_ns

    out = subprocess.run(_cli("run", "suite", str(suite), "--results", str(res)), env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "1 already done, 1 to run" in out.stdout
    assert first_file.stat().st_mtime_ns == mtime  # not repeated
    man = read_manifest(res, "sched", second.run_id)
    assert man["status"] == "done" and man["resumed_from_step"] == 500
    df = pd.read_parquet(res)
    assert sorted(df.groupby("run_id")["step"].apply(list).tolist()) == [[500, 1000], [500, 1000]]
    assert not df.duplicated(["run_id", "step"]).any()

    st = runner.invoke(app, ["status", str(suite), "--results", str(res)])
    assert st.exit_code == 0 and "2 done, 0 running, 0 interrupted, 0 failed, 0 damaged, 0 missing" in st.output


def test_a_failing_run_does_not_stop_the_others(tmp_path, monkeypatch):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "no-d4rl-here"))
    suite = _suite(tmp_path, ["mbpo"], 'source = ["d4rl", "builtin"]')
    res = tmp_path / "res"
    out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res)])
    assert out.exit_code == 1
    states = {sp.data.source: run_state(res, sp) for sp in load_suite(str(suite)).specs}
    assert states["builtin"].state == "done"
    assert states["d4rl"].state == "failed" and states["d4rl"].error
    st = runner.invoke(app, ["status", str(suite), "--results", str(res)])
    assert "1 done" in st.output and "1 failed" in st.output


def test_ray_backend_gives_the_same_results_as_local(tmp_path):
    pytest.importorskip("ray")
    suite = _suite(tmp_path, ["ocean"])
    env = {**os.environ, "RAY_AUTH_MODE": "disabled"}
    for backend in ("local", "ray"):
        out = subprocess.run(_cli("run", "suite", str(suite), "--results", str(tmp_path / backend),
                                  "--backend", backend), env=env, capture_output=True, text=True, timeout=400)
        assert out.returncode == 0, out.stdout + out.stderr
    a, b = (pd.read_parquet(tmp_path / k).drop(columns="wall_time_s") for k in ("local", "ray"))
    pd.testing.assert_frame_equal(a, b)


def test_a_killed_worker_fails_only_its_run(tmp_path):
    import json

    suite = _suite(tmp_path, ["mbpo", "noise"])
    res = tmp_path / "res"
    first, second = load_suite(str(suite)).specs
    proc = subprocess.Popen(_cli("run", "suite", str(suite), "--results", str(res)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    man = res / "sched" / "_manifests" / f"{first.run_id}.json"
    deadline = time.time() + 120
    while time.time() < deadline and not man.exists():
        time.sleep(0.1)
    os.kill(json.loads(man.read_text())["pid"], signal.SIGKILL)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 1, out
    assert "worker process died" in out
    assert run_state(res, first).state == "failed" and "worker process died" in run_state(res, first).error
    assert run_state(res, second).state == "done"
