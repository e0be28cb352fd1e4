"""``ocean-bench report``: read one suite from the store, write its tables, aggregates and figures.

Output under ``<out>/<suite>/``: ``tables/<name>.md|.tex``, ``figures/<name>.png|.svg``, ``report.md``
(everything, figures linked) and ``index.html`` (everything, self-contained).
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

from ocean_bench.report import figures as figs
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
    Raises OceanBenchError for an unknown suite, no results, or mixed profiles without ``profile``."""
    res = load_results(root, suite, profile, warn=warn)
    base = Path(out) / suite
    written: list[Path] = []
    tables = [to_grid(t) for t in build_tables(res)]
    aggregates = aggregate_grids(res)
    for g in [*tables, *aggregates]:
        _write(base / "tables" / f"{g.name}.md", markdown(g), written)
        _write(base / "tables" / f"{g.name}.tex", latex(g, f"tab:{suite}-{g.name}"), written)

    with matplotlib.rc_context(RC):
        plots = [figs.figure3(res), figs.learning_curves(res), figs.coverage(res)]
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

    warn = warning(res)
    _write(base / "report.md", _report_md(res.suite, res.description, warn, tables, aggregates, rendered, res.notes),
           written)
    _write(base / "index.html", page(res.suite, res.description, warn, tables, aggregates, rendered, res.notes),
           written)
    _remove_stale(base, written)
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


def _remove_stale(base: Path, written: list[Path]) -> None:
    """Drop tables and figures an earlier report of this suite wrote that this one did not."""
    keep = set(written)
    for sub, exts in (("tables", (".md", ".tex")), ("figures", (".png", ".svg"))):
        for f in sorted((base / sub).glob("*")):
            if f.suffix in exts and f not in keep:
                f.unlink()
