"""``ocean-bench report``: read one suite from the store, write its tables, aggregates and figures.

Output under ``<out>/<suite>/``: ``tables/<name>.md|.tex``, ``figures/<name>.png|.svg``, ``report.md``
(everything, figures linked) and ``index.html`` (everything, self-contained).
"""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import matplotlib

from ocean_bench import inside
from ocean_bench.report import figures as figs
from ocean_bench.report.fig1 import figure1
from ocean_bench.report.formats import Grid, latex, markdown, to_grid
from ocean_bench.report.html import page
from ocean_bench.report.provenance import describe, warning
from ocean_bench.report.results import load_results
from ocean_bench.report.summary import aggregate_grids, method_aggregates
from ocean_bench.report.tables import build_tables

#: fixed SVG ids and no dates, so the same store gives the same files
RC = {"svg.hashsalt": "ocean-bench", "svg.fonttype": "path", "font.size": 9}


def _write(path: Path, data: str | bytes, written: list[Path]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data)
    written.append(path)


def _render(plot: figs.Plot) -> tuple[bytes, bytes]:
    png, svg = io.BytesIO(), io.BytesIO()
    plot.figure.savefig(png, format="png", dpi=110, metadata={"Software": None})
    plot.figure.savefig(svg, format="svg", metadata={"Date": None})
    return png.getvalue(), svg.getvalue()


def write_report(root: Path, suite: str, out: Path, profile: str | None = None, warn=None) -> list[Path]:
    """Render suite ``suite`` of results root ``root`` into ``out/<suite>/``; returns the files written.
    Raises OceanBenchError for an unknown suite, no results, or mixed profiles without ``profile``.
    The report is written into a folder beside ``out/<suite>/`` and moved into its place when whole: a
    failing report leaves no partial folder, and an earlier report of the suite stays as it was."""
    from ocean_bench.suites import resolve_suite

    res = load_results(root, suite, profile, warn=warn)
    suite = resolve_suite(suite)[0]
    base = inside(Path(out), suite)
    tmp = inside(Path(out), f".{suite}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        written = _write_all(res, tmp, warn)
        _replace_folder(tmp, base)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [base / p.relative_to(tmp) for p in written]


def _replace_folder(new: Path, dest: Path) -> None:
    """Put folder ``new`` at ``dest``; a folder already there is moved aside first and removed after (two
    renames: should the process die between them, the old report is left at ``.<name>.old<pid>``)."""
    old = dest.with_name(f".{dest.name}.old{os.getpid()}")
    if dest.exists():
        os.replace(dest, old)
    try:
        os.replace(new, dest)
    except BaseException:
        if old.exists():
            os.replace(old, dest)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _write_all(res, base: Path, warn) -> list[Path]:
    """Every file of the report of ``res`` into the new folder ``base``; the files written."""
    written: list[Path] = []
    tables = [to_grid(t) for t in build_tables(res)]
    with matplotlib.rc_context(RC):
        fig1_plot, fig1_grid = figure1(res, warn)  # the maze's Figure 1, when the suite has its rollouts
    if fig1_grid is not None:
        tables.insert(0, fig1_grid)
    aggregates = aggregate_grids(res)
    for g in [*tables, *aggregates]:
        _write(base / "tables" / f"{g.name}.md", markdown(g), written)
        _write(base / "tables" / f"{g.name}.tex", latex(g, f"tab:{res.suite}-{g.name}"), written)

    with matplotlib.rc_context(RC):
        plots = [fig1_plot, figs.figure3(res), figs.learning_curves(res), figs.coverage(res, warn)]
        plots.append(figs.aggregate_plot(method_aggregates(res), (
            "IQM and mean of the final normalized scores per method: black tick = point estimate, bar = 95% "
            "stratified bootstrap interval (numbers and method in the Aggregate scores table). " + describe(res))))
        rendered = []
        for p in plots:
            if p is None:
                continue
            png, svg = _render(p)
            _write(base / "figures" / f"{p.name}.png", png, written)
            _write(base / "figures" / f"{p.name}.svg", svg, written)
            rendered.append((p.name, p.title, png, p.caption))

    caveat = warning(res)
    _write(base / "report.md", _report_md(res.suite, res.description, caveat, tables, aggregates, rendered,
                                          res.notes), written)
    _write(base / "index.html", page(res.suite, res.description, caveat, tables, aggregates, rendered, res.notes),
           written)
    return written


def _report_md(suite: str, description: str, warn: str, tables: list[Grid], aggregates: list[Grid],
               rendered: list[tuple[str, str, bytes, str]], notes: list[str]) -> str:
    parts = [f"# ocean-bench report: suite `{suite}`", ""]
    if description:
        parts += [description, ""]
    if warn:
        parts += [f"> **{warn}**", ""]
    parts += ["## Tables", ""] + [markdown(g) for g in tables]
    parts += ["## Aggregates", ""] + [markdown(g) for g in aggregates]
    parts += ["## Figures", ""]
    for name, title, _, caption in rendered:
        parts += [f"![{title}](figures/{name}.png)", "", f"*{title}.* {caption}", ""]
    if notes:
        parts += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(parts)
