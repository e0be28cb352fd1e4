"""The in-memory transition dataset every source (built-in, D4RL, Minari) produces."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ocean_bench import OceanBenchError, write_atomic
from ocean_bench.data.summary import episode_returns

FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def cache_dir() -> Path:
    """``$OCEAN_BENCH_CACHE``, else ``$XDG_CACHE_HOME/ocean-bench``, else ``~/.cache/ocean-bench``."""
    if os.environ.get("OCEAN_BENCH_CACHE"):
        return Path(os.environ["OCEAN_BENCH_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ocean-bench"


class CacheUnreadable(OceanBenchError):
    """A cache file (a dataset, a dynamics model) that cannot be read; one line naming it."""


def read_cache(path: Path, load, rebuild: bool = False):
    """``load(path)`` of a cache file, the one way every cache file is read. Any read error (torn, 0 bytes,
    foreign, another shape) raises :class:`CacheUnreadable` naming the file, or with ``rebuild`` moves the
    file to ``<name>.unreadable`` (kept, not deleted), says so on stderr and returns None: the caller,
    which holds the file's lock, then builds it again."""
    import sys

    try:
        return load(path)
    except Exception as exc:  # numpy, zipfile, pickle and torch raise many types; all mean "unreadable"
        text = str(exc).strip().splitlines()
        reason = f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
        if not rebuild:
            raise CacheUnreadable(f"cache file {path} is unreadable ({reason}); delete it or rerun with "
                                  f"--rebuild") from None
    aside = path.with_name(path.name + ".unreadable")
    os.replace(path, aside)
    print(f"warning: cache file {path} is unreadable ({reason}); moved to {aside.name}, building it again",
          file=sys.stderr)
    return None


#: actions may exceed every task's bounds [-1, 1] by this much (float rounding of stored data)
ACTION_SLACK = 1e-3


def action_bounds_problem(actions: np.ndarray) -> str | None:
    """What is wrong with ``actions`` (N, act_dim) for the tasks' action space [-1, 1], or None. Every
    reader (D4RL, Minari) and every run refuses the same data by this one rule."""
    if not actions.size:
        return None
    lo, hi = float(np.min(actions)), float(np.max(actions))
    if lo < -1 - ACTION_SLACK or hi > 1 + ACTION_SLACK:
        return f"actions lie in [{lo:.4g}, {hi:.4g}], outside the tasks' bounds [-1, 1]"
    return None


@dataclass
class Dataset:
    """D4RL-style transitions. Shapes: observations/next_observations (N, obs_dim), actions
    (N, act_dim), rewards/terminals/timeouts (N,). ``timeouts[i]`` marks the last step of an
    episode cut by the time limit; ``terminals[i]`` a true environment termination."""

    task: str
    source: str
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.observations)
        for name in FIELDS:
            if len(getattr(self, name)) != n:
                raise ValueError(f"dataset {self.task}: field {name} has {len(getattr(self, name))} rows, "
                                 f"observations has {n}")

    def __len__(self) -> int:
        return len(self.observations)

    def check_trainable(self, min_transitions: int) -> None:
        """One-line error unless a run can train on these data: at least ``min_transitions`` rows, float
        and finite observations, actions, rewards and next observations, actions within [-1, 1]."""
        where = f"dataset {self.task} ({self.source})"
        if len(self) < min_transitions:
            raise OceanBenchError(f"{where} has {len(self)} transitions; a run needs at least {min_transitions}")
        for name in ("observations", "actions", "rewards", "next_observations"):
            arr = getattr(self, name)
            if arr.dtype.kind != "f":
                raise OceanBenchError(f"{where}: {name} has dtype {arr.dtype}, expected a float array")
            if not np.isfinite(arr).all():
                raise OceanBenchError(f"{where}: {name} has NaN/inf values")
        problem = action_bounds_problem(self.actions)
        if problem:
            raise OceanBenchError(f"{where}: {problem}")

    @property
    def fingerprint(self) -> str:
        """sha256 (first 16 hex digits) over all fields' bytes, in a fixed order."""
        h = hashlib.sha256()
        for name in FIELDS:
            arr = np.ascontiguousarray(getattr(self, name))
            h.update(name.encode())
            h.update(str(arr.dtype).encode())
            h.update(str(arr.shape).encode())
            h.update(arr.tobytes())
        return h.hexdigest()[:16]

    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of every episode (:func:`ocean_bench.data.summary.episode_returns`)."""
        return episode_returns(self.rewards, self.terminals, self.timeouts)

    def save_npz(self, path: Path, extra: dict[str, str] | None = None) -> None:
        """Write the fields and their fingerprint (and ``extra`` strings) atomically (temp file, then rename)."""
        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                strings = {k: np.array(v) for k, v in (extra or {}).items()}
                np.savez(fh, fingerprint=np.array(self.fingerprint), **strings,
                         **{name: getattr(self, name) for name in FIELDS})

        write_atomic(path, write)

    @classmethod
    def load_npz(cls, path: Path, task: str, source: str) -> Dataset:
        """Read a :meth:`save_npz` file; ValueError when its data no longer match the stored fingerprint."""
        with np.load(path, allow_pickle=False) as z:
            ds = cls(task=task, source=source, **{name: z[name] for name in FIELDS})
            stored = str(z["fingerprint"]) if "fingerprint" in z.files else None
        if stored is not None and ds.fingerprint != stored:
            raise ValueError(f"its data have fingerprint {ds.fingerprint}, not the {stored} it was saved with")
        return ds
