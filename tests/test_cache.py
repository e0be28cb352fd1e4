"""Cache files are never trusted: every read goes through ``read_cache``; an unreadable file is a one-line
error outside a run (``--rebuild`` builds it again), and inside a run it is moved aside and rebuilt."""

import io
import os
from pathlib import Path

import numpy as np
import pytest
from test_dynamics import SMALL, _linear_dataset
from typer.testing import CliRunner

from ocean_bench import OceanBenchError
from ocean_bench.cli import app
from ocean_bench.data.builtin import builtin_path, load_builtin
from ocean_bench.data.dataset import CacheUnreadable, Dataset
from ocean_bench.dynamics.train import dynamics_cache_key, get_ensemble

runner = CliRunner()


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


GOOD = _npz(observations=np.zeros((4, 11), np.float32))
DAMAGED = {
    "0 bytes": b"",
    "cut in half": GOOD[: len(GOOD) // 2],
    "not a zip": b"not an npz file",
    "fields missing": GOOD,
}


@pytest.fixture
def damaged_cache_file(request):
    path = builtin_path("hopper-random-v2", 333, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(DAMAGED[request.param])
    yield path
    for p in (path, path.with_name(path.name + ".unreadable")):
        p.unlink(missing_ok=True)


@pytest.mark.parametrize("damaged_cache_file", list(DAMAGED), indirect=True)
def test_unreadable_dataset_cache_is_one_line_naming_the_file(damaged_cache_file, tmp_path):
    before = damaged_cache_file.read_bytes()
    with pytest.raises(CacheUnreadable, match="delete it or rerun with --rebuild"):
        load_builtin("hopper-random-v2", 333)
    out = runner.invoke(app, ["data", "info", "hopper-random-v2", "--source", "builtin", "--size", "333"])
    lines = [ln for ln in out.output.splitlines() if ln.strip()]
    assert out.exit_code == 2 and len(lines) == 1 and "Traceback" not in out.output, out.output
    assert lines[0].startswith(f"error: cache file {damaged_cache_file} is unreadable (")
    assert damaged_cache_file.read_bytes() == before  # untouched


@pytest.mark.parametrize("damaged_cache_file", ["cut in half"], indirect=True)
def test_rebuild_moves_the_unreadable_file_aside_and_generates_again(damaged_cache_file):
    before = damaged_cache_file.read_bytes()
    out = runner.invoke(app, ["data", "info", "hopper-random-v2", "--source", "builtin", "--size", "333",
                              "--rebuild"])
    assert out.exit_code == 0, out.output
    assert len(Dataset.load_npz(damaged_cache_file, "hopper-random-v2", "builtin")) == 333
    assert damaged_cache_file.with_name(damaged_cache_file.name + ".unreadable").read_bytes() == before


def _model_path(ds, cfg) -> Path:
    key = dynamics_cache_key(ds.fingerprint, cfg, 0)
    return Path(os.environ["OCEAN_BENCH_CACHE"]) / "dynamics" / f"{ds.task}-{key}.pt"


@pytest.mark.parametrize("damage", ["0 bytes", "cut in half", "not a torch file"])
def test_unreadable_dynamics_model_is_moved_aside_and_trained_again(damage):
    from dataclasses import replace

    cfg = replace(SMALL, max_epochs=2, patience=1 + len(damage))  # a cache entry of its own per case
    ds = _linear_dataset(400)
    _, first = get_ensemble(ds, cfg, 0, 3, 2)
    path = _model_path(ds, cfg)
    data = path.read_bytes()
    path.write_bytes({"0 bytes": b"", "cut in half": data[: len(data) // 2], "not a torch file": b"junk"}[damage])
    _, again = get_ensemble(ds, cfg, 0, 3, 2)
    assert not first["cached"] and not again["cached"]  # trained again, not loaded
    assert again["holdout_mse"] == first["holdout_mse"]  # the same model: training is deterministic
    assert path.with_name(path.name + ".unreadable").exists()
    assert get_ensemble(ds, cfg, 0, 3, 2)[1]["cached"]


def test_a_model_with_non_finite_holdout_error_is_never_cached():
    ds = _linear_dataset(400)
    ds.next_observations[:] = np.nan
    cfg = SMALL.__class__(**{**SMALL.__dict__, "max_epochs": 1})
    with pytest.raises(OceanBenchError, match="non-finite holdout error"):
        get_ensemble(ds, cfg, 0, 3, 2)
    assert not _model_path(ds, cfg).exists()


@pytest.mark.parametrize("damaged_cache_file", ["0 bytes", "cut in half"], indirect=True)
def test_data_list_shows_an_unreadable_cache_file_and_goes_on(damaged_cache_file):
    out = runner.invoke(app, ["data", "list"])
    assert out.exit_code == 0 and "Traceback" not in out.output, out.output
    assert f"cache file {damaged_cache_file} is unreadable" in out.stderr
    assert "unreadable" in out.stdout
