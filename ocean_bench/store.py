"""The results store: one Parquet file per run plus a JSON manifest, both written atomically.

Layout: ``<root>/<suite>/runs/<run_id>.parquet`` and ``<root>/<suite>/_manifests/<run_id>.json``
(the leading underscore keeps manifests out of ``pandas.read_parquet(<root>)``).

A finished run is a readable Parquet file with a final row and a manifest that says "done",
written in that order. Nothing read from the store is trusted: a file that cannot be read (cut
short, 0 bytes, not JSON / Parquet) raises :class:`DamagedRun`, a one-line error naming the file;
:func:`move_aside` moves a damaged run's files to ``<root>/<suite>/_damaged/`` (never deletes them).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd

from ocean_bench import NoSpace, OceanBenchError, inside, write_atomic


class DamagedRun(OceanBenchError):
    """A file of the store that cannot be read or says something impossible (one line: file and reason)."""


def run_path(root: Path, suite: str, run_id: str) -> Path:
    return inside(root, suite, "runs", f"{run_id}.parquet")


def manifest_path(root: Path, suite: str, run_id: str) -> Path:
    return inside(root, suite, "_manifests", f"{run_id}.json")


class StoreWriteError(OceanBenchError):
    """A file of the store could not be written (one line: the file and the reason)."""


def _atomic(path: Path, write) -> None:
    try:
        write_atomic(path, write)
    except NoSpace as exc:
        raise StoreWriteError(str(exc)) from None
    except OSError as exc:
        raise StoreWriteError(f"cannot write {path} ({exc.strerror or type(exc).__name__})") from None


def check_writable(root: Path, suite: str) -> None:
    """:class:`StoreWriteError` unless every folder a run writes to can take a file: checked before
    training, so that a run never trains to the end and then loses its result."""
    name = f".write-check-{os.getpid()}"  # one per process: concurrent workers must not delete each other's
    for folder in ("runs", "_manifests", "_samples", "_rollouts", "_checkpoints"):
        _atomic(Path(root) / suite / folder / name, lambda p: p.write_bytes(b""))
        (Path(root) / suite / folder / name).unlink(missing_ok=True)


def write_run(root: Path, suite: str, run_id: str, df: pd.DataFrame) -> Path:
    path = run_path(root, suite, run_id)
    _atomic(path, lambda p: df.to_parquet(p, index=False))
    return path


def samples_path(root: Path, suite: str, run_id: str) -> Path:
    return inside(root, suite, "_samples", f"{run_id}.parquet")


def write_samples(root: Path, suite: str, run_id: str, df: pd.DataFrame) -> Path:
    """State samples of a run (dataset vs model-rollout states) for the 'where rollouts go' figure."""
    path = samples_path(root, suite, run_id)
    _atomic(path, lambda p: df.to_parquet(p, index=False))
    return path


def rollouts_path(root: Path, suite: str, run_id: str) -> Path:
    return inside(Path(root), suite, "_rollouts", f"{run_id}.parquet")


def write_rollouts(root: Path, suite: str, run_id: str, df: pd.DataFrame) -> Path:
    """Figure 1's rollouts of a run (:func:`ocean_bench.rollout.figure.figure_rollouts`)."""
    path = rollouts_path(root, suite, run_id)
    _atomic(path, lambda p: df.to_parquet(p, index=False))
    return path


#: the columns every Figure 1 rollouts file has (besides obs_0 ...)
ROLLOUT_COLUMNS = ("run_id", "kind", "start", "step")


def read_rollouts(path: Path) -> pd.DataFrame:
    """One run's Figure 1 rollouts; :class:`DamagedRun` unless readable Parquet with run_id, kind, start,
    step, obs_0 and obs_1 columns, rows of that run only."""
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # as read_run: every pyarrow error of a torn file means the same
        raise DamagedRun(f"rollouts file {path} is unreadable ({_reason(exc)})") from None
    missing = [c for c in (*ROLLOUT_COLUMNS, "obs_0", "obs_1") if c not in df.columns]
    if missing:
        raise DamagedRun(f"rollouts file {path} is damaged (no {', '.join(missing)} column)")
    if set(df["run_id"]) != {Path(path).stem}:
        raise DamagedRun(f"rollouts file {path} is damaged (it holds rows of other runs)")
    return df


def write_manifest(root: Path, suite: str, run_id: str, manifest: dict) -> Path:
    path = manifest_path(root, suite, run_id)
    _atomic(path, lambda p: p.write_text(json.dumps(manifest, indent=2, sort_keys=True, default=str)))
    return path


def _reason(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def read_manifest(root: Path, suite: str, run_id: str) -> dict | None:
    """The run's manifest, None when it has none; :class:`DamagedRun` when it cannot be read."""
    path = manifest_path(root, suite, run_id)
    if not path.exists():
        return None
    try:
        man = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DamagedRun(f"manifest {path} is unreadable ({_reason(exc)})") from None
    if not isinstance(man, dict) or not isinstance(man.get("status"), str):
        raise DamagedRun(f"manifest {path} is unreadable (not a JSON object with a status)")
    return man


def previous_manifest(root: Path, suite: str, run_id: str) -> dict | None:
    """The manifest a run had before it starts again: its own (an interrupted or failed run), else the
    newest readable one :func:`move_aside` kept of it (a damaged run trained again); None if neither."""
    try:
        man = read_manifest(root, suite, run_id)
    except DamagedRun:
        man = None
    if man is not None:
        return man
    for path in sorted((Path(root) / suite / "_damaged").glob(f"{run_id}.*/_manifests-{run_id}.json"), reverse=True):
        try:
            man = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(man, dict):
            return man
    return None


def read_run(path: Path) -> pd.DataFrame:
    """One run's rows; :class:`DamagedRun` unless the file is readable Parquet with a final row."""
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a torn file; all mean the same here
        raise DamagedRun(f"run file {path} is unreadable ({_reason(exc)})") from None
    if "final" not in df.columns or not df["final"].astype(bool).any():
        raise DamagedRun(f"run file {path} is damaged (no final evaluation row)")
    ids = sorted(map(str, set(df["run_id"]))) if "run_id" in df.columns else [Path(path).stem]
    if ids != [Path(path).stem]:
        raise DamagedRun(f"run file {path} is damaged (it holds rows of {', '.join(ids)})")
    return df


def read_samples(path: Path) -> pd.DataFrame:
    """One run's state samples (``kind`` "dataset" | "model", ``obs_0`` ...); :class:`DamagedRun` unless the
    file is readable Parquet with those columns."""
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # as read_run: every pyarrow error of a torn file means the same
        raise DamagedRun(f"samples file {path} is unreadable ({_reason(exc)})") from None
    if "kind" not in df.columns or not any(str(c).startswith("obs_") for c in df.columns):
        raise DamagedRun(f"samples file {path} is damaged (no kind and obs_* columns)")
    return df


def move_aside(root: Path, suite: str, run_id: str) -> Path | None:
    """Move a damaged run's files (Parquet, manifest, samples) to ``<root>/<suite>/_damaged/<run_id>.<time>/``
    so that it can be trained again; returns that folder (None when there was nothing to move)."""
    import time

    files = [p for p in (run_path(root, suite, run_id), manifest_path(root, suite, run_id),
                         samples_path(root, suite, run_id), rollouts_path(root, suite, run_id)) if p.exists()]
    if not files:
        return None
    dest = inside(Path(root), suite, "_damaged", f"{run_id}.{time.strftime('%Y%m%dT%H%M%S')}.{os.getpid()}")
    dest.mkdir(parents=True, exist_ok=True)
    for p in files:
        os.replace(p, dest / f"{p.parent.name}-{p.name}")
    return dest


def read_suite(root: Path, suite: str, warn=None) -> pd.DataFrame:
    """Every readable run of a suite; a damaged run file is left out and ``warn(line)`` is called with
    the reason (default: nothing is said)."""
    frames = []
    for f in sorted((Path(root) / suite / "runs").glob("*.parquet")):
        try:
            frames.append(read_run(f))
        except DamagedRun as exc:
            if warn is not None:
                warn(f"{exc}; left out")
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
