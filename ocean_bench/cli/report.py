"""``ocean-bench report``: the paper's tables and figures from a store."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from ocean_bench import OceanBenchError
from ocean_bench.cli.common import app, console, fail, warn


@app.command("report")
def report(
    suite: str = typer.Argument(..., help="Suite name (suites/<name>.toml) or a path to a suite file; its results "
                                          "are <results>/<name>/."),
    results: Path = typer.Option(Path("results"), help="Results root."),
    out: Path = typer.Option(Path("reports"), help="Reports root; files go to <out>/<suite>/."),
    profile: str = typer.Option(None, help="Report only runs of this profile (needed when the store mixes them)."),
) -> None:
    """Tables (Markdown, LaTeX), figures (PNG, SVG) and one HTML page from the store, next to the paper's numbers."""
    from ocean_bench.report import write_report

    try:
        files = write_report(results, suite, out, profile=profile, warn=warn)
    except OceanBenchError as exc:
        fail(exc)
    except OSError as exc:
        fail(OceanBenchError(f"cannot write the report to {out} ({exc.strerror}: {exc.filename})"))
    for f in files:
        console.print(escape(str(f)), highlight=False, soft_wrap=True)

