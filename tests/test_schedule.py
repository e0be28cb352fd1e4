"""The scheduler: populations (grouping, per-member locks, the CLI flag and dry run, P = 2 equals P = 1),
SIGKILL and resume, failure isolation, status, and the Ray backend."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

import ocean_bench.train as train
from ocean_bench.cli import app
from ocean_bench.locks import try_lock
from ocean_bench.schedule import (
    execute_population,
    group_populations,
    population_key,
    progress_path,
    read_progress,
    run_lock_path,
    run_state,
)
from ocean_bench.store import read_manifest, write_manifest, write_run
from ocean_bench.suites import load_suite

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


def _kill_worker_of(cmd: list[str], manifest: Path) -> tuple[str, int]:
    """Start ``cmd`` (a ``run suite``), SIGKILL the worker process named by ``manifest`` once it
    appears, and return the command's output and exit code."""
    proc = subprocess.Popen(cmd, env={**os.environ, "COLUMNS": "200"}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not manifest.exists():
        time.sleep(0.1)
    os.kill(json.loads(manifest.read_text())["pid"], signal.SIGKILL)
    out, _ = proc.communicate(timeout=300)
    return out, proc.returncode


@pytest.mark.slow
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
    assert f"resumed {second.run_id} from step 500" in out.stdout  # the worker says so when it resumes
    assert f"done   {second.run_id} (resumed from step 500)" in out.stdout
    assert first_file.stat().st_mtime_ns == mtime  # not repeated
    man = read_manifest(res, "sched", second.run_id)
    assert man["status"] == "done" and man["resumed_from_step"] == 500
    df = pd.read_parquet(res)
    assert sorted(df.groupby("run_id")["step"].apply(list).tolist()) == [[500, 1000], [500, 1000]]
    assert not df.duplicated(["run_id", "step"]).any()

    st = runner.invoke(app, ["status", str(suite), "--results", str(res)])
    assert st.exit_code == 0 and "2 done, 0 running, 0 interrupted, 0 failed, 0 damaged, 0 missing" in st.output


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_a_killed_worker_interrupts_only_its_run(tmp_path):
    """SIGKILL of a worker: no code failed, so its run is interrupted (resumable), with the reason."""
    suite = _suite(tmp_path, ["mbpo", "noise"])
    res = tmp_path / "res"
    first, second = load_suite(str(suite)).specs
    out, rc = _kill_worker_of(_cli("run", "suite", str(suite), "--results", str(res)),
                              res / "sched" / "_manifests" / f"{first.run_id}.json")
    assert rc == 1, out
    assert f"interrupted {first.run_id}: its worker process died" in out
    assert "1 finished, 0 failed, 1 interrupted (their worker process or Ray node was lost" in out
    state = run_state(res, first)
    assert state.state == "interrupted" and "its worker process died (killed or out of memory)" in state.error
    assert run_state(res, second).state == "done"


@pytest.mark.parametrize("sig, how", [(signal.SIGTERM, "signal 15"), (signal.SIGINT, "Ctrl-C")])
def test_run_single_stopped_by_a_signal_is_interrupted(tmp_path, sig, how):
    """``kill <pid>`` (SIGTERM) or Ctrl-C (SIGINT) of ``run single``: rc 130, one line, and the manifest says
    interrupted (not failed, not running with a dead pid)."""
    res = tmp_path / "res"
    # SIGINT as a terminal's Ctrl-C delivers it (a job started in the background of a script inherits it ignored)
    proc = subprocess.Popen([sys.executable, "-m", "ocean_bench.cli", "run", "single", "--profile", "test",
                             "--results", str(res)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    manifests = res / "single" / "_manifests"
    deadline = time.time() + 120
    while time.time() < deadline and not any(manifests.glob("*.json")):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    (path,) = manifests.glob("*.json")
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, out + err
    assert err.strip().splitlines() == [f"interrupted: {path.stem} keeps its last checkpoint; the same `run single` "
                                        "resumes it"], err
    man = json.loads(path.read_text())
    assert man["status"] == "interrupted" and man["error"] == f"interrupted ({how}); rerun to resume"


@pytest.mark.slow
def test_sigterm_stops_the_workers_with_the_suite_and_a_rerun_resumes(tmp_path):
    """``kill <pid>`` of ``run suite`` (SIGTERM: what nohup'd jobs get) must not leave its workers training
    on, orphaned; the interrupted run resumes."""
    suite = _suite(tmp_path, ["mbpo"])
    res = tmp_path / "res"
    (spec,) = load_suite(str(suite)).specs
    proc = subprocess.Popen(_cli("run", "suite", str(suite), "--results", str(res)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    manifest = res / "sched" / "_manifests" / f"{spec.run_id}.json"
    deadline = time.time() + 120
    while time.time() < deadline and not manifest.exists():
        time.sleep(0.1)
    worker = json.loads(manifest.read_text())["pid"]
    os.kill(proc.pid, signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in out and "Traceback" not in out, out
    deadline = time.time() + 10
    while Path(f"/proc/{worker}").exists() and time.time() < deadline:
        time.sleep(0.1)
    assert not Path(f"/proc/{worker}").exists(), "the worker outlived the suite"
    assert run_state(res, spec).state == "interrupted"
    again = subprocess.run(_cli("run", "suite", str(suite), "--results", str(res)), capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0 and run_state(res, spec).state == "done", again.stdout + again.stderr


# -- populations ---------------------------------------------------------------------------------------
CELLS = """
profile = "test"
seeds = 5
[[matrix]]
task = "hopper-random-v2"
algo = "mopo"
rollout = ["mbpo", "ocean"]
[[matrix]]
task = "hopper-random-v2"
algo = "rambo"
[[matrix]]
task = "hopper-random-v2"
algo = "mopo"
rollout = "mbpo"
"dynamics.share_across_seeds" = false
"""


def _cells(tmp_path, text=CELLS):
    """Four cells of five seeds: MOPO with MBPO and OCEAN rollouts (populations of any size), RAMBO and
    MOPO with a dynamics model per seed (populations of 1); specs cell by cell, seeds ascending."""
    p = tmp_path / "cells.toml"
    p.write_text(text)
    specs = list(load_suite(str(p)).specs)
    return p, [specs[i:i + 5] for i in range(0, 20, 5)]


def test_population_key_is_the_spec_but_its_seed(tmp_path):
    _, (mbpo, ocean, rambo, own) = _cells(tmp_path)
    assert len({population_key(sp) for sp in mbpo}) == 1
    assert len({population_key(sp) for cell in (mbpo, ocean, rambo, own) for sp in cell}) == 4
    # what else differs parts a population: the suite (its files' folder), the checkpoint interval
    assert population_key(replace(mbpo[0], suite="other")) != population_key(mbpo[0])
    assert population_key(replace(mbpo[0], checkpoint_every=1000)) != population_key(mbpo[0])


def test_populations_are_a_cells_seeds_in_chunks_of_k_capped_by_max_population(tmp_path):
    _, (mbpo, ocean, rambo, own) = _cells(tmp_path)
    specs = [*mbpo, *ocean, *rambo, *own]
    singles = [[sp] for sp in [*rambo, *own]]  # RAMBO and per-seed dynamics models: max_population 1
    assert all(train.max_population(sp) == 1 for sp in [*rambo, *own]) and train.max_population(mbpo[0]) >= 5
    assert group_populations(specs) == [mbpo, ocean, *singles]  # default: all of a cell's seeds
    assert group_populations(specs, 5) == group_populations(specs, 50) == group_populations(specs)
    assert group_populations(specs, 2) == [mbpo[:2], mbpo[2:4], mbpo[4:], ocean[:2], ocean[2:4], ocean[4:],
                                           *singles]
    assert group_populations(specs, 1) == [[sp] for sp in specs]  # each run alone, as before populations
    # cells in the order they first appear, seeds ascending within each, whatever the input order
    assert group_populations(specs[::-1], 3) == [*([sp] for sp in [*own, *rambo]), ocean[:3], ocean[3:], mbpo[:3],
                                                 mbpo[3:]]


def test_dry_run_shows_the_populations(tmp_path, monkeypatch):
    import collections

    from ocean_bench import estimate

    # the grouping is under test, not the rates: measuring them at P = 5, 2 and 1 took ~45 s
    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: collections.defaultdict(lambda: 100.0))
    path, _ = _cells(tmp_path)
    lines = {}
    for k in (None, "2", "1"):
        args = ["run", "suite", str(path), "--dry-run", "--results", str(tmp_path / "res")]
        out = runner.invoke(app, args + (["--population", k] if k else []), env={"COLUMNS": "200"})
        assert out.exit_code == 0, out.output
        lines[k] = out.output
    assert "20 runs in 12 populations (2 of P = 5, 10 of P = 1)" in lines[None]
    assert "20 runs in 16 populations (4 of P = 2, 12 of P = 1)" in lines["2"]
    assert "20 runs in 20 populations (20 of P = 1)" in lines["1"]
    ocean_row = next(ln for ln in lines["2"].splitlines() if " ocean " in ln)
    assert "0,1,2,3,4" in ocean_row and "2 ×2, 1" in ocean_row  # the cell's populations: 2, 2, 1
    assert not (tmp_path / "res").exists()


def _finish(root, spec):
    """What a finished run leaves: its Parquet file (with a final row), then a manifest that says done."""
    write_run(root, spec.suite, spec.run_id, pd.DataFrame({"run_id": [spec.run_id], "step": [1], "final": [True]}))
    write_manifest(root, spec.suite, spec.run_id, {"run_id": spec.run_id, "status": "done"})


def test_a_population_claims_each_member_and_skips_those_held_or_done(tmp_path, monkeypatch):
    _, (pop, *_) = _cells(tmp_path)
    held, done, a, b, _ = pop
    res = tmp_path / "res"
    _finish(res, done)
    trained = []

    def fake_population(members, root, progress, placement=None):
        trained.append([sp.run_id for sp in members])
        for sp in members:
            with try_lock(run_lock_path(root, sp)) as free:
                assert not free  # held by the population's process while it trains
            progress(sp, "train", 1, 2)  # each member reports to its own progress file
            assert read_progress(root, sp)["done"] == 1 and read_progress(root, sp)["phase"] == "train"
            _finish(root, sp)

    monkeypatch.setattr(train, "run_population", fake_population)
    with try_lock(run_lock_path(res, held)) as mine:  # another holder of one member's lock
        assert mine
        out = execute_population([held, done, a, b], str(res), 1)
    assert trained == [[a.run_id, b.run_id]]  # one population of the members left, once
    assert out == [(held.run_id, "skipped", "another process is training it"),
                   (done.run_id, "skipped", "another process has finished it"),
                   (a.run_id, "done", None), (b.run_id, "done", None)]
    assert not any(progress_path(res, sp).exists() for sp in pop)
    for sp in (a, b):  # the locks are free again
        with try_lock(run_lock_path(res, sp)) as free:
            assert free


def test_a_failing_population_fails_its_members_that_are_not_done(tmp_path, monkeypatch):
    _, (pop, *_) = _cells(tmp_path)
    first, second, third, fourth, _ = pop
    res = tmp_path / "res"

    def fake_population(members, root, progress, placement=None):
        _finish(root, members[0])  # trained before the failure
        write_manifest(root, second.suite, second.run_id, {"run_id": second.run_id, "status": "failed",
                                                            "error": "RuntimeError: boom"})  # the one that raised
        raise RuntimeError("boom")

    monkeypatch.setattr(train, "run_population", fake_population)
    out = execute_population([first, second, third], str(res), 1)
    assert out == [(first.run_id, "done", None), (second.run_id, "failed", "RuntimeError: boom"),
                   (third.run_id, "failed", "its population failed: RuntimeError: boom")]
    assert run_state(res, first).state == "done"
    assert run_state(res, second).error == "RuntimeError: boom"
    assert run_state(res, third).state == "failed" and run_state(res, third).error == out[2][2]
    # a population that returns with a member not done: that member is not reported done
    monkeypatch.setattr(train, "run_population", lambda members, root, progress, placement=None: None)
    assert execute_population([fourth], str(res), 1) == [
        (fourth.run_id, "failed", "its population ended but the run is missing")]


def test_a_population_of_two_writes_what_runs_alone_write(tmp_path):
    """--population 2 over seeds 0-2 of one cell: populations {0, 1} and {2}; every seed's Parquet file,
    samples and manifest equal those of --population 1, under the same run ids (seeds do not depend on
    their companions)."""
    p = tmp_path / "pair.toml"
    p.write_text('profile = "test"\nseeds = 3\n[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\n'
                 'rollout = "mbpo"\n')
    s0, s1, s2 = load_suite(str(p)).specs
    for k in ("1", "2"):
        out = runner.invoke(app, ["run", "suite", str(p), "--results", str(tmp_path / k), "--population", k,
                                  "--workers", "2", "--threads", "1"], env={"COLUMNS": "200"})
        assert out.exit_code == 0 and "3 finished, 0 failed" in out.output, out.output
    assert "3 to run on local in 2 populations (1 of P = 2, 1 of P = 1)" in out.output
    runs = {k: sorted(f.name for f in (tmp_path / k / "pair" / "runs").iterdir()) for k in ("1", "2")}
    assert runs["1"] == runs["2"] == sorted(f"{sp.run_id}.parquet" for sp in (s0, s1, s2))
    for sp in (s0, s1, s2):
        for folder in ("runs", "_samples"):
            a, b = (pd.read_parquet(tmp_path / k / "pair" / folder / f"{sp.run_id}.parquet") for k in ("1", "2"))
            pd.testing.assert_frame_equal(a.drop(columns="wall_time_s", errors="ignore"),
                                          b.drop(columns="wall_time_s", errors="ignore"))
        alone, together = (read_manifest(tmp_path / k, "pair", sp.run_id) for k in ("1", "2"))
        for man in (alone, together):  # when, where and beside whom it ran, whether it found the model cached
            for key in ("started", "finished", "pid", "timing", "population"):
                man.pop(key)
            for key in ("cached", "cache_key"):
                man["dynamics"].pop(key, None)
        assert alone == together and together["status"] == "done"
    # seeds 0 and 1 trained in one process: one population, as their manifests say
    assert read_manifest(tmp_path / "2", "pair", s0.run_id)["population"] == [0, 1]
    assert read_manifest(tmp_path / "2", "pair", s0.run_id)["pid"] == read_manifest(tmp_path / "2", "pair",
                                                                                     s1.run_id)["pid"]


@pytest.mark.slow
def test_a_killed_worker_interrupts_the_members_of_its_population_it_had_started(tmp_path):
    """The worker training population {s0, s1} is killed while s0 trains: s0 is interrupted ("its worker
    process died", it resumes on a rerun); s1 is done (retried, if the population had not started it) or
    interrupted likewise."""

    p = tmp_path / "pair.toml"
    p.write_text('profile = "test"\nseeds = 2\n[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\n'
                 'rollout = "mbpo"\n')
    res = tmp_path / "res"
    s0, s1 = load_suite(str(p)).specs
    out, rc = _kill_worker_of(_cli("run", "suite", str(p), "--results", str(res), "--population", "2"),
                              res / "pair" / "_manifests" / f"{s0.run_id}.json")
    assert rc == 1, out
    assert "in 1 population (1 of P = 2)" in out and "worker process died" in out
    assert run_state(res, s0).state == "interrupted" and "worker process died" in run_state(res, s0).error
    second = run_state(res, s1)
    assert second.state == "done" or (second.state == "interrupted" and "worker process died" in second.error)


def test_a_run_of_another_host_is_running_while_its_lock_is_held_and_interrupted_after(tmp_path):
    """On another host no pid can be checked: the run lock (in the shared results path) says it."""
    (spec,) = load_suite(str(_suite(tmp_path, ["mbpo"]))).specs
    res = tmp_path / "res"
    write_manifest(res, spec.suite, spec.run_id, {"run_id": spec.run_id, "status": "running", "host": "other-node",
                                                  "pid": 1})
    with try_lock(run_lock_path(res, spec)) as held:
        assert held and run_state(res, spec).state == "running"
    state = run_state(res, spec)
    assert state.state == "interrupted" and "its process on other-node is gone" in state.error


def test_a_manifest_that_says_interrupted_is_interrupted_with_its_reason(tmp_path):
    from ocean_bench.schedule import mark_interrupted

    (spec,) = load_suite(str(_suite(tmp_path, ["mbpo"]))).specs
    res = tmp_path / "res"
    mark_interrupted(res, spec, "its Ray node was lost (NodeDiedError); rerun to resume")
    assert run_state(res, spec).state == "interrupted"
    assert run_state(res, spec).error == "its Ray node was lost (NodeDiedError); rerun to resume"
    st = runner.invoke(app, ["status", str(tmp_path / "sched.toml"), "--results", str(res)], env={"COLUMNS": "400"})
    assert st.exit_code == 0 and "1 interrupted" in st.output and "its Ray node was lost" in st.output


def test_status_refuses_an_only_that_matches_nothing(tmp_path):
    suite = _suite(tmp_path, ["mbpo"])
    out = runner.invoke(app, ["status", str(suite), "--results", str(tmp_path / "res"), "--only", "seed=../../x"])
    assert out.exit_code == 2 and "no run matches --only seed=../../x" in " ".join(out.output.split())


def test_into_a_log_tables_keep_their_width_and_the_progress_line_comes_only_on_change(tmp_path, monkeypatch):
    """Output that is not a terminal: no wrapping at rich's 80 columns, and a progress line only when it says
    something new (a smoke log held the same line 14 times)."""
    import ocean_bench.cli.run as cli_mod

    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    listing = subprocess.run([sys.executable, "-m", "ocean_bench.cli", "data", "list"], env=env,
                             capture_output=True, text=True, timeout=120)
    assert any("as recorded; make it: ocean-bench data generate halfcheetah-medium-replay-v2" in ln
               for ln in listing.stdout.splitlines()), listing.stdout

    monkeypatch.setattr(cli_mod, "PROGRESS_EVERY_S", 0.0)  # a line at every poll, were it not for the rule
    suite = _suite(tmp_path, ["mbpo"])
    out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(tmp_path / "res"), "--threads", "1"])
    assert out.exit_code == 0, out.output
    lines = [ln for ln in out.output.splitlines() if ln.startswith("progress: ")]
    assert lines[0] == "progress: 0/1 finished, 1 running" and len(lines) == len(set(lines)) <= 2, lines
