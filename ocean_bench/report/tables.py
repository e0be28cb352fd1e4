"""The tables a suite renders, as data (rendering lives in ``formats.py``).

Which tables follow from the suite's cells (expected by its suite file or present in the store):

- Table 1: MOPO and MOPO+OCEAN (paper defaults) on the paper's tasks, plus the paper's quoted
  CQL / TD3+BC / IQL numbers; Table 2: COMBO / RAMBO with and without OCEAN. Score: final row.
- Table 3 / Table 4: +OCEAN runs of one task over several u_T / delta values (the other OCEAN
  parameters at their defaults). Score: mean of each run's last 10 evaluations (its ``tail`` rows).
- "Other cells": every cell no table above shows, as task x method. Score: final row.

Each of our cells is mean (std) over seeds, with the paper's number and the difference where the
paper has that cell and our data are D4RL's (the paper's). A missing cell shows how many seeds are
in, never a number. Tables 3-4 show each cell's rollout statistics beside it (``RolloutStats``).
Under a table: the paper's duplicated cells among those it shows (``paper.duplicated_cells``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ocean_bench.report.paper import (
    ABLATION_TASK,
    ALGO_LABELS,
    PAPER_TASKS,
    QUOTED,
    PaperScore,
    duplicate_notes,
    paper_grid_values,
    paper_score,
    short_task,
    task_order,
)
from ocean_bench.report.provenance import describe
from ocean_bench.report.results import DEFAULTS, LAST_N, CellKey, RolloutStats, SuiteResults
from ocean_bench.report.stats import average_std, mean_std

ROLLOUT_ORDER = ("mbpo", "ocean", "noise", "truncation", "none")
ALGO_ORDER = ("mopo", "combo", "rambo", "cql", "td3bc", "iql")
RULES = {"final": "final score = the final evaluation row of each run",
         "last": f"score = mean of each run's last {LAST_N} evaluations (under the paper profile every "
                 "1000 steps in the last 10k, of 10 episodes each, as OfflineRL-Kit evaluates)"}


@dataclass
class Cell:
    """One table cell. Ours: ``mean``/``std`` over ``n`` of ``expected`` seeds (mean None: missing);
    ``tasks``/``tasks_total`` only on Average rows; ``sources``: data sources of its runs;
    ``rollout``: its rollout statistics. Quoted columns have only ``paper``."""

    mean: float | None = None
    std: float | None = None
    n: int = 0
    expected: int = 0
    paper: PaperScore | None = None
    ours: bool = True
    bold: bool = False
    paper_bold: bool = False
    tasks: int | None = None
    tasks_total: int | None = None
    in_suite: bool = True
    sources: tuple[str, ...] = ()
    rollout: RolloutStats | None = None

    @property
    def comparable(self) -> bool:
        """Our runs are on D4RL's data, the paper's: only then is a difference from the paper meaningful."""
        return self.sources == ("d4rl",)

    @property
    def diff(self) -> float | None:
        if self.mean is None or self.paper is None or (self.tasks is not None and self.tasks < self.tasks_total):
            return None  # a partial Average is not comparable to the paper's
        if not self.comparable:
            return None  # other data than the paper's: the difference would compare different datasets
        return self.mean - self.paper.mean


@dataclass
class Row:
    label: str
    cells: list[Cell]
    average: bool = False


@dataclass
class Table:
    """``columns``: one label per cell of each row; ``paper``: whether to print paper/diff columns;
    ``rollout``: whether to print each column's rollout statistics; ``notes``: printed under it;
    ``quoted``: our columns whose paper numbers the paper quotes from elsewhere (Table 1's baselines)."""

    name: str
    title: str
    row_header: str
    columns: list[str]
    rows: list[Row]
    caption: str
    paper: bool = True
    keys: list[CellKey] = field(default_factory=list)
    rollout: bool = False
    notes: list[str] = field(default_factory=list)
    quoted: tuple[str, ...] = ()


def _key(task: str, algo: str, rollout: str, **params: str) -> CellKey:
    return CellKey(task, algo, rollout, *({**DEFAULTS, **params}[p] for p in DEFAULTS))


def _cell(res: SuiteResults, key: CellKey, rule: str, paper: PaperScore | None) -> Cell:
    scores = res.scores(key, rule)
    m, s = mean_std(scores)
    return Cell(mean=m, std=s, n=len(scores), expected=res.n_expected(key), paper=paper, sources=res.sources(key),
                rollout=res.rollout(key))


def _average(res: SuiteResults, keys: list[CellKey], rule: str, paper: PaperScore | None) -> Cell:
    """The Average row as the paper computes it: mean over the T tasks of the per-task means, and
    std = sqrt(sum_t sigma_t^2) / T (``stats.average_std``) of the per-task stds over seeds (ddof 0),
    not the std of per-seed task averages. The std is printed only when every task has >= 2 seeds;
    ``n`` is the fewest seeds of a task. Cells normalized against different references (D4RL's
    constants, a Minari dataset's own) are not averaged: the Average is then left empty (see
    :func:`mixed_average_note`)."""
    present = [k for k in keys if res.seeds_of(k)]
    refs = {ref.split(" [")[0] for k in present for ref in res.references(k)}
    if not present or len(refs) > 1:  # cells normalized against different references are left apart
        return Cell(n=0, expected=max(res.n_expected(k) for k in keys), paper=paper, tasks=0, tasks_total=len(keys))
    per_task = [mean_std(res.scores(k, rule)) for k in present]
    std = None
    if len(present) == len(keys) and all(s is not None for _, s in per_task):
        std = average_std([s for _, s in per_task])
    return Cell(mean=float(np.mean([m for m, _ in per_task])), std=std, n=min(len(res.seeds_of(k)) for k in present),
                expected=max(res.n_expected(k) for k in keys), paper=paper, tasks=len(present),
                tasks_total=len(keys), sources=tuple(sorted(set().union(*(res.sources(k) for k in present)))))


def mixed_average_note(res: SuiteResults, tasks: list[str], methods: list[tuple]) -> str:
    """A caption sentence naming the Average cells left empty because their tasks use different references."""
    mixed = []
    for m in methods:
        keys = [CellKey(t, *m) for t in tasks]
        if len({ref.split(" [")[0] for k in keys for ref in res.references(k)}) > 1:
            mixed.append(CellKey("", *m).method())
    if not mixed:
        return ""
    return (f" Average of {', '.join(mixed)}: not computed, its tasks are normalized against different references "
            f"(see below).")


def _bold(values: list[tuple[Cell, float | None]], attr: str) -> None:
    """Set ``attr`` on the cells whose value, rounded to one decimal as printed, is the largest."""
    shown = [(c, round(v, 1)) for c, v in values if v is not None]
    if not shown:
        return
    best = max(v for _, v in shown)
    for c, v in shown:
        if v == best:
            setattr(c, attr, True)


def _bold_rows(rows: list[Row]) -> None:
    """Best of our cells per row, and best of the paper's numbers per row (as the paper bolds)."""
    for row in rows:
        _bold([(c, c.mean) for c in row.cells if c.ours and c.tasks == c.tasks_total], "bold")
        _bold([(c, c.paper.mean if c.paper else None) for c in row.cells], "paper_bold")


def _method_table(res: SuiteResults, name: str, title: str, tasks: list[str], methods: list[tuple[str, str, str]],
                  quoted: dict[str, str], what: str) -> Table:
    """Rows: tasks (+ Average); columns: (label, algo, rollout) at default OCEAN parameters, then quoted."""
    table = name
    rows, keys = [], []
    for task in tasks:
        cells = []
        for _, algo, rollout in methods:
            k = _key(task, algo, rollout)
            keys.append(k)
            cells.append(_cell(res, k, "final", paper_score(table, algo, rollout == "ocean", task)))
        cells += [Cell(ours=False, paper=paper_score(table, q, False, task)) for q in quoted]
        rows.append(Row(short_task(task), cells))
    all_nine = sorted(tasks) == sorted(PAPER_TASKS)
    if len(tasks) > 1:
        avg = [_average(res, [_key(t, a, r) for t in tasks], "final",
                        paper_score(table, a, r == "ocean", "average") if all_nine else None)
               for _, a, r in methods]
        avg += [Cell(ours=False, paper=paper_score(table, q, False, "average") if all_nine else None) for q in quoted]
        rows.append(Row("Average", avg, average=True))
    _bold_rows(rows)
    note = "" if all_nine or len(tasks) < 2 else (" The paper's Average is over its nine tasks, so it is "
                                                   "not printed for this subset.")
    measured = [label for label, algo, _ in methods if algo in QUOTED]
    quote_note = ""
    if quoted or measured:
        quote_note = (" The paper's CQL, TD3+BC and IQL numbers are quoted from OfflineRL-Kit (not the paper's "
                      "runs: no std or seeds)")
        quote_note += (f"; our {', '.join(measured)} columns are our runs of those baselines on the same data "
                       f"and evaluation as MOPO (1M gradient steps under the paper profile), the quoted number "
                       f"beside them." if measured else ".")
    caption = (f"{what} on D4RL MuJoCo tasks; {RULES['final']}; (·) = std over seeds (ddof 0). "
               f"Bold: the best of our cells per row, and the best of the paper's numbers per row."
               f"{quote_note}"
               f" Paper: {_paper_protocol(table)}.{note}"
               f"{mixed_average_note(res, tasks, [(a, r, *DEFAULTS.values()) for _, a, r in methods])}"
               f" Ours: {describe(res, keys)}")
    return Table(name=name, title=title, row_header="Task",
                 columns=[m[0] for m in methods] + [f"{v} (paper)" for v in quoted.values()],
                 rows=rows, caption=caption, keys=keys, quoted=tuple(measured))


def _paper_protocol(table: str) -> str:
    return {"table1": "MOPO 2M gradient steps, 8 seeds, final mean of 100 episodes",
            "table2": "1M gradient steps, 8 seeds, final mean of 100 episodes",
            "table3": "MOPO 2M gradient steps, COMBO and RAMBO 1M, 8 seeds, mean of the final 10 evaluations",
            "table4": "MOPO 3M gradient steps, COMBO and RAMBO 1M, 8 seeds, mean of the final 10 evaluations",
            }[table]


def _pair_tasks(keys: set[CellKey], algo: str) -> list[str]:
    """Paper tasks on which the suite has both ``algo`` and ``algo``+OCEAN at default parameters."""
    return [t for t in PAPER_TASKS if _key(t, algo, "mbpo") in keys and _key(t, algo, "ocean") in keys]


def _grid_order(values: set[str], table: str, param: str) -> list[str]:
    paper = [v for v in paper_grid_values(table, param) if v in values]
    rest = sorted(values - set(paper), key=lambda v: (not _is_number(v), float(v) if _is_number(v) else 0.0, v))
    return paper + rest


def _is_number(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def _grid_tables(res: SuiteResults, keys: set[CellKey], table: str, param: str) -> list[Table]:
    """One table per task with +OCEAN runs at >= 2 values of ``param`` (others at their defaults)."""
    out = []
    tasks = sorted({k.task for k in keys})
    for task in tasks:
        by_algo: dict[str, set[str]] = {}
        for k in keys:
            if k.task == task and k.rollout == "ocean" and set(k.non_default()) <= {param}:
                by_algo.setdefault(k.algo, set()).add(getattr(k, param))
        algos = [a for a in ALGO_ORDER if len(by_algo.get(a, ())) > 1]
        algos += sorted(a for a in by_algo if a not in ALGO_ORDER and len(by_algo[a]) > 1)
        if not algos:
            continue
        values = _grid_order(set().union(*(by_algo[a] for a in algos)), table, param)
        rows, used = [], []
        for v in values:
            cells = []
            for a in algos:
                k = _key(task, a, "ocean", **{param: v})
                used.append(k)
                cells.append(_cell(res, k, "last", paper_score(table, a, True, task, param, v)))
            rows.append(Row(v, cells))
        for j in range(len(algos)):  # the grid's question is per algorithm: bold the best value per column
            _bold([(r.cells[j], r.cells[j].mean) for r in rows], "bold")
            _bold([(r.cells[j], r.cells[j].paper.mean if r.cells[j].paper else None) for r in rows], "paper_bold")
        number = table[-1]
        symbol = "u_T" if param == "u_T" else "delta"
        name = table if task == ABLATION_TASK else f"{table}_{short_task(task)}"
        title = f"Table {number}" + ("" if task == ABLATION_TASK else " analogue") + f": {symbol} grid, {task}"
        paper_note = (f"Paper: {_paper_protocol(table)}." if task == ABLATION_TASK else
                      f"The paper ran this grid on {ABLATION_TASK} only, so there is no paper column to compare.")
        special = {"u_T": "'mean' = the batch mean of the state statistic",
                   "delta": "'random' = uniform actions in [-1, 1]"}[param]
        columns = [f"{ALGO_LABELS.get(a, a.upper())}+OCEAN" for a in algos]
        caption = (f"+OCEAN with different {symbol} (other OCEAN parameters at the paper's defaults; "
                   f"{special}); {RULES['last']}; (·) = std over seeds (ddof 0). Bold: the best {symbol} per "
                   f"algorithm (column), ours and the paper's. "
                   f"{rollout_caption({col: [r.cells[j].rollout for r in rows] for j, col in enumerate(columns)})} "
                   f"{paper_note} {_few_evals(res, used)}Ours: {describe(res, used)}")
        out.append(Table(name=name, title=title, row_header=symbol, columns=columns, rows=rows,
                         caption=caption, keys=used, rollout=True))
    return out


ROLLOUT_HEADERS = ("len (h)", "trunc", "expl")


def rollout_texts(r: RolloutStats | None) -> tuple[str, str, str]:
    """``("1.00 (1)", "0.0%", "34.5%")``: mean stored steps per trajectory (rollout length h),
    % of trajectories truncated, % of stored transitions explored; dashes without statistics."""
    if r is None:
        return ("—",) * 3
    h = "?" if r.h is None else str(r.h)
    return f"{r.mean_length:.2f} ({h})", f"{100 * r.frac_truncated:.1f}%", f"{100 * r.frac_explored:.1f}%"


def rollout_caption(by_method: dict[str, list[RolloutStats | None]]) -> str:
    """What the rollout statistics are, and which methods roll out one step (h = 1), where OCEAN's
    truncation and continuation cannot act. ``by_method``: a label -> the statistics of its cells."""
    text = ("len (h): model-rollout steps stored per trajectory, and the rollout length h; trunc: % of "
            "trajectories stopped by the truncation rule (the policy action's u > lambda * u_max; OCEAN and "
            "+truncation only); expl: % of stored transitions that are exploration actions; each the mean over "
            "a run (its rows weighted by their steps), then over seeds.")
    one = [m for m, stats in by_method.items() if any(r is not None and r.h == 1 for r in stats)]
    if one:
        text += (f" With h = 1 ({', '.join(one)}) a model trajectory is one step: truncation can only drop that "
                 f"step and OCEAN never continues from an explored state, so OCEAN acts only through that one "
                 f"step's action and whether it is kept.")
    return text


def _few_evals(res: SuiteResults, keys: list[CellKey]) -> str:
    counts = sorted({int(r.last_n) for k in keys for r in res.cell(k).itertuples()})
    if counts and counts[0] < LAST_N:
        return f"These runs have only {'/'.join(map(str, counts))} evaluations, all of them averaged. "
    return ""


def method_sort(k: CellKey) -> tuple:
    algo = ALGO_ORDER.index(k.algo) if k.algo in ALGO_ORDER else len(ALGO_ORDER)
    roll = ROLLOUT_ORDER.index(k.rollout) if k.rollout in ROLLOUT_ORDER else len(ROLLOUT_ORDER)
    return (algo, k.algo, roll, k.rollout, sorted(k.non_default().items()))


def _other_table(res: SuiteResults, keys: list[CellKey], alone: bool) -> Table:
    """Task x method over the given cells; paper numbers where Table 1 or 2 has the same cell."""
    tasks = task_order(k.task for k in keys)
    methods = sorted({k.without_task() for k in keys}, key=lambda m: method_sort(CellKey("", *m)))
    present = set(keys)
    rows = []
    for task in tasks:
        cells = []
        for m in methods:
            k = CellKey(task, *m)
            if k not in present:
                cells.append(Cell(in_suite=False))
                continue
            paper = None
            if k.is_default() and k.rollout in ("mbpo", "ocean"):
                table = "table1" if k.algo == "mopo" else "table2"
                paper = paper_score(table, k.algo, k.rollout == "ocean", task)
            elif k.rollout == "none":  # a model-free baseline: the number Table 1 quotes
                paper = paper_score("table1", k.algo, False, task)
            cells.append(_cell(res, k, "final", paper))
        rows.append(Row(short_task(task), cells))
    if len(tasks) > 1:
        avg = []
        for m in methods:
            cell_keys = [CellKey(t, *m) for t in tasks if CellKey(t, *m) in present]
            avg.append(_average(res, cell_keys, "final", None))
        rows.append(Row("Average", avg, average=True))
    _bold_rows(rows)
    show_paper = any(c.paper is not None for r in rows for c in r.cells)
    title = "Results by cell" if alone else "Other cells"
    from ocean_bench.config import ALGOS, ROLLOUTS

    plugins = any(m[0].split(" ")[0] not in ALGOS or m[1].split(" ")[0] not in (*ROLLOUTS, "none")
                  for m in methods)
    caption = ("Normalized score per task and method (OCEAN parameters other than the paper's defaults are "
               + ("named, and a plugin's parameters other than its defaults beside its name" if plugins else "named")
               + f"); {RULES['final']}; (·) = std over seeds (ddof 0). Bold: the best cell per "
               f"row. " + ("Paper numbers: Table 1/2 cells with the same algorithm, rollout and task (CQL, "
                           "TD3+BC, IQL: the numbers Table 1 quotes from OfflineRL-Kit). "
                           if show_paper else "The paper reports none of these cells. ")
               + (mixed_average_note(res, tasks, methods).strip() + " " if len(tasks) > 1 else "")
               + f"Ours: {describe(res, keys)}")
    quoted = tuple(CellKey("", *m).method() for m in methods if m[1] == "none")
    return Table(name="cells", title=title, row_header="Task", columns=[CellKey("", *m).method() for m in methods],
                 rows=rows, caption=caption, paper=show_paper, keys=list(keys), quoted=quoted)


def build_tables(res: SuiteResults) -> list[Table]:
    """The paper's tables this suite can fill, then a table of every remaining cell."""
    keys = set(res.keys())
    tables: list[Table] = []
    t1_tasks = _pair_tasks(keys, "mopo")
    if t1_tasks:
        # a baseline with runs on any of the table's tasks gets our column (its quoted number beside it)
        measured = [q for q in QUOTED if any(_key(t, q, "none") in keys and res.seeds_of(_key(t, q, "none"))
                                             for t in t1_tasks)]
        methods = [("MOPO", "mopo", "mbpo"), ("MOPO+OCEAN", "mopo", "ocean")]
        methods += [(QUOTED[q], q, "none") for q in measured]
        tables.append(_method_table(res, "table1", "Table 1", t1_tasks, methods,
                                    {q: v for q, v in QUOTED.items() if q not in measured}, "MOPO vs MOPO+OCEAN"))
    t2_algos = [a for a in ("combo", "rambo") if _pair_tasks(keys, a)]
    if t2_algos:
        tasks = [t for t in PAPER_TASKS if any(t in _pair_tasks(keys, a) for a in t2_algos)]
        methods = [(f"{ALGO_LABELS[a]}{s}", a, r) for a in t2_algos for s, r in (("", "mbpo"), ("+OCEAN", "ocean"))]
        tables.append(_method_table(res, "table2", "Table 2", tasks, methods, {},
                                    " vs ".join(f"{ALGO_LABELS[a]} and {ALGO_LABELS[a]}+OCEAN" for a in t2_algos)))
    tables += _grid_tables(res, keys, "table3", "u_T")
    tables += _grid_tables(res, keys, "table4", "delta")
    shown = {k for t in tables for k in t.keys}
    rest = sorted(keys - shown)
    if rest:
        tables.append(_other_table(res, rest, alone=not tables))
    for t in tables:
        t.caption += _delta_note(t)
        if t.paper:
            t.notes = duplicate_notes({c.paper.where for r in t.rows for c in r.cells if c.paper is not None})
    return tables


def _delta_note(t: Table) -> str:
    """Why Δ is blank (or its column left out) where our runs are not on D4RL's data; "" when all are."""
    other = sorted({s for r in t.rows for c in r.cells if c.ours and c.paper is not None for s in c.sources}
                   - {"d4rl"})
    if not t.paper or not other:
        return ""
    return (f" Δ only where our data are D4RL's: the paper's numbers are on D4RL's datasets, so on "
            f"{', '.join(other)} data a difference would compare different datasets; it is blank there (its "
            f"column left out where no cell is on D4RL data).")
