"""A full disk (results or cache) says so in one line, naming the file, and leaves nothing half-written:
each case runs in its own mount namespace on a small tmpfs (root and ``unshare`` needed; skipped
without them)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode != 0,
    reason="needs root and unshare -m to mount a small tmpfs")


def _on_small_disk(disk: Path, size: str, command: list[str], env: dict | None = None):
    """``command`` with a ``size`` tmpfs mounted at ``disk``, seen by it alone."""
    disk.mkdir(parents=True, exist_ok=True)
    script = f"mount -t tmpfs -o size={size} tmpfs {disk} && exec \"$@\""
    return subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", *command], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "COLUMNS": "400", **(env or {})})


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "ocean_bench.cli", *args]


def _one_line(res, needle: str) -> str:
    """The one error line (the last; a line before it may say the data were generated)."""
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in res.stdout + res.stderr, res.stdout + res.stderr
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert errors == lines[-1:] and needle in errors[0], res.stderr
    return errors[0][len("error: "):]


def test_writes_to_a_full_disk_raise_one_line_and_keep_the_old_file(tmp_path):
    """``write_atomic``, ``torch_save_atomic`` (torch's own writer says "unexpected pos") and a store's
    Parquet: one line naming the file; the file there before is whole, and no temporary file is left."""
    disk = tmp_path / "disk"
    script = textwrap.dedent(f"""
        import pathlib, pandas as pd, torch
        from ocean_bench import NoSpace, torch_save_atomic, write_atomic
        from ocean_bench.store import StoreWriteError, write_run
        d = pathlib.Path({str(disk)!r})
        (d / "old.txt").write_text("old")
        big = lambda t: t.write_bytes(b"x" * 2**20)
        for name, write in (("write_atomic", lambda: write_atomic(d / "old.txt", big)),
                            ("torch_save_atomic", lambda: torch_save_atomic({{"w": torch.zeros(2**18)}}, d / "m.pt"))):
            try:
                write()
            except NoSpace as exc:
                print(name, exc)
        try:
            write_run(d, "s", "r", pd.DataFrame({{"x": range(200_000)}}))
        except StoreWriteError as exc:
            print("write_run", exc)
        print("left", sorted(p.name for p in d.rglob("*") if p.is_file()), (d / "old.txt").read_text())
    """)
    res = _on_small_disk(disk, "256k", [sys.executable, "-c", script])
    assert res.returncode == 0, res.stderr
    out = res.stdout.splitlines()
    assert out[0] == f"write_atomic no space left on device writing {disk}/old.txt", out
    assert out[1] == f"torch_save_atomic no space left on device writing {disk}/m.pt", out
    assert out[2] == f"write_run no space left on device writing {disk}/s/runs/r.parquet", out
    assert out[3] == "left ['old.txt'] old", out


def test_a_full_results_disk_is_refused_before_training_in_one_line(tmp_path):
    """The checkpoints' size is known before the first step: a results disk that cannot hold them fails the
    run then, in one line (exit 2), and the manifest keeps that line."""
    disk = tmp_path / "disk"
    res = _on_small_disk(disk, "300k", _cli("run", "single", "--profile", "test", "--results", str(disk / "res")))
    assert res.returncode == 2, res.stdout + res.stderr
    line = _one_line(res, f"no space left on device for the checkpoints in {disk}/res/single/_checkpoints: 1 seed(s)")
    assert "MiB are free; free some, or pass another --results" in line


def test_a_full_cache_disk_fails_the_run_in_one_line_and_leaves_no_part(tmp_path):
    """The dataset cache on a full disk: ``run single`` exits 2 with the file named; ``run suite`` fails the
    run with the same line (exit 1) and its manifest keeps it; no temporary file is left."""
    disk, res_root = tmp_path / "disk", tmp_path / "res"
    env = {"OCEAN_BENCH_CACHE": str(disk)}
    npz = f"{disk}/datasets/builtin-hopper-random-v2-n10000-s0.npz"
    single = _on_small_disk(disk, "200k", _cli("run", "single", "--profile", "test", "--results", str(res_root)), env)
    assert single.returncode == 2, single.stdout + single.stderr
    assert _one_line(single, "no space left on device writing") == f"no space left on device writing {npz}"
    (manifest,) = (res_root / "single" / "_manifests").glob("*.json")
    assert json.loads(manifest.read_text())["error"] == f"no space left on device writing {npz}"

    suite = tmp_path / "full.toml"
    suite.write_text('profile = "test"\nseeds = 1\n[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\n')
    command = _cli("run", "suite", str(suite), "--results", str(res_root), "--threads", "1")
    out = _on_small_disk(disk, "200k", ["sh", "-c", f"{' '.join(command)}; echo rc=$?; find {disk} -type f"], env)
    assert "Traceback" not in out.stdout + out.stderr, out.stdout + out.stderr
    assert f": no space left on device writing {npz}" in out.stdout, out.stdout
    assert "failed hopper-random-mopo-mbpo-s0-" in out.stdout
    assert "rc=1" in out.stdout and "0 finished, 1 failed" in out.stdout, out.stdout
    assert out.stdout.splitlines()[-1] == f"{npz}.lock", out.stdout  # the lock only: no part of the file
    (manifest,) = (res_root / "full" / "_manifests").glob("*.json")
    assert json.loads(manifest.read_text())["error"] == f"no space left on device writing {npz}"
