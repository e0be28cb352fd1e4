"""Local backend: a process pool of ``workers`` processes, each training one population at a time;
torch threads split among them."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from ocean_bench.config import RunSpec
from ocean_bench.schedule import (
    execute_population,
    mark_failed,
    mark_interrupted,
    run_state,
    sigterm_as_interrupt,
    threads_of_runs,
)


def threads_per_worker(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))


@contextlib.contextmanager
def _workers_stop_with_us(pool: ProcessPoolExecutor):
    """While the block runs, SIGTERM interrupts this process like Ctrl-C; on any interruption the pool's
    workers are terminated (they would otherwise train on, orphaned, holding their runs' locks) and the
    pool is shut down without waiting. What they had checkpointed resumes on the next ``run suite``."""
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, sigterm_as_interrupt) if main else None
    try:
        with pool:
            try:
                yield pool
            except BaseException:
                for proc in list((pool._processes or {}).values()):  # no public API before Python 3.14
                    proc.terminate()
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)


def run_local(populations: list[list[RunSpec]], root: Path, workers: int = 1, threads: int | list[int] | None = None,
              on_event: Callable[[str, RunSpec, str | None], None] | None = None,
              poll: Callable[[], None] | None = None) -> dict[str, str]:
    """Run ``populations`` (:func:`~ocean_bench.schedule.group_populations` of the runs not done; one
    pool task each) and return run_id -> "done" | "failed" | "skipped" (another process holds the run,
    or finished it meanwhile).

    ``on_event(kind, spec, error)`` is called per run with kind "start" | "done" | "failed" | "skipped";
    ``poll()`` about twice a second while populations are in flight (for live progress). ``threads``:
    torch threads per population (default: cores / workers), or a list of one per population
    (:func:`~ocean_bench.schedule.plan_threads`). A worker that dies (killed, out of memory)
    leaves "interrupted" the runs of the population it was working on that it had started (no code
    failed: they resume on the next ``run suite``; the others are retried); the pool is rebuilt for the
    rest. Workers start under their populations' numeric path
    (:func:`ocean_bench.numerics.environment`; one pool after another when populations differ in it)."""
    from ocean_bench.numerics import environment

    groups: dict[str, list[int]] = {}
    for i, pop in enumerate(populations):
        if pop:
            groups.setdefault(pop[0].numerics, []).append(i)
    if len(groups) > 1:
        results: dict[str, str] = {}
        for idx in groups.values():
            per = [threads[i] for i in idx] if isinstance(threads, list) else threads
            results.update(run_local([populations[i] for i in idx], root, workers, per, on_event, poll))
        return results
    with environment(next(iter(groups), "default")):
        return _run_pools(populations, root, workers, threads, on_event, poll)


def _run_pools(populations, root, workers, threads, on_event, poll) -> dict[str, str]:
    event = on_event or (lambda kind, spec, err: None)
    of_run = threads_of_runs(populations, threads or threads_per_worker(workers))
    results: dict[str, str] = {}
    todo = [list(pop) for pop in populations if pop]
    ctx = mp.get_context("spawn")
    crashes: dict[str, int] = {}
    while todo:
        queue = list(todo)
        in_flight: dict = {}
        lost: list[RunSpec] = []  # members of the populations in flight when the pool broke
        broken = False
        with _workers_stop_with_us(ProcessPoolExecutor(max_workers=workers, mp_context=ctx)) as pool:
            while queue or in_flight:
                # keep exactly `workers` populations in flight, so "start" means a worker has taken them
                while queue and len(in_flight) < workers and not broken:
                    pop = queue.pop(0)
                    in_flight[pool.submit(execute_population, pop, str(root), of_run[pop[0].run_id])] = pop
                    for spec in pop:
                        event("start", spec, None)
                done, _ = wait(set(in_flight), timeout=0.5, return_when=FIRST_COMPLETED)
                for f in done:
                    pop = in_flight.pop(f)
                    try:
                        outcome = f.result()
                    except BrokenProcessPool:
                        broken = True
                        lost += pop
                        continue
                    for spec, (run_id, status, err) in zip(pop, outcome, strict=True):
                        results[run_id] = status
                        event(status, spec, err)
                if poll is not None:
                    poll()
                if broken and not in_flight:
                    break
        if broken:
            # a run the dead worker was training is 'interrupted' (its pid is gone; no code failed): it
            # stays so, with the reason, and resumes on the next `run suite`; one it had finished is done;
            # the others are retried, at most once more each (a run that kills its worker before it writes
            # a manifest cannot loop forever: it fails)
            for spec in lost:
                crashes[spec.run_id] = crashes.get(spec.run_id, 0) + 1
                state = run_state(root, spec).state
                if state in ("done", "failed"):  # finished, or raised, before the worker died
                    results[spec.run_id] = state
                    event(state, spec, run_state(root, spec).error)
                elif state == "interrupted":
                    mark_interrupted(root, spec, "its worker process died (killed or out of memory); rerun to "
                                     "resume")
                    results[spec.run_id] = "interrupted"
                    event("interrupted", spec, "its worker process died")
                elif crashes[spec.run_id] >= 2:
                    mark_failed(root, spec, "its worker process died twice before the run started")
                    results[spec.run_id] = "failed"
                    event("failed", spec, "its worker process died twice before the run started")
        todo = [rest for pop in todo if (rest := [s for s in pop if s.run_id not in results])]
    return results
