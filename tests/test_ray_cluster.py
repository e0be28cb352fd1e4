"""The Ray backend on a real cluster: a head and worker nodes on 127.0.0.1 (tests/ray_cluster.py), a suite
trained across them to --backend local's numbers, GPUs placed by Ray (logical GPUs), a lost node, a killed
driver, caches shared or each node's own, a node that cannot write the results, and the one-line refusals."""

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest
import torch

pytest.importorskip("ray")

from ray_cluster import (  # noqa: E402
    LOOPBACK_RAY,
    _children,
    can_unshare,
    cli,
    cluster_pids,
    foreign_node,
    listening_addresses,
    loopback_cluster,
    node_of,
    raylet_pid,
    wait_for,
)

from ocean_bench.store import read_manifest  # noqa: E402
from ocean_bench.suites import load_suite  # noqa: E402

ENV = {**{k: v for k, v in os.environ.items() if k not in LOOPBACK_RAY}, "RAY_AUTH_MODE": "disabled", "COLUMNS": "200",
       "PYTHONUNBUFFERED": "1"}


def _suite(tmp_path) -> str:
    """Two cells of one task (one population each): MOPO with MBPO's and with OCEAN's rollouts, on the
    portable numeric path (the one whose numbers do not depend on the process they train in: the Ray task
    gets its pins through its runtime_env)."""
    p = tmp_path / "sched.toml"
    p.write_text(textwrap.dedent("""
        profile = "test"
        seeds = 1
        [defaults]
        numerics = "portable"
        [[matrix]]
        task = ["hopper-random-v2"]
        algo = ["mopo"]
        rollout = ["mbpo", "ocean"]
    """))
    return str(p)


def _run(suite: str, res, *extra: str, timeout: float = 600, cache=None) -> subprocess.CompletedProcess:
    env = {**ENV, "OCEAN_BENCH_CACHE": str(cache)} if cache is not None else ENV
    return subprocess.run(cli("run", "suite", suite, "--results", str(res), "--threads", "1", *extra), env=env,
                          capture_output=True, text=True, timeout=timeout)


def _fresh(tmp_path) -> dict:
    """A worker node's ``env_vars``: a cache of the test's own, empty at first. Every comparison with
    :func:`local_numbers` builds its dataset and dynamics model anew (a cached model keeps the thread count
    it was trained at: one another test trained at other threads would give other numbers)."""
    return {"OCEAN_BENCH_CACHE": str(tmp_path / "node-cache")}


def _numbers(res) -> pd.DataFrame:
    return pd.read_parquet(res).drop(columns="wall_time_s").sort_values(["run_id", "step"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def local_numbers(tmp_path_factory):
    """The suite's numbers from --backend local (one worker, one thread)."""
    tmp = tmp_path_factory.mktemp("local")
    out = _run(_suite(tmp), tmp / "res", cache=tmp / "cache")  # built anew, as each cluster test builds its own
    assert out.returncode == 0, out.stdout + out.stderr
    return _numbers(tmp / "res")


def _manifests(res) -> dict[str, dict]:
    folder = res / "sched" / "_manifests"
    return {p.stem: json.loads(p.read_text()) for p in folder.glob("*.json")}


def test_a_suite_trains_across_nodes_to_the_local_numbers_building_a_shared_cache_once(tmp_path, local_numbers):
    suite, res, cache = _suite(tmp_path), tmp_path / "res", tmp_path / "shared-cache"
    shared = {"OCEAN_BENCH_CACHE": str(cache)}
    t0 = time.monotonic()
    with loopback_cluster([{"num_cpus": 1, "env_vars": shared}, {"num_cpus": 1, "env_vars": shared}]) as (c, nodes):
        proc = subprocess.Popen(cli("run", "suite", suite, "--results", str(res), "--threads", "1", "--backend", "ray",
                                    "--address", c.address), env=ENV, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        wait_for(lambda: len(list((res / "sched" / "_progress").glob("*.json"))) == 2, 300, "both runs to start",
                 proc)
        # every Ray process of the cluster and the driver's listen on loopback only
        assert listening_addresses(cluster_pids(c, nodes) | {proc.pid}) <= {"127.0.0.1"}
        output, _ = proc.communicate(timeout=600)
        assert proc.returncode == 0, output
        mans = _manifests(res)
        ran_on = {[n.node_id for n in nodes].index(m["placement"]["node_id"]) for m in mans.values()}
    print(f"two-node suite: {time.monotonic() - t0:.0f} s")
    assert ran_on == {0, 1}  # one population on each worker node (the head has no CPU)
    pd.testing.assert_frame_equal(_numbers(res), local_numbers)
    # the dataset and the dynamics model both runs need: built once in the shared cache, loaded by the other
    assert sorted(m["dynamics"]["cached"] for m in mans.values()) == [False, True]
    assert len(list(cache.glob("dynamics/*.pt"))) == 1, sorted(str(p) for p in cache.rglob("*"))


def test_gpus_are_placed_by_ray(tmp_path):
    """Logical GPUs (Ray schedules them on a CPU machine and sets CUDA_VISIBLE_DEVICES as for real ones): two
    populations on a node with 2 get a GPU each; on a node with 1 they queue (--gpus-per-run 1) or share it
    (0.5). No CUDA device is here, so each run then fails in one line that names what Ray gave it."""
    suite = _suite(tmp_path)

    def placed(res, nodes, gpus: str) -> list[dict]:
        out = _run(suite, res, "--backend", "ray", "--address", c.address, "--device", "cuda", "--gpus-per-run", gpus)
        assert out.returncode == 1, out.stdout + out.stderr
        assert "torch sees no CUDA device there" in out.stdout, out.stdout
        return [m["placement"] for m in _manifests(res).values()]

    with loopback_cluster([{"num_cpus": 2, "num_gpus": 2}]) as (c, nodes):
        two = placed(tmp_path / "two", nodes, "1")
    assert sorted(p["cuda_visible_devices"] for p in two) == ["0", "1"]
    with loopback_cluster([{"num_cpus": 2, "num_gpus": 1}]) as (c, nodes):
        queued = placed(tmp_path / "queued", nodes, "1")
        shared = placed(tmp_path / "shared", nodes, "0.5")
    assert [p["cuda_visible_devices"] for p in queued] == ["0", "0"]
    first, second = sorted(queued, key=lambda p: p["task_started"])
    assert second["task_started"] >= first["task_ended"]  # the second waited for the GPU
    assert [p["cuda_visible_devices"] for p in shared] == ["0", "0"]


def test_a_cluster_refuses_what_no_node_has(tmp_path):
    suite = _suite(tmp_path)
    with loopback_cluster([{"num_cpus": 1, "num_gpus": 1}]) as (c, nodes):
        cpus = "--threads 2: no node of the Ray cluster has 2 CPUs (the largest has 1)"
        gpus = "--gpus-per-run 2: no node of the Ray cluster has 2 GPUs (the largest has 1)"
        for extra, line in ((("--threads", "2"), cpus), (("--threads", "1", "--device", "cuda", "--gpus-per-run", "2"),
                                                         gpus)):
            out = subprocess.run(cli("run", "suite", suite, "--results", str(tmp_path / "res"), "--backend", "ray",
                                     "--address", c.address, *extra), env=ENV, capture_output=True, text=True,
                                 timeout=120)
            assert out.returncode == 2, out.stdout + out.stderr
            assert line in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not list((tmp_path / "res").rglob("*.json"))  # no run started


def test_a_driver_without_the_clusters_token_is_refused_in_one_line(tmp_path):
    suite = _suite(tmp_path)
    with loopback_cluster([{"num_cpus": 1}], token="0123456789abcdef" * 4) as (c, nodes):
        for env in ({"RAY_AUTH_MODE": "disabled"}, {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": "f" * 64}):
            t0 = time.monotonic()
            out = subprocess.run(cli("run", "suite", suite, "--results", str(tmp_path / "res"), "--threads", "1",
                                     "--backend", "ray", "--address", c.address), env={**ENV, **env},
                                 capture_output=True, text=True, timeout=120)
            assert out.returncode == 2, out.stdout + out.stderr
            err = out.stderr.strip().splitlines()
            assert len(err) == 1 and f"cannot join the Ray cluster at {c.address}: " in err[0], out.stderr
            assert "the driver needs the cluster's token" in err[0]
            assert time.monotonic() - t0 < 60


def test_bad_ray_flags_are_one_line_within_seconds(tmp_path):
    suite = _suite(tmp_path)
    cases = [
        (("--backend", "ray", "--address", "127.0.0.1:1"), "cannot connect to Ray at 127.0.0.1:1: nothing listens"),
        (("--backend", "ray", "--address", "no-port"), "--address must be 'auto' or host:port"),
        (("--backend", "ray", "--gpus-per-run", "1"), "--gpus-per-run needs --device cuda"),
        (("--gpus-per-run", "1"), "--gpus-per-run is for --backend ray"),
        (("--backend", "ray", "--device", "cuda"), "--device cuda on --backend ray needs --gpus-per-run"),
        (("--backend", "ray", "--device", "cuda", "--gpus-per-run", "0"), "--gpus-per-run must be in (0, 64]"),
    ]
    for extra, line in cases:
        t0 = time.monotonic()
        out = subprocess.run(cli("run", "suite", suite, "--results", str(tmp_path / "res"), *extra), env=ENV,
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (extra, out.stdout + out.stderr)
        assert line in out.stderr and len(out.stderr.strip().splitlines()) == 1, (extra, out.stderr)
        assert time.monotonic() - t0 < 30, extra
    if not torch.cuda.is_available():  # a driver without a GPU plans a GPU suite, and says what it cannot know
        out = subprocess.run(cli("run", "suite", suite, "--dry-run", "--backend", "ray", "--device", "cuda",
                                 "--gpus-per-run", "0.5"), env=ENV, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "cost unknown here: this machine keeps no cuda rates and has no GPU to measure them" in out.stdout


@pytest.mark.slow
def test_a_lost_node_interrupts_its_runs_and_a_rerun_resumes_them(tmp_path, local_numbers):
    """Each node its own cache (each builds the same bits). A worker node is killed (its raylet by pid, then the
    rest of its processes: a machine that dies) after its run's first checkpoint."""
    suite, res = _suite(tmp_path), tmp_path / "res"
    nodes_env = [{"num_cpus": 1, "env_vars": {"OCEAN_BENCH_CACHE": str(tmp_path / f"cache-{i}")}} for i in range(2)]
    with loopback_cluster(nodes_env) as (c, nodes):
        proc = subprocess.Popen(cli("run", "suite", suite, "--results", str(res), "--threads", "1", "--backend", "ray",
                                    "--address", c.address), env=ENV, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        ckpts = res / "sched" / "_checkpoints"
        wait_for(lambda: any(ckpts.glob("*.pt")), 400, "a checkpoint", proc)
        lost = next(ckpts.glob("*.pt")).stem
        victim = node_of(read_manifest(res, "sched", lost)["pid"], nodes)
        raylet = raylet_pid(nodes[victim])
        rest = _children({raylet})
        os.kill(raylet, signal.SIGKILL)
        for pid in rest:
            os.kill(pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 1, out
        assert f"interrupted {lost}: its Ray node was lost" in out, out
        assert "1 finished, 0 failed, 1 interrupted (their worker process or Ray node was lost" in out, out
        man = read_manifest(res, "sched", lost)
        assert man["status"] == "interrupted" and "node was lost" in man["error"]
        st = subprocess.run(cli("status", suite, "--results", str(res)), env=ENV, capture_output=True, text=True)
        assert "1 done, 0 running, 1 interrupted" in st.stdout, st.stdout

        again = _run(suite, res, "--backend", "ray", "--address", c.address)
        assert again.returncode == 0, again.stdout + again.stderr
        assert read_manifest(res, "sched", lost)["resumed_from_step"] == 500
    pd.testing.assert_frame_equal(_numbers(res), local_numbers)
    assert all(any((tmp_path / f"cache-{i}").glob("dynamics/*.pt")) for i in range(2))  # each built its own


@pytest.mark.slow
def test_a_killed_driver_leaves_no_run_claimed(tmp_path, local_numbers):
    suite, res = _suite(tmp_path), tmp_path / "res"
    shared = _fresh(tmp_path)
    with loopback_cluster([{"num_cpus": 1, "env_vars": shared}, {"num_cpus": 1, "env_vars": shared}]) as (c, nodes):
        proc = subprocess.Popen(cli("run", "suite", suite, "--results", str(res), "--threads", "1", "--backend", "ray",
                                    "--address", c.address), env=ENV, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        ckpts = res / "sched" / "_checkpoints"
        wait_for(lambda: any(ckpts.glob("*.pt")), 400, "a checkpoint", proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        specs = load_suite(suite).specs
        # Ray stops a dead driver's tasks: their runs' processes end, so their locks are free again
        wait_for(lambda: all(_state(res, sp) != "running" for sp in specs), 60, "the driver's tasks to stop")
        again = _run(suite, res, "--backend", "ray", "--address", c.address)
        assert again.returncode == 0, again.stdout + again.stderr
    df = _numbers(res)
    assert not df.duplicated(["run_id", "step"]).any()
    pd.testing.assert_frame_equal(df, local_numbers)


def _state(res, spec) -> str:
    from ocean_bench.schedule import run_state

    return run_state(res, spec).state


@pytest.mark.slow
@pytest.mark.skipif(not can_unshare(), reason="needs root and unshare(1) for a node with a mount namespace of its own")
def test_a_node_that_cannot_write_the_results_fails_its_runs_in_one_line(tmp_path):
    suite, res = _suite(tmp_path), tmp_path / "res"
    (res / "sched" / "_manifests").mkdir(parents=True)
    with loopback_cluster([{"num_cpus": 1}]) as (c, nodes):
        node = foreign_node(c.address, res)
        try:
            node.stdout.readline()  # its raylet is up
            wait_for(lambda: _alive_nodes(c) == 3, 60, "the read-only node to join")
            out = _run(suite, res, "--backend", "ray", "--address", c.address)
        finally:
            os.killpg(node.pid, signal.SIGKILL)
            node.wait()
    assert out.returncode == 1, out.stdout + out.stderr
    lines = [ln for ln in out.stdout.splitlines() if "cannot write the results store" in ln]
    assert len(lines) == 1 and f"at {res} (Read-only file system)" in lines[0], out.stdout
    states = sorted(m["status"] for m in _manifests(res).values())
    assert states == ["done", "failed"]  # the driver kept the failure; the other node's run is whole


def _alive_nodes(cluster) -> int:
    return sum(bool(n.get("Alive")) for n in cluster.global_state.node_table())


@pytest.mark.slow
def test_a_suite_submitted_as_a_ray_job_runs_on_the_cluster_and_status_shows_it(tmp_path, local_numbers):
    """``ray job submit -- ocean-bench run suite ...``: the job's driver joins the cluster through
    ``$RAY_ADDRESS`` (no --address); ``status`` from another shell shows its runs in progress."""
    suite, res = _suite(tmp_path), tmp_path / "res"
    ray_cli = Path(sys.executable).parent / "ray"
    shared = _fresh(tmp_path)
    with loopback_cluster([{"num_cpus": 1, "env_vars": shared}, {"num_cpus": 1, "env_vars": shared}],
                          dashboard=True) as (c, nodes):
        jobs = f"http://{c.webui_url}"
        sub = subprocess.run([str(ray_cli), "job", "submit", "--address", jobs, "--submission-id", "ocean-suite",
                              "--no-wait", "--", str(Path(sys.executable).parent / "ocean-bench"), "run", "suite",
                              suite, "--results", str(res), "--backend", "ray", "--threads", "1"],
                             env=ENV, capture_output=True, text=True, timeout=120)
        assert sub.returncode == 0, sub.stdout + sub.stderr
        seen = []

        def in_progress() -> bool:
            st = subprocess.run(cli("status", suite, "--results", str(res)), env=ENV, capture_output=True, text=True)
            seen.append(st.stdout)
            return re.search(r"\b[1-9]\d* running", st.stdout) is not None

        wait_for(in_progress, 300, "status to show a run in progress")
        logs = subprocess.run([str(ray_cli), "job", "logs", "--address", jobs, "--follow", "ocean-suite"], env=ENV,
                              capture_output=True, text=True, timeout=600)
        status = subprocess.run([str(ray_cli), "job", "status", "--address", jobs, "ocean-suite"], env=ENV,
                                capture_output=True, text=True, timeout=60)
        assert "Job 'ocean-suite' succeeded" in status.stdout, logs.stdout + status.stdout + status.stderr
    assert "suite sched: 2 finished, 0 failed" in logs.stdout, logs.stdout
    pd.testing.assert_frame_equal(_numbers(res), local_numbers)


def test_the_dry_run_counts_the_gpu_hours_the_tasks_hold(tmp_path, monkeypatch):
    """With GPU rates known (fixed here), the dry run of a Ray GPU suite prints the GPU-hours --gpus-per-run
    holds: the suite's GPU-hours times the GPUs of a task."""
    import collections

    from typer.testing import CliRunner

    from ocean_bench import estimate
    from ocean_bench.cli import app
    from ocean_bench.cli import run as cli_mod

    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: collections.defaultdict(lambda: 100.0))
    monkeypatch.setattr(cli_mod, "_rates_here", lambda *a: True)
    base = ["run", "suite", _suite(tmp_path), "--profile", "paper", "--dry-run", "--backend", "ray", "--device", "cuda"]
    out = CliRunner().invoke(app, [*base, "--gpus-per-run", "0.5"], env={"COLUMNS": "300"})
    assert out.exit_code == 0, out.output
    hours = float(re.search(r"estimated ([\d.]+) GPU-hours", out.output).group(1))
    held = float(re.search(r"--gpus-per-run 0.5: each population's Ray task holds 0.5 GPU while it trains, "
                           r"([\d.]+) GPU-hours in all", out.output).group(1))
    assert hours > 1 and held == pytest.approx(hours * 0.5, abs=0.06)
