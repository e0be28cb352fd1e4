"""One form of a suite name everywhere: every command that names a suite takes a name from suites/ and a
path to a .toml file, and reads the same store (``ocean_bench/suites.py::resolve_suite``)."""

import pandas as pd
import pytest
from report_fixtures import write_synthetic_run
from typer.testing import CliRunner

from ocean_bench import OceanBenchError
from ocean_bench.cli import app
from ocean_bench.store import write_run
from ocean_bench.suites import load_suite

runner = CliRunner()
ONE = 'profile = "test"\nseeds = 1\n[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\nrollout = "mbpo"\n'


@pytest.fixture
def here(tmp_path, monkeypatch):
    """A folder with a custom suite ``one.toml``, a ``suites/`` folder holding a copy named ``two``, and a
    store holding the one run of each (a run file without its manifest: status counts it as damaged,
    which is enough to tell that the store was found)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "one.toml").write_text(ONE)
    (tmp_path / "suites").mkdir()
    (tmp_path / "suites" / "two.toml").write_text(ONE)
    for name in ("one", "two"):
        (sp,) = load_suite(name + ".toml" if name == "one" else name).specs
        rid = write_synthetic_run(tmp_path / "res", name, "hopper-random-v2", "mopo", "mbpo", 0, [1.0, 2.0],
                                  profile="test")
        f = tmp_path / "res" / name / "runs" / f"{rid}.parquet"
        df = pd.read_parquet(f)
        f.unlink()
        write_run(tmp_path / "res", name, sp.run_id, df.assign(run_id=sp.run_id, config_hash=sp.config_hash))
    return tmp_path


def test_resolve_suite_reads_a_name_and_a_path_alike(here):
    from ocean_bench.suites import resolve_suite

    assert resolve_suite("one.toml")[0] == "one" and resolve_suite(str(here / "one.toml"))[0] == "one"
    assert resolve_suite("two") == ("two", here / "suites" / "two.toml")
    assert resolve_suite("suites/two.toml")[0] == "two"
    assert resolve_suite("no-such-suite") == ("no-such-suite", None)  # a store may outlive its file
    for bad in ("../x", "a/b", ".hidden"):
        with pytest.raises(OceanBenchError, match="is not allowed"):
            resolve_suite(bad)
    with pytest.raises(OceanBenchError, match="does not exist"):
        resolve_suite("absent.toml")


@pytest.mark.parametrize("form", ["one.toml", "two", "suites/two.toml"])
def test_status_and_report_take_both_forms_and_read_the_same_store(here, form):
    """Before: ``report one.toml`` (and ``report suites/smoke.toml``) said "no results ... run first"."""
    name = "one" if form.startswith("one") else "two"
    res = runner.invoke(app, ["status", form, "--results", "res"])
    assert res.exit_code == 0 and "1 damaged, 0 missing" in res.output, res.output
    res = runner.invoke(app, ["report", form, "--results", "res", "--out", "rep"])
    assert res.exit_code == 0, res.output
    assert (here / "rep" / name / "index.html").exists() or any((here / "rep" / name).iterdir())
    assert not (here / "rep" / "one.toml").exists() and not (here / "rep" / "suites").exists()


def test_a_results_folder_named_like_a_suite_does_not_hide_it(here):
    """Before: with a folder ``two`` in the current folder, ``status two`` failed with "Is a directory"."""
    (here / "two").mkdir()
    res = runner.invoke(app, ["status", "two", "--results", "res"])
    assert res.exit_code == 0 and "1 damaged, 0 missing" in res.output, res.output
