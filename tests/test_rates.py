"""Kept rates never crash and never mislead: ``bench`` with a folder or a read-only cache in place of
its file, a damaged file or entry named as such in a dry run, and rates for a population size that
``bench`` did not measure scaled from the kept ones, saying so."""

import errno
import json
import math

import pytest
from typer.testing import CliRunner

from ocean_bench import estimate
from ocean_bench.cli import app
from ocean_bench.estimate import RATE_KEYS

runner = CliRunner()


def _fake(value: float) -> dict:
    return dict.fromkeys(RATE_KEYS, value)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(estimate, "measured_rates", lambda device, seconds=0.7, population=1: _fake(10.0 * population))
    # bench's portable columns (a child process, there): half the default path's rates
    monkeypatch.setattr(estimate, "measured_rates_on", lambda numerics, device="cpu", seconds=0.7, population=1:
                        _fake(10.0 * population * (1 if numerics == "default" else 0.5)))
    monkeypatch.setattr(estimate, "load_per_core", lambda: 0.1)
    return tmp_path


def _bench_warns(res) -> str:
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output and "SAC update" in res.output  # the table is printed
    warnings = [ln for ln in res.output.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1, res.output
    return " ".join(res.output.split())


def test_bench_with_a_folder_in_place_of_its_rates_file_warns_and_prints_the_table(cache):
    (cache / "rates.json").mkdir()
    out = _bench_warns(runner.invoke(app, ["bench", "--population", "2"]))
    assert f"cannot keep these rates in {cache / 'rates.json'}" in out


def test_bench_on_a_read_only_cache_warns_and_prints_the_table(cache, monkeypatch):
    def read_only(path, write):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(estimate, "write_atomic", read_only)
    out = _bench_warns(runner.invoke(app, ["bench", "--population", "2"]))
    assert "cannot keep these rates" in out and "Read-only file system" in out


@pytest.mark.parametrize("text, needle", [
    ('{"cpu|P=1', "is damaged (not JSON)"),
    ("[1, 2]", "is damaged (a JSON list, not an object)"),
    ("3", "is damaged (a JSON int, not an object)"),
])
def test_a_damaged_rates_file_is_named_in_the_dry_run(cache, text, needle):
    """Before: ignored correctly, but the dry run said "none kept"."""
    (cache / "rates.json").write_text(text)
    rates, line = estimate.rates_for_estimate("cpu", 1)
    assert rates == _fake(10.0) and needle in line and "none kept" not in line, line


@pytest.mark.parametrize("value", [0.0, -5.0, math.nan, "fast"])
def test_a_damaged_entry_is_named_in_the_dry_run(cache, value):
    key = estimate._rates_key("cpu", 1)
    (cache / "rates.json").write_text(json.dumps({key: {"rates": {**_fake(100.0), "sac_steps_per_s": value},
                                                        "measured": "2026-12-24 10:00", "torch_threads": 1,
                                                        "load_per_core": 0.0}}))
    rates, line = estimate.rates_for_estimate("cpu", 1)
    assert rates == _fake(10.0) and "the entry for P = 1" in line and "is damaged" in line, line


def test_rates_for_an_unmeasured_population_are_scaled_from_the_kept_ones(cache, monkeypatch):
    """Before: bench kept P = 1 and 8 only, and the ci suite (P = 3) never used them."""
    estimate.keep_rates("cpu", 1, _fake(100.0), load=0.0)  # 100 seed-steps/s alone
    estimate.keep_rates("cpu", 8, _fake(40.0), load=0.0)  # 40 population steps/s = 320 seed-steps/s

    def no_measuring(*a, **k):
        raise AssertionError("measured though rates are kept")

    monkeypatch.setattr(estimate, "measured_rates", no_measuring)
    rates, line = estimate.rates_for_estimate("cpu", 3)
    want = (5 / 7 * 100 + 2 / 7 * 320) / 3  # seed-steps/s linear in P between 1 and 8, per population step
    assert rates["sac_steps_per_s"] == pytest.approx(want, rel=1e-12)
    assert rates["model_rows_per_s"] == pytest.approx(5 / 7 * 100 + 2 / 7 * 40, rel=1e-12)  # model work as kept
    assert "scaled from those `ocean-bench bench` kept for P = 1 and P = 8" in line
    rates16, line16 = estimate.rates_for_estimate("cpu", 16)  # beyond the largest: its seed-steps/s
    assert rates16["sac_steps_per_s"] == pytest.approx(320 / 16) and "kept for P = 8" in line16
    res = runner.invoke(app, ["run", "suite", "ci", "--dry-run", "--numerics", "default", "--threads", "1"])
    assert res.exit_code == 0, res.output
    assert "P = 3: rates scaled from those `ocean-bench bench` kept" in " ".join(res.output.split())
    # the ci suite's own path is portable: rates kept for the default path do not stand for it
    assert estimate.scaled_rates("cpu", 3, "portable") is None
    for p, r in ((1, 100.0), (8, 40.0)):
        estimate.keep_rates("cpu", p, _fake(r), load=0.0, numerics="portable")
    res = runner.invoke(app, ["run", "suite", "ci", "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "P = 3: rates scaled from those `ocean-bench bench` kept" in " ".join(res.output.split())


def test_the_dry_run_measures_at_the_runs_thread_count_and_says_so_first(tmp_path, monkeypatch):
    """``--threads 1``: the rates are measured (or looked up) at 1 torch thread, not this machine's cores, and
    a dry run that must measure says so before it does."""
    import collections
    import textwrap

    import torch
    from typer.testing import CliRunner

    from ocean_bench import estimate
    from ocean_bench.cli import app

    seen = []

    def fixed(*a, **k):
        seen.append(torch.get_num_threads())
        return collections.defaultdict(lambda: 100.0)

    monkeypatch.setattr(estimate, "measured_rates", fixed)
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path / "cache"))  # no kept rates
    suite = tmp_path / "s.toml"
    suite.write_text(textwrap.dedent("""
        profile = "test"
        seeds = 1
        [[matrix]]
        task = ["hopper-random-v2"]
        algo = ["mopo"]
    """))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        out = CliRunner().invoke(app, ["run", "suite", str(suite), "--dry-run", "--threads", "1"],
                                 env={"COLUMNS": "300"})
    finally:
        torch.set_num_threads(before)
    assert out.exit_code == 0, out.output
    assert seen == [1]
    text = " ".join(out.output.split())
    assert "measuring this machine's update rates at 1 torch threads" in text
    assert text.index("measuring this machine's") < text.index("rates measured now at 1 torch threads")


def test_bench_keeps_both_paths_rates_and_a_portable_dry_run_uses_them(cache):
    """``bench`` measures the default path at this process's threads and the portable path at its one
    thread, and keeps both: the dry run of a portable suite (ci, as the README's) then measures nothing."""
    import torch

    threads = torch.get_num_threads()
    out = runner.invoke(app, ["bench", "--population", "3"], env={"COLUMNS": "300"})  # ci's populations: P = 3
    assert out.exit_code == 0, out.output
    text = " ".join(out.output.split())
    if threads > 1:
        assert f"default path at {threads}, portable path at 1 CPU threads" in text, text
    assert "cpu P=3 portable" in text and "cpu P=3 default" in text
    kept = json.loads((cache / "rates.json").read_text())
    for key, entry in kept.items():
        assert entry["torch_threads"] == (1 if "numerics=portable" in key else threads), key
    assert sorted(k.split("|")[1] + (" portable" if "portable" in k else "") for k in kept) == [
        "P=1", "P=1 portable", "P=3", "P=3 portable"]
    dry = runner.invoke(app, ["run", "suite", "ci", "--dry-run", "--results", str(cache / "res")],
                        env={"COLUMNS": "300"})
    assert dry.exit_code == 0, dry.output
    text = " ".join(dry.output.split())
    assert "measuring" not in text and "rates kept by `ocean-bench bench`" in text and "portable numerics" in text


def test_a_measurement_tells_each_item_it_has_timed():
    """What the dry run's progress bar counts: every item of the first population size, then all but the
    dynamics items (measured once per device) for each further size."""
    ticks = []
    estimate.measured_rates.cache_clear()
    estimate._model_rates.cache_clear()
    with estimate.telling(lambda: ticks.append(1)):
        estimate.measured_rates("cpu", 0.001, 3, 1, population=1)
        assert len(ticks) == estimate.ITEMS_FIRST == len(RATE_KEYS)
        estimate.measured_rates("cpu", 0.001, 3, 1, population=2)
    assert len(ticks) == estimate.ITEMS_FIRST + estimate.ITEMS_MORE
    estimate.measured_rates.cache_clear()
    estimate._model_rates.cache_clear()
