"""Inter-process file locks, so that a dataset, a dynamics model or a run is never built twice at once.

These are ``flock`` locks: the kernel releases one when its holder dies, so a lock whose holder was
killed is free again (taken over by the next process that asks).
"""

from __future__ import annotations

import contextlib
import fcntl
from pathlib import Path


def _lock_file(target: Path) -> Path:
    return Path(str(target) + ".lock")


@contextlib.contextmanager
def file_lock(target: Path):
    """Exclusive lock on ``<target>.lock`` (blocks until free). Works across processes on one host
    and on shared filesystems that support POSIX locks."""
    lock = _lock_file(target)
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@contextlib.contextmanager
def try_lock(target: Path):
    """Exclusive lock on ``<target>.lock`` if it is free: yields True (held until the block ends), or
    False at once when another live process holds it."""
    lock = _lock_file(target)
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def held(target: Path) -> bool:
    """True when a live process holds ``<target>.lock`` (tested by taking it for a moment, so a
    ``try_lock`` at that very moment may see it held; used only for a run whose process is on another
    host, where no pid can be checked)."""
    try:
        fh = open(_lock_file(target), "rb")
    except OSError:
        return False
    with fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:
            return False
        fcntl.flock(fh, fcntl.LOCK_UN)
        return False
