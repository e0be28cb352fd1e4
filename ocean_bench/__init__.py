"""ocean-bench: a reproducibility harness for OCEAN on model-based offline RL.

The root holds what every module may use and imports nothing of the package: the error the CLI
prints as one line, paths checked to stay inside their folder, and atomic file writes."""

from __future__ import annotations

import errno
import os
from pathlib import Path

__version__ = "0.1.0"


class OceanBenchError(Exception):
    """An error caused by user input or data; the CLI prints it as one line and exits 2."""


def inside(folder: Path, *parts: str) -> Path:
    """``folder / parts...``, checked to lie under ``folder``: a name built from an id
    (``mujoco/../../x-v0``) or a suite that climbs out, or an absolute one, raises
    :class:`OceanBenchError`. The rule for links: a folder on the way may be a link the user made (a
    store or cache moved to another disk, its ``_manifests`` on another): it is followed; the last part,
    the file or folder the id names, may not be a link that points outside the folder it is in."""
    folder = Path(folder)
    rel = os.path.normpath(os.path.join(*parts)) if parts else "."
    if os.path.isabs(rel) or rel == "." or rel == os.pardir or rel.startswith(os.pardir + os.sep):
        raise OceanBenchError(f"{folder.joinpath(*parts)}: a path built from {'/'.join(parts)!r} must lie inside "
                              f"{folder}")
    path = folder / rel
    if path.is_symlink() and not path.resolve().is_relative_to(path.parent.resolve()):
        raise OceanBenchError(f"{path}: a link to {path.resolve()}, outside {path.parent}; a store's and a cache's "
                              "files are not links out of their folders (the folders may be)")
    return path


class NoSpace(OceanBenchError):
    """A file could not be written because its disk (or the user's quota on it) is full."""


#: the errnos of a full disk and of a full quota
FULL = (errno.ENOSPC, errno.EDQUOT)


def write_atomic(path: Path, write) -> None:
    """``write(tmp)`` to ``.<name>.tmp<pid>`` beside ``path`` (one per process: concurrent writers never
    share one), then rename it onto ``path``: a reader sees the old file or the whole new one, never a
    part. The temporary file is removed if writing fails; a full disk raises :class:`NoSpace`, one line
    naming ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        if exc.errno in FULL:
            raise NoSpace(f"no space left on device writing {path}") from None
        raise
    finally:
        tmp.unlink(missing_ok=True)


def torch_save_atomic(obj, path: Path) -> None:
    """``torch.save(obj)`` to ``path`` atomically (:func:`write_atomic`). Serialized in memory first:
    torch's own file writer reports a full disk as "unexpected pos", a plain write as ENOSPC."""
    import io

    import torch  # here: the package's root must not make every import pay for torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    write_atomic(path, lambda tmp: tmp.write_bytes(buf.getbuffer()))
