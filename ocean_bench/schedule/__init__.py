"""Running many RunSpecs: the state of each run in the store, their grouping into populations (one
cell's seeds trained together in one process), and the local / Ray backends that run the populations."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from ocean_bench import OceanBenchError, inside, write_atomic
from ocean_bench.config import RunSpec, population_key
from ocean_bench.locks import held
from ocean_bench.store import (
    DamagedRun,
    previous_manifest,
    read_manifest,
    read_rollouts,
    read_run,
    read_samples,
    rollouts_path,
    run_path,
    samples_path,
    write_manifest,
)

STATES = ("done", "running", "interrupted", "failed", "damaged", "missing")


@dataclass(frozen=True)
class RunState:
    run_id: str
    state: str  # one of STATES
    error: str | None = None


def _pid_alive(pid: int) -> bool:
    """True while ``pid`` runs; a killed process left as a zombie (unreaped) counts as gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return True


def sigterm_as_interrupt(signum, frame):
    """A SIGTERM handler: stop as Ctrl-C does (``kill <pid>`` is what a nohup'd suite gets)."""
    raise KeyboardInterrupt(f"signal {signum}")


def run_state(root: Path, spec: RunSpec) -> RunState:
    """done: a readable Parquet with a final row and a manifest that says done (with an error when its
    state samples cannot be read: the run stands, the coverage figure leaves it out); running: a live process
    works on it (on this host: its pid; on another: its run lock is held); interrupted: that process is
    gone, or its manifest says so (its Ray node was lost; it will resume from its checkpoint); failed: it
    raised (the error's last line is kept); damaged: a file of it cannot be read, or says done without the
    other (the reason is kept; ``run suite`` moves the files aside and trains it again); missing: never
    started."""
    try:
        parquet = run_path(root, spec.suite, spec.run_id)
        man = read_manifest(root, spec.suite, spec.run_id)
    except OceanBenchError as exc:  # unreadable, or a file that is a link out of the store (:func:`inside`)
        return RunState(spec.run_id, "damaged", str(exc))
    if man is None:
        if parquet.exists():
            return RunState(spec.run_id, "damaged", f"run file {parquet} has no manifest")
        return RunState(spec.run_id, "missing")
    status = man.get("status")
    if status == "done":
        if not parquet.exists():
            return RunState(spec.run_id, "damaged", f"manifest says done but {parquet} does not exist")
        try:
            read_run(parquet)
        except DamagedRun as exc:
            return RunState(spec.run_id, "damaged", str(exc))
        samples = samples_path(root, spec.suite, spec.run_id)
        if samples.exists():  # the run's numbers are whole; only the coverage figure needs these
            try:
                read_samples(samples)
            except DamagedRun as exc:
                return RunState(spec.run_id, "done", f"{exc}; the report's coverage figure leaves it out")
        figure = rollouts_path(root, spec.suite, spec.run_id)
        if figure.exists():  # likewise Figure 1's rollouts
            try:
                read_rollouts(figure)
            except DamagedRun as exc:
                return RunState(spec.run_id, "done", f"{exc}; the report's Figure 1 leaves it out")
        return RunState(spec.run_id, "done")
    if status == "failed":
        err = (man.get("error") or "").strip().splitlines()
        return RunState(spec.run_id, "failed", err[-1] if err else "unknown error")
    if status == "interrupted":
        return RunState(spec.run_id, "interrupted", man.get("error") or None)
    if status == "running":
        pid = man.get("pid")
        if man.get("host") == socket.gethostname():
            if isinstance(pid, int) and not _pid_alive(pid):
                return RunState(spec.run_id, "interrupted")
        elif not held(run_lock_path(root, spec)):  # on another host: its lock says whether it still runs
            return RunState(spec.run_id, "interrupted", f"its process on {man.get('host')} is gone (its lock "
                                                        "is free)")
        return RunState(spec.run_id, "running")
    return RunState(spec.run_id, "damaged", f"manifest of {spec.run_id} has an unknown status {status!r}")


def run_records(root: Path, spec: RunSpec) -> list[dict]:
    """The compute records (:mod:`ocean_bench.record`) a run's numbers came from: its manifest's, and the
    one before a resume from a checkpoint; [] when its manifest has none or cannot be read."""
    try:
        man = read_manifest(root, spec.suite, spec.run_id) or {}
    except DamagedRun:
        return []
    records = [man["record"]] if isinstance(man.get("record"), dict) else []
    if (man.get("resumed_from_step") or 0) > 0 and isinstance(man.get("previous_record"), dict):
        records.append(man["previous_record"])
    return records


def progress_path(root: Path, spec: RunSpec) -> Path:
    return inside(Path(root), spec.suite, "_progress", f"{spec.run_id}.json")


class ProgressWriter:
    """Writes ``{"phase", "done", "total", "time"}`` for a run at most once a second, so that a
    scheduler in another process (or on another node, with a shared results path) can show it."""

    def __init__(self, path: Path, interval: float = 1.0) -> None:
        self.path, self.interval, self.last = path, interval, 0.0
        path.parent.mkdir(parents=True, exist_ok=True)

    def __call__(self, phase: str, done: int, total: int) -> None:
        now = time.monotonic()
        if now - self.last < self.interval and done != total:
            return
        self.last = now
        line = json.dumps({"phase": phase, "done": done, "total": total, "time": time.time()})
        write_atomic(self.path, lambda tmp: tmp.write_text(line))


def read_progress(root: Path, spec: RunSpec) -> dict | None:
    try:
        return json.loads(progress_path(root, spec).read_text())
    except (OSError, ValueError):
        return None


def run_lock_path(root: Path, spec: RunSpec) -> Path:
    """The per-run lock (``<root>/<suite>/_locks/<run_id>.lock``) a process holds while it trains the run."""
    return inside(Path(root), spec.suite, "_locks", spec.run_id)


def group_populations(specs: list[RunSpec], k: int | None = None) -> list[list[RunSpec]]:
    """``specs`` grouped into populations: specs with the same :func:`population_key` (one cell's seeds),
    seeds ascending, in chunks of at most ``min(k, max_population)`` (``k`` None: all of a cell's seeds,
    capped by :func:`ocean_bench.train.max_population`). Cells in the order they first appear in ``specs``;
    ``k = 1``: each run alone, one process per run."""
    from ocean_bench.train import max_population

    cells: dict[str, list[RunSpec]] = {}
    for spec in specs:
        cells.setdefault(population_key(spec), []).append(spec)
    out: list[list[RunSpec]] = []
    for members in cells.values():
        members = sorted(members, key=lambda sp: sp.seed)
        size = max(1, min(max_population(members[0]), k if k is not None else sys.maxsize))
        out += [members[i:i + size] for i in range(0, len(members), size)]
    return out


def recorded_populations(root: Path, populations: list[list[RunSpec]], explicit: bool) -> tuple[list[list[RunSpec]],
                                                                                            list[str]]:
    """Populations that keep each resumed or retrained run with the seeds its previous manifest recorded
    training beside (default, ``explicit`` False: a population splits into its recorded groups), and the
    warning lines for runs whose grouping changes (``explicit``: ``--population`` asked for it)."""
    out, warnings = [], []
    todo: dict[str, set[int]] = {}  # per cell, the seeds that train now
    for pop in populations:
        for sp in pop:
            todo.setdefault(population_key(sp), set()).add(sp.seed)
    for pop in populations:
        recorded = {}
        for sp in pop:
            prev = (previous_manifest(root, sp.suite, sp.run_id) or {}).get("population")
            recorded[sp.run_id] = tuple(prev) if isinstance(prev, list) and prev else None
        groups: dict = {}
        for sp in pop:
            groups.setdefault(recorded[sp.run_id] if not explicit else None, []).append(sp)
        parts = list(groups.values())
        for part in parts:
            seeds = tuple(sp.seed for sp in part)
            for sp in part:
                rec = recorded[sp.run_id]
                if rec is not None and set(seeds) != set(rec) & todo[population_key(sp)]:
                    warnings.append(f"{sp.run_id} trained in a population of seeds {list(recorded[sp.run_id])} "
                                    f"before; it continues in one of seeds {list(seeds)}")
        out += parts
    return out, warnings


def threads_of_runs(populations: list[list[RunSpec]], threads: int | list[int]) -> dict[str, int]:
    """run_id -> the torch threads of its population: ``threads`` for all, or one per population."""
    per_pop = threads if isinstance(threads, list) else [threads] * len(populations)
    if len(per_pop) != len(populations):
        raise ValueError(f"{len(per_pop)} thread counts for {len(populations)} populations")
    return {sp.run_id: max(1, int(t)) for pop, t in zip(populations, per_pop) for sp in pop}


def plan_threads(root: Path, populations: list[list[RunSpec]], requested: int | None,
                 default: int, max_threads: int | None = None) -> tuple[list[int], list[str]]:
    """The torch threads of each population, and the warning lines to print before any work starts.

    A run that resumes or is trained again (it has a previous manifest, :func:`previous_manifest`)
    continues by default with the thread count its manifest recorded, so that its numbers are the ones
    it would have had; an explicit ``requested`` that differs is honoured, with a warning. A previous
    record of another CPU model, device or library version is warned about (that cannot be chosen).
    A population whose members recorded different thread counts takes its first member's. A portable
    population's default is :data:`~ocean_bench.numerics.PORTABLE_THREADS`, not ``default`` (a count taken
    from the machine's cores would give other numbers on another machine). A recorded count above
    ``max_threads`` (this machine's cores) is not resumed with: the default is, with a warning."""
    from ocean_bench.numerics import PORTABLE_THREADS
    from ocean_bench.record import compute_record, differences

    here = compute_record()
    out, warnings = [], []
    for pop in populations:
        now = {**here, "numerics": pop[0].numerics}
        before = {sp.run_id: (previous_manifest(root, sp.suite, sp.run_id) or {}).get("record") for sp in pop}
        recorded = [r["torch_threads"] for r in before.values() if r and isinstance(r.get("torch_threads"), int)]
        fallback = PORTABLE_THREADS if pop[0].numerics == "portable" else default
        threads = requested if requested is not None else (recorded[0] if recorded else fallback)
        if requested is None and max_threads is not None and threads > max_threads:
            warnings.append(f"{pop[0].run_id} recorded {threads} torch threads, more than this machine's "
                            f"{max_threads} cores; it continues with {fallback}")
            threads = fallback
        out.append(threads)
        for sp in pop:
            rec = before[sp.run_id]
            if not rec:
                continue
            if rec.get("torch_threads") not in (None, threads):
                why = "as --threads asks" if requested is not None else "as its population's first run recorded"
                warnings.append(f"{sp.run_id} ran with {rec['torch_threads']} torch threads before; it continues "
                                f"with {threads} {why}: its numbers from here on are another sample")
            other = [d for d in differences(rec, now) if not d.startswith("torch_threads")]
            if other:
                warnings.append(f"{sp.run_id} ran under another record before ({'; '.join(other)}): its numbers "
                                "from here on are another sample")
    return out, warnings


def plugin_warnings(root: Path, specs: list[RunSpec]) -> list[str]:
    """A line for each run that resumes or is trained again under other plugin code than its manifest
    recorded (:func:`ocean_bench.train.plugin_record`: another version, or the same version's source
    changed, e.g. an editable install edited since), as another library version is warned about."""
    from ocean_bench.train import plugin_record

    out = []
    for sp in specs:
        if not (sp.rollout.plugin or sp.agent.plugin):
            continue
        before = (previous_manifest(root, sp.suite, sp.run_id) or {}).get("plugins") or {}
        for kind, now in plugin_record(sp).items():
            was = before.get(kind)
            if was and (was.get("version"), was.get("source_sha256")) != (now["version"], now["source_sha256"]):
                out.append(f"{sp.run_id} ran under other code of its {kind} plugin {now['name']} before "
                           f"({was.get('dist')} {was.get('version')}, source {was.get('source_sha256')} -> "
                           f"{now['version']}, source {now['source_sha256']}): its numbers from here on are "
                           "another sample")
    return out


def _without_plugins(config: dict) -> str:
    """A run's config (as its manifest keeps it) without its plugins' identities, as one string."""
    plain = json.loads(json.dumps(config, default=str))
    for kind in ("rollout", "agent"):
        if isinstance(plain.get(kind), dict):
            plain[kind].pop("plugin", None)
    return json.dumps(plain, sort_keys=True)


def plugin_changes(root: Path, specs: list[RunSpec]) -> list[str]:
    """Why runs are new: a line per plugin whose identity (distribution and version) is not the one
    the store's runs of the same config were trained under, e.g. "2 runs new: plugin ocean-bench-hplug
    0.1.0 -> 0.1.1 (rollout hplug)". ``specs``: a suite's runs; those with a manifest are not new."""
    from collections import Counter

    from ocean_bench.store import manifest_path

    new = [sp for sp in specs if (sp.rollout.plugin or sp.agent.plugin)
           and not manifest_path(root, sp.suite, sp.run_id).exists()]
    before: dict[str, dict] = {}
    for suite in sorted({sp.suite for sp in new}):
        folder = Path(root) / suite / "_manifests"
        for path in sorted(folder.glob("*.json")) if folder.is_dir() else ():
            try:
                config = json.loads(path.read_text()).get("config")
            except (OSError, ValueError, AttributeError):
                continue  # a damaged manifest: its run's own state says so
            if isinstance(config, dict):
                before.setdefault(_without_plugins(config), config)
    changes: Counter = Counter()
    for sp in new:
        old = before.get(_without_plugins(sp.to_dict()))
        for kind, cfg in (("rollout", sp.rollout), ("agent", sp.agent)):
            was = ((old or {}).get(kind) or {}).get("plugin")
            if old is not None and cfg.plugin and was != cfg.plugin:
                name = cfg.strategy if kind == "rollout" else cfg.algo
                changes[(kind, name, str(was), cfg.plugin)] += 1
    out = []
    for (kind, name, was, now), n in sorted(changes.items()):
        (dist_was, _, v_was), (dist_now, _, v_now) = was.rpartition(" "), now.rpartition(" ")
        what = f"{dist_now} {v_was} → {v_now}" if dist_was == dist_now else f"{was} → {now}"
        out.append(f"{n} run{'s' * (n != 1)} new: plugin {what} ({kind} {name}); the runs of {was} stay in the "
                   "store")
    return out


def mark_failed(root: Path, spec: RunSpec, error: str, **extra) -> None:
    """Say in ``spec``'s manifest that it failed with ``error`` (for a run whose own process could not:
    its worker died, or a companion of its population raised before it was trained); ``extra`` keys are
    added (a Ray task's ``placement``)."""
    _mark(root, spec, status="failed", error=error, **extra)


def mark_interrupted(root: Path, spec: RunSpec, reason: str) -> None:
    """Say in ``spec``'s manifest that it stopped while no code failed (its Ray node was lost, its
    worker was killed): ``interrupted``, with ``reason``; the next ``run suite`` resumes it."""
    _mark(root, spec, status="interrupted", error=reason)


def _mark(root: Path, spec: RunSpec, **fields) -> None:
    try:
        man = read_manifest(root, spec.suite, spec.run_id) or {"run_id": spec.run_id}
    except DamagedRun:
        man = {"run_id": spec.run_id}
    man.update(fields)
    write_manifest(root, spec.suite, spec.run_id, man)


def execute_population(specs: list[RunSpec], root: str, threads: int,
                       placement: dict | None = None) -> list[tuple[str, str, str | None]]:
    """Train one population (one cell's seeds, :func:`group_populations`) in this process (a pool worker
    or a Ray task). Never raises: returns (run_id, "done" | "failed" | "skipped", last error line or why
    it was skipped) per member, in the order of ``specs``.

    Each member is claimed with its lock first: a member another live process holds, or one that is
    done by the time its lock is held, is skipped (so two suites on one folder train it once); the
    others train together (:func:`ocean_bench.train.run_population`), holding their locks until the
    population ends, each writing its own progress file. When the population raises, every member that
    is not done fails with its error line (a member whose manifest does not say so is marked failed).
    ``placement``: :func:`~ocean_bench.train.run_population`'s."""
    from ocean_bench.numerics import apply

    try:
        apply(specs[0].numerics)  # before torch computes anything in this worker
    except OceanBenchError as exc:
        return [(sp.run_id, "failed", str(exc)) for sp in specs]
    import torch

    from ocean_bench.locks import try_lock
    from ocean_bench.train import run_population

    torch.set_num_threads(max(1, threads))
    root_path = Path(root)
    out: dict[str, tuple[str, str, str | None]] = {}
    members: list[RunSpec] = []
    with contextlib.ExitStack() as locks:
        try:
            for spec in specs:
                if not locks.enter_context(try_lock(run_lock_path(root_path, spec))):
                    out[spec.run_id] = (spec.run_id, "skipped", "another process is training it")
                elif run_state(root_path, spec).state == "done":
                    out[spec.run_id] = (spec.run_id, "skipped", "another process has finished it")
                else:
                    members.append(spec)
            results: dict = {}
            if members:
                writers = {sp.run_id: ProgressWriter(progress_path(root_path, sp)) for sp in members}
                try:
                    results = run_population(members, root_path, lambda sp, phase, done, total:
                                             writers[sp.run_id](phase, done, total), placement)
                finally:
                    for sp in members:
                        progress_path(root_path, sp).unlink(missing_ok=True)
        except Exception as exc:  # one failed population must not stop the others
            line = f"{type(exc).__name__}: {exc}".strip().splitlines()
            line = line[-1] if line else traceback.format_exc(limit=1)
            claimed = {sp.run_id for sp in members}
            for sp in specs:
                if sp.run_id in out:
                    continue
                state = run_state(root_path, sp).state if sp.run_id in claimed else None
                if state == "done":  # trained before the population failed
                    out[sp.run_id] = (sp.run_id, "done", None)
                    continue
                err = line if state == "failed" else f"its population failed: {line}"
                if sp.run_id in claimed and state != "failed":  # its lock is held here: nobody else writes it
                    with contextlib.suppress(OSError, OceanBenchError):
                        mark_failed(root_path, sp, err)
                out[sp.run_id] = (sp.run_id, "failed", err)
            return [out[sp.run_id] for sp in specs]
    for sp in members:
        state, res = run_state(root_path, sp).state, (results or {}).get(sp.run_id)
        if state == "done":
            out[sp.run_id] = (sp.run_id, "done", None)
        elif isinstance(res, BaseException):  # this seed failed alone (e.g. it diverged); its companions went on
            out[sp.run_id] = (sp.run_id, "failed", f"{type(res).__name__}: {res}".strip().splitlines()[-1])
        else:
            out[sp.run_id] = (sp.run_id, "failed", f"its population ended but the run is {state}")
    return [out[sp.run_id] for sp in specs]
