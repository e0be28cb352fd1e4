"""Download D4RL's published "-v2" MuJoCo files with urllib.

The file is written to ``<name>.part`` next to its final place and renamed only once its size equals
the server's Content-Length and its HDF5 layout checks out, so the final name never holds a partial
file. An interrupted download keeps the ``.part`` file; running again resumes it with an HTTP Range
request (a server that ignores Range sends the whole file again, which then replaces the part).
"""

from __future__ import annotations

import os
import re
import shlex
import urllib.error
import urllib.request
from collections.abc import Callable
from http.client import HTTPException
from pathlib import Path
from urllib.parse import urlparse

from ocean_bench import OceanBenchError
from ocean_bench.data.d4rl import check_d4rl_file, d4rl_dir, d4rl_filename, one_line
from ocean_bench.data.tasks import is_maze

BASE_URL = "http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2"
#: where D4RL publishes its maze2d files (d4rl/infos.py)
MAZE_BASE_URL = "http://rail.eecs.berkeley.edu/datasets/offline_rl/maze2d"
CHUNK = 1 << 20
_CONTENT_RANGE = re.compile(r"bytes (\d+)-(\d+)/(\d+)")


def check_base_url(base_url: str, name: str = "base URL") -> None:
    """One-line error naming ``name`` unless ``base_url`` is an http:// or https:// URL with a host."""
    try:
        parsed = urlparse(base_url)
        host = parsed.hostname
        _ = parsed.port  # a port out of range raises ValueError
    except ValueError:
        parsed, host = None, None
    if parsed is None or parsed.scheme not in ("http", "https") or not host:
        raise OceanBenchError(f"{name} must be an http:// or https:// URL with a host (e.g. {BASE_URL}), "
                              f"got {base_url!r}")


def d4rl_url(task: str, base_url: str = BASE_URL) -> str:
    check_base_url(base_url)
    if is_maze(task) and base_url == BASE_URL:
        base_url = MAZE_BASE_URL
    return f"{base_url.rstrip('/')}/{d4rl_filename(task)}"


def _open_url(url: str, start: int, timeout: float):
    headers = {"User-Agent": "ocean-bench", "Accept-Encoding": "identity"}
    if start:
        headers["Range"] = f"bytes={start}-"
    return urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout)


def fetch_d4rl(task: str, base_url: str = BASE_URL, dest_dir: Path | None = None,
               progress: Callable[[int, int], None] | None = None, timeout: float = 60.0) -> Path:
    """Download ``task``'s D4RL file into ``dest_dir`` (default :func:`d4rl_dir`); return its path.
    An existing file is left alone. ``progress(done_bytes, total_bytes)`` is called per chunk."""
    dest = Path(dest_dir) if dest_dir is not None else d4rl_dir()
    dest = dest / d4rl_filename(task)
    if dest.exists():
        return dest
    url = d4rl_url(task, base_url)  # before anything is created
    part = dest.with_name(dest.name + ".part")
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OceanBenchError(f"cannot create {dest.parent}: {one_line(exc)}") from None
    for _attempt in range(2):  # a second attempt only after discarding a part the server rejects
        start = part.stat().st_size if part.exists() else 0
        try:
            resp = _open_url(url, start, timeout)
        except urllib.error.HTTPError as exc:
            if exc.code == 416 and start:
                m = re.fullmatch(r"bytes \*/(\d+)", ((exc.headers or {}).get("Content-Range") or "").strip())
                if m and int(m.group(1)) == start:  # the part is already the whole file
                    total = start
                    break
                part.unlink()  # the part is not a prefix of the file: start over
                continue
            raise OceanBenchError(f"download of {url} failed: HTTP {exc.code} {one_line(exc.reason)}") from None
        except (urllib.error.URLError, OSError, HTTPException) as exc:
            reason = getattr(exc, "reason", exc)
            raise OceanBenchError(
                f"cannot reach {urlparse(url).netloc} to download {dest.name} ({one_line(reason)}); "
                f"no network? Copy the file to {dest} by hand") from None
        with resp:
            total, mode = _plan(resp, start, url)
            done = start if mode == "ab" else 0
            try:
                with open(part, mode) as fh:
                    while True:
                        chunk = resp.read(CHUNK)
                        if not chunk:
                            break
                        fh.write(chunk)
                        done += len(chunk)
                        if progress is not None:
                            progress(done, total)
            except (OSError, HTTPException) as exc:
                raise OceanBenchError(f"download of {url} interrupted at {done} of {total} bytes "
                                      f"({one_line(exc)}); run again to resume from {part}") from None
        break
    else:
        raise OceanBenchError(f"download of {url} failed: the server rejected resuming {part} twice")
    size = part.stat().st_size
    if size > total:
        part.unlink()
        raise OceanBenchError(f"download of {url} is {size} bytes, more than Content-Length {total}; "
                              f"deleted {part}, run again")
    if size < total:
        raise OceanBenchError(f"download of {url} incomplete: {size} of {total} bytes; run again to resume "
                              f"from {part}")
    try:
        check_d4rl_file(part, task)
    except OceanBenchError as exc:
        part.unlink()
        raise OceanBenchError(f"downloaded file is not a valid D4RL file and was deleted: {exc}") from None
    os.replace(part, dest)
    return dest


def _plan(resp, start: int, url: str) -> tuple[int, str]:
    """(total size, file mode) from the response headers: append on 206, rewrite on 200."""
    status = getattr(resp, "status", 200)
    if status == 206:
        m = _CONTENT_RANGE.fullmatch((resp.headers.get("Content-Range") or "").strip())
        if not m or int(m.group(1)) != start:
            raise OceanBenchError(f"download of {url}: bad Content-Range "
                                  f"{resp.headers.get('Content-Range')!r} for a resume at byte {start}")
        return int(m.group(3)), "ab"
    length = resp.headers.get("Content-Length")
    if length is None or not length.strip().isdigit():
        raise OceanBenchError(f"download of {url}: the server sent no Content-Length, so the size cannot be checked")
    return int(length), "wb"


def fetch_minari(dataset_id: str, dest_root: Path | None = None) -> Path:
    """Download Minari dataset ``dataset_id`` with Minari's own client (``minari.download_dataset``) into
    ``dest_root`` (default :func:`~ocean_bench.data.tasks.minari_root`); return its ``data/`` folder. An
    existing dataset is left alone. Offline or without the ``minari`` package: one line that says how to
    get the dataset elsewhere and where to put it."""
    from ocean_bench.data.minari import minari_root_set, read_metadata
    from ocean_bench.data.tasks import get_task, minari_root

    get_task(dataset_id)  # a supported id (published, or already local)
    root = Path(dest_root) if dest_root is not None else minari_root()
    data_dir = root / dataset_id / "data"
    if (data_dir / "metadata.json").exists():
        return data_dir
    elsewhere = (f"on a machine with network run `pip install 'minari[hf]' && minari download {dataset_id}` and "
                 f"copy its folder ~/.minari/datasets/{dataset_id} to {shlex.quote(str(root / dataset_id))}")
    try:
        import minari
    except ImportError:
        raise OceanBenchError(f"fetching {dataset_id} needs the minari package (pip install 'ocean-bench[minari]', "
                              f"which brings 'minari[hf]'); or {elsewhere}") from None
    try:
        with minari_root_set(root):  # minari downloads under its root, read from here
            minari.download_dataset(dataset_id)
    except ImportError as exc:  # Minari without its hf extra: its datasets are downloaded from Hugging Face
        raise OceanBenchError(f"fetching {dataset_id} needs Minari's hf extra ({one_line(exc)[:120]}): pip install "
                              f"'ocean-bench[minari]' (it brings 'minari[hf]'); or {elsewhere}") from None
    except Exception as exc:  # requests, huggingface_hub, OSError, ValueError: all mean "not downloaded"
        raise OceanBenchError(f"cannot download {dataset_id} ({type(exc).__name__}: {one_line(exc)[:200]}); "
                              f"no network? {elsewhere[0].upper()}{elsewhere[1:]}") from None
    read_metadata(data_dir)
    return data_dir
