"""Tables as text: a table becomes a grid of (text, bold, missing) entries, and a grid becomes
Markdown, LaTeX (booktabs) or an HTML ``<table>``.

Our cell: ``53.1 (4.2)`` = mean (std) over seeds; ``53.1 (4.2) [3/8 seeds]`` when seeds are
missing; ``— (0/8)`` when none is in; ``53.1 [1 seed]`` for a single seed (no std).
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field

from ocean_bench.report.paper import PaperScore
from ocean_bench.report.tables import ROLLOUT_HEADERS, Cell, Table, rollout_texts

MISSING = "—"


@dataclass
class Entry:
    text: str
    bold: bool = False
    missing: bool = False


@dataclass
class Grid:
    """``header``: column titles; ``rows``: entries, the first being the row label; a rule is drawn
    above the rows whose index is in ``rules``."""

    name: str
    title: str
    header: list[str]
    rows: list[list[Entry]]
    caption: str
    rules: set[int] = field(default_factory=set)
    groups: set[int] = field(default_factory=set)  # column indices that start a method's group
    notes: list[str] = field(default_factory=list)  # printed under the table, after the caption


def ours_text(c: Cell) -> str:
    if not c.in_suite:
        return "not in suite"
    if c.mean is None:
        if c.tasks_total:
            return f"{MISSING} (0/{c.tasks_total} tasks)"
        return f"{MISSING} ({c.n}/{c.expected})"
    text = f"{c.mean:.1f}" + (f" ({c.std:.1f})" if c.std is not None else "")
    notes = []
    if c.tasks is not None and c.tasks < c.tasks_total:
        notes.append(f"{c.tasks}/{c.tasks_total} tasks")
    if c.n < c.expected:
        notes.append(f"{c.n}/{c.expected} seeds")
    elif c.std is None and c.n == 1:
        notes.append("1 seed")
    return text + (f" [{', '.join(notes)}]" if notes else "")


def _num(x: float) -> str:
    """The paper's numbers as printed there: one decimal, two where it gave two (80.35)."""
    return f"{x:.1f}" if round(x, 1) == round(x, 2) else f"{x:.2f}"


def paper_text(p: PaperScore | None) -> str:
    if p is None:
        return MISSING
    return _num(p.mean) + (f" ({_num(p.std)})" if p.std is not None else "")


def diff_text(c: Cell) -> str:
    d = c.diff
    return MISSING if d is None else f"{d:+.1f}"


def to_grid(t: Table) -> Grid:
    """Per ours column: the column, then "paper" (if ``t.paper`` and the paper has a number in that
    column; "paper (quoted)" for the columns in ``t.quoted``), "Δ" (also unless every cell of the
    column with runs is on other data than D4RL's), and with ``t.rollout`` its rollout statistics
    (where any cell has them); quoted columns: the paper's numbers."""
    header, groups = [t.row_header], set()
    first = t.rows[0].cells if t.rows else []
    column = [[r.cells[j] for r in t.rows] for j in range(len(first))]
    with_paper = [t.paper and c.ours and any(x.paper is not None for x in column[j]) for j, c in enumerate(first)]
    with_diff = [show and (not any(x.sources for x in column[j]) or any(x.comparable for x in column[j]))
                 for j, show in enumerate(with_paper)]
    with_rollout = [t.rollout and c.ours and any(x.rollout is not None for x in column[j])
                    for j, c in enumerate(first)]
    for j, label in enumerate(t.columns):
        groups.add(len(header))
        paper = "paper (quoted)" if label in t.quoted else "paper"
        header += ([label] + ([paper] if with_paper[j] else []) + (["Δ"] if with_diff[j] else [])
                   + (list(ROLLOUT_HEADERS) if with_rollout[j] else []))
    rows, rules = [], set()
    for i, row in enumerate(t.rows):
        if row.average:
            rules.add(i)
        entries = [Entry(row.label)]
        for j, c in enumerate(row.cells):
            if c.ours:
                entries.append(Entry(ours_text(c), bold=c.bold, missing=c.mean is None))
                if with_paper[j]:
                    entries.append(Entry(paper_text(c.paper), bold=c.paper_bold, missing=c.paper is None))
                if with_diff[j]:
                    entries.append(Entry(diff_text(c), missing=c.diff is None))
                if with_rollout[j]:
                    entries += [Entry(x, missing=c.rollout is None) for x in rollout_texts(c.rollout)]
            else:
                entries.append(Entry(paper_text(c.paper), bold=c.paper_bold, missing=c.paper is None))
        rows.append(entries)
    return Grid(name=t.name, title=t.title, header=header, rows=rows, caption=t.caption, rules=rules,
                groups=groups if any(with_paper) or any(with_rollout) else set(), notes=list(t.notes))


def markdown(g: Grid) -> str:
    def cell(e: Entry) -> str:
        text = e.text.replace("|", "\\|")
        return f"**{text}**" if e.bold else text

    lines = [f"### {g.title}", "", "| " + " | ".join(g.header) + " |",
             "|" + "|".join([":---"] + ["---:"] * (len(g.header) - 1)) + "|"]
    lines += ["| " + " | ".join(cell(e) for e in row) + " |" for row in g.rows]
    return "\n".join(lines + ["", f"*{g.title}.* {g.caption}", ""] + [f"*Paper note.* {n}\n" for n in g.notes])


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
        "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "—": "---", "–": "--",
        "Δ": r"$\Delta$", "·": r"$\cdot$", "≥": r"$\geq$", "±": r"$\pm$", "σ": r"$\sigma$"}


def tex_escape(text: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in text)


def latex(g: Grid, label: str) -> str:
    def cell(e: Entry) -> str:
        text = tex_escape(e.text)
        return rf"\textbf{{{text}}}" if e.bold else text

    lines = [r"% requires \usepackage{booktabs}", r"\begin{table}[t]", r"\centering", r"\small",
             r"\resizebox{\linewidth}{!}{%",
             r"\begin{tabular}{l" + "r" * (len(g.header) - 1) + "}", r"\toprule",
             " & ".join(tex_escape(h) for h in g.header) + r" \\", r"\midrule"]
    for i, row in enumerate(g.rows):
        if i in g.rules:
            lines.append(r"\midrule")
        lines.append(" & ".join(cell(e) for e in row) + r" \\")
    notes = "".join(rf" \textit{{Paper note.}} {tex_escape(n)}" for n in g.notes)
    lines += [r"\bottomrule", r"\end{tabular}}", rf"\caption{{\textbf{{{tex_escape(g.title)}.}} "
              rf"{tex_escape(g.caption)}{notes}}}", rf"\label{{{label}}}", r"\end{table}", ""]
    return "\n".join(lines)


def html_table(g: Grid) -> str:
    def cell(e: Entry, j: int, tag: str = "td") -> str:
        classes = [c for c, on in (("missing", e.missing), ("grp", j in g.groups)) if on]
        cls = f' class="{" ".join(classes)}"' if classes else ""
        text = html.escape(e.text)
        return f"<{tag}{cls}>{'<b>' + text + '</b>' if e.bold else text}</{tag}>"

    out = [f'<table id="{html.escape(g.name)}">', "<thead><tr>" +
           "".join(cell(Entry(h), j, "th") for j, h in enumerate(g.header)) + "</tr></thead>", "<tbody>"]
    for i, row in enumerate(g.rows):
        cls = ' class="rule"' if i in g.rules else ""
        out.append(f"<tr{cls}>" + cell(row[0], 0, "th") + "".join(cell(e, j) for j, e in enumerate(row[1:], 1))
                   + "</tr>")
    out += ["</tbody>", "</table>",
            f'<p class="caption"><b>{html.escape(g.title)}.</b> {html.escape(g.caption)}</p>']
    out += [f'<p class="caption"><i>Paper note.</i> {html.escape(n)}</p>' for n in g.notes]
    return "\n".join(out)
