"""A small suite trained once through the CLI, for tests that damage, resume or inspect its runs."""

from __future__ import annotations

import textwrap
from pathlib import Path

from typer.testing import CliRunner

from ocean_bench.cli import app
from ocean_bench.suites import load_suite


def train_mopo_suite(folder: Path, name: str, seeds: int) -> tuple[Path, Path, list]:
    """``seeds`` test-profile MOPO (mbpo) runs on built-in hopper-random-v2, trained by ``run suite`` at
    one torch thread into ``folder/res``: (suite file, results root, specs)."""
    suite = folder / f"{name}.toml"
    suite.write_text(textwrap.dedent(f"""
        profile = "test"
        seeds = {seeds}
        [[matrix]]
        task = "hopper-random-v2"
        algo = "mopo"
        rollout = "mbpo"
    """))
    res = folder / "res"
    out = CliRunner().invoke(app, ["run", "suite", str(suite), "--results", str(res), "--threads", "1"])
    assert out.exit_code == 0, out.output
    return suite, res, load_suite(str(suite)).specs
