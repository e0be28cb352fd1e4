"""Running many RunSpecs: the state of each run in the store, and the local / Ray backends."""

from __future__ import annotations

import json
import os
import socket
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from ocean_bench.config import RunSpec
from ocean_bench.store import DamagedRun, read_manifest, read_run, run_path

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


def run_state(root: Path, spec: RunSpec) -> RunState:
    """done: a readable Parquet with a final row and a manifest that says done; running: a live process
    on this host (or another host) works on it; interrupted: its process on this host is gone (it will
    resume from its checkpoint); failed: it raised (the error's last line is kept); damaged: a file of
    it cannot be read, or says done without the other (the reason is kept; ``run suite`` moves the
    files aside and trains it again); missing: never started."""
    parquet = run_path(root, spec.suite, spec.run_id)
    try:
        man = read_manifest(root, spec.suite, spec.run_id)
    except DamagedRun as exc:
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
        return RunState(spec.run_id, "done")
    if status == "failed":
        err = (man.get("error") or "").strip().splitlines()
        return RunState(spec.run_id, "failed", err[-1] if err else "unknown error")
    if status == "running":
        same_host = man.get("host") == socket.gethostname()
        pid = man.get("pid")
        if same_host and isinstance(pid, int) and not _pid_alive(pid):
            return RunState(spec.run_id, "interrupted")
        return RunState(spec.run_id, "running")
    return RunState(spec.run_id, "damaged", f"manifest of {spec.run_id} has an unknown status {status!r}")


def progress_path(root: Path, spec: RunSpec) -> Path:
    return Path(root) / spec.suite / "_progress" / f"{spec.run_id}.json"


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
        tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
        tmp.write_text(json.dumps({"phase": phase, "done": done, "total": total, "time": time.time()}))
        os.replace(tmp, self.path)


def read_progress(root: Path, spec: RunSpec) -> dict | None:
    try:
        return json.loads(progress_path(root, spec).read_text())
    except (OSError, ValueError):
        return None


def run_lock_path(root: Path, spec: RunSpec) -> Path:
    """The per-run lock (``<root>/<suite>/_locks/<run_id>.lock``) a process holds while it trains the run."""
    return Path(root) / spec.suite / "_locks" / spec.run_id


def execute(spec: RunSpec, root: str, threads: int) -> tuple[str, str, str | None]:
    """Run one spec in this process (a pool worker or a Ray task). Never raises: returns
    (run_id, "done" | "failed" | "skipped", last error line or why it was skipped). The manifest keeps
    the full error. The run is claimed with its lock first: a run another live process holds, or one
    that is done by the time the lock is held, is skipped (so two suites on one folder train it once)."""
    import torch

    from ocean_bench.locks import try_lock
    from ocean_bench.train import run

    torch.set_num_threads(max(1, threads))
    root_path = Path(root)
    try:
        with try_lock(run_lock_path(root_path, spec)) as held:
            if not held:
                return spec.run_id, "skipped", "another process is training it"
            if run_state(root_path, spec).state == "done":
                return spec.run_id, "skipped", "another process has finished it"
            try:
                run(spec, root_path, ProgressWriter(progress_path(root_path, spec)))
                return spec.run_id, "done", None
            finally:
                progress_path(root_path, spec).unlink(missing_ok=True)
    except Exception as exc:  # one failed run must not stop the others
        line = f"{type(exc).__name__}: {exc}".strip().splitlines()
        return spec.run_id, "failed", (line[-1] if line else traceback.format_exc(limit=1))
