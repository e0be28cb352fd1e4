"""ocean-bench: a reproducibility harness for OCEAN on model-based offline RL.

The root holds what every module may use and imports nothing of the package: the error the CLI
prints as one line, paths checked to stay inside their folder, and atomic file writes."""

from __future__ import annotations

import os
from pathlib import Path

__version__ = "0.1.0"


class OceanBenchError(Exception):
    """An error caused by user input or data; the CLI prints it as one line and exits 2."""


def inside(folder: Path, *parts: str) -> Path:
    """``folder / parts...``, checked to lie under ``folder`` once both are resolved: a name built
    from an id (``mujoco/../../x-v0``) or a suite that climbs out raises :class:`OceanBenchError`."""
    folder = Path(folder)
    path = folder.joinpath(*parts)
    if not path.resolve().is_relative_to(folder.resolve()) or path.resolve() == folder.resolve():
        raise OceanBenchError(f"{path}: a path built from {'/'.join(parts)!r} must lie inside {folder}")
    return path


def write_atomic(path: Path, write) -> None:
    """``write(tmp)`` to ``.<name>.tmp<pid>`` beside ``path`` (one per process: concurrent writers never
    share one), then rename it onto ``path``: a reader sees the old file or the whole new one, never a
    part. The temporary file is removed if writing fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def torch_save_atomic(obj, path: Path) -> None:
    """``torch.save(obj)`` to ``path`` atomically (:func:`write_atomic`)."""
    import torch  # here: the package's root must not make every import pay for torch

    write_atomic(path, lambda tmp: torch.save(obj, tmp))
