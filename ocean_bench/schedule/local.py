"""Local backend: a process pool of ``workers`` processes; torch threads split among them."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from ocean_bench.config import RunSpec
from ocean_bench.schedule import execute, run_state
from ocean_bench.store import DamagedRun, read_manifest, write_manifest


def threads_per_worker(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def run_local(specs: list[RunSpec], root: Path, workers: int = 1, threads: int | None = None,
              on_event: Callable[[str, RunSpec, str | None], None] | None = None,
              poll: Callable[[], None] | None = None) -> dict[str, str]:
    """Run ``specs`` (already filtered to the ones not done) and return run_id -> "done" | "failed" | "skipped"
    (another process holds the run, or finished it meanwhile).

    ``on_event(kind, spec, error)`` is called with kind "start" | "done" | "failed" | "skipped"; ``poll()``
    about twice a second while runs are in flight (for live progress). ``threads``: torch threads per
    run (default: cores / workers). A worker that dies
    (killed, out of memory) fails only the run it was working on; the pool is rebuilt for the rest."""
    event = on_event or (lambda kind, spec, err: None)
    threads = threads or threads_per_worker(workers)
    results: dict[str, str] = {}
    todo = list(specs)
    ctx = mp.get_context("spawn")
    crashes: dict[str, int] = {}
    while todo:
        queue = list(todo)
        in_flight: dict = {}
        lost: list[RunSpec] = []  # runs in flight when the pool broke
        broken = False
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            while queue or in_flight:
                # keep exactly `workers` runs in flight, so "start" means a worker has taken the run
                while queue and len(in_flight) < workers and not broken:
                    spec = queue.pop(0)
                    in_flight[pool.submit(execute, spec, str(root), threads)] = spec
                    event("start", spec, None)
                done, _ = wait(set(in_flight), timeout=0.5, return_when=FIRST_COMPLETED)
                for f in done:
                    spec = in_flight.pop(f)
                    try:
                        run_id, status, err = f.result()
                    except BrokenProcessPool:
                        broken = True
                        lost.append(spec)
                        continue
                    results[run_id] = status
                    event(status, spec, err)
                if poll is not None:
                    poll()
                if broken and not in_flight:
                    break
        todo = [s for s in todo if s.run_id not in results]
        if broken:
            # the run a dead worker held is 'interrupted' (its pid is gone): fail it; the others that
            # were in flight are retried, at most once more each (a run that kills its worker before it
            # writes a manifest cannot loop forever)
            for spec in lost:
                crashes[spec.run_id] = crashes.get(spec.run_id, 0) + 1
                if run_state(root, spec).state == "interrupted" or crashes[spec.run_id] >= 2:
                    _mark_worker_died(root, spec)
                    results[spec.run_id] = "failed"
                    event("failed", spec, "worker process died")
            todo = [s for s in todo if s.run_id not in results]
    return results


def _mark_worker_died(root: Path, spec: RunSpec) -> None:
    try:
        man = read_manifest(root, spec.suite, spec.run_id) or {"run_id": spec.run_id}
    except DamagedRun:
        man = {"run_id": spec.run_id}
    man.update(status="failed", error="worker process died (killed or out of memory); rerun to resume")
    write_manifest(root, spec.suite, spec.run_id, man)
