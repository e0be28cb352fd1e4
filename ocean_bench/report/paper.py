"""The paper's published numbers (package data ``reference/ocean_paper_results.csv``) and its names.

Every number a report prints that is not from the results store comes from this table.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import cache
from importlib import resources

#: the nine D4RL MuJoCo "-v2" tasks of Tables 1 and 2, in the paper's row order
PAPER_TASKS = (
    "halfcheetah-medium-v2", "hopper-medium-v2", "walker2d-medium-v2",
    "halfcheetah-medium-replay-v2", "hopper-medium-replay-v2", "walker2d-medium-replay-v2",
    "halfcheetah-medium-expert-v2", "hopper-medium-expert-v2", "walker2d-medium-expert-v2",
)
#: the task of the ablations (Figure 3) and the grids (Tables 3, 4)
ABLATION_TASK = "walker2d-medium-replay-v2"
#: model-free baselines Table 1 quotes (from OfflineRL-Kit); the paper did not run them
QUOTED = {"cql": "CQL", "td3bc": "TD3+BC", "iql": "IQL"}
ALGO_LABELS = {"mopo": "MOPO", "combo": "COMBO", "rambo": "RAMBO", **QUOTED}
_KIND_SHORT = {"random": "r", "medium": "m", "medium-replay": "m-r", "medium-expert": "m-e", "expert": "e"}


@dataclass(frozen=True)
class PaperScore:
    """One published cell: normalized score mean and std over ``seeds`` seeds (std, steps and
    seeds are None for the quoted model-free baselines); ``where``: its CSV key (table, algo,
    ocean, task, param, value)."""

    mean: float
    std: float | None
    steps: int | None
    seeds: int | None
    where: tuple[str, str, bool, str, str, str] = ("", "", False, "", "", "")


def norm_value(value) -> str:
    """A grid value as one canonical string: 1, 1.0 and "1" -> "1"; 0.5 -> "0.5"; "mean" stays."""
    text = str(value).strip()
    try:
        return f"{float(text):g}"
    except ValueError:
        return text


def short_task(task: str) -> str:
    """``hopper-medium-replay-v2`` -> ``hopper-m-r`` (the paper's row labels)."""
    env, rest = task.split("-", 1)
    kind = rest.removesuffix("-v2")
    return f"{env}-{_KIND_SHORT.get(kind, kind)}"


def task_order(tasks) -> list[str]:
    """The paper's tasks in its row order, then any others alphabetically."""
    tasks = set(tasks)
    return [t for t in PAPER_TASKS if t in tasks] + sorted(tasks - set(PAPER_TASKS))


def _num(text: str) -> float | None:
    return float(text) if text.strip() else None


@cache
def _rows() -> tuple[dict[str, str], ...]:
    text = resources.files("ocean_bench.reference").joinpath("ocean_paper_results.csv").read_text()
    return tuple(csv.DictReader(text.splitlines()))


@cache
def _index() -> dict[tuple[str, str, bool, str, str, str], PaperScore]:
    out = {}
    for r in _rows():
        steps, seeds = _num(r["gradient_steps"]), _num(r["seeds"])
        std = _num(r["score_std"])
        key = (r["table"], r["algo"], r["ocean"] == "1", r["task"], r["param"], norm_value(r["value"]))
        out[key] = PaperScore(mean=float(r["score_mean"]), std=std, steps=None if steps is None else int(steps),
                              seeds=None if seeds is None else int(seeds), where=key)
    return out


def paper_score(table: str, algo: str, ocean: bool, task: str, param: str = "", value="") -> PaperScore | None:
    """The published cell of ``table`` ("table1".."table4"), or None where the paper has none.
    ``task="average"`` gives a table's Average Score row; ``param`` is "u_T" or "delta" for Tables 3-4."""
    return _index().get((table, algo, ocean, task, param, norm_value(value) if param else ""))


def paper_grid_values(table: str, param: str) -> list[str]:
    """The grid values of Table 3 (u_T) or Table 4 (delta) in the paper's row order."""
    seen: list[str] = []
    for r in _rows():
        v = norm_value(r["value"])
        if r["table"] == table and r["param"] == param and v not in seen:
            seen.append(v)
    return seen


#: the paper's defaults of the two grid parameters (Tables 1-2 and the other grid's cells use them)
GRID_DEFAULTS = {"u_T": "mean", "delta": "0.5"}
_SYMBOL = {"u_T": "u_T", "delta": "δ"}


def published_cells() -> list[PaperScore]:
    """Every cell of the paper's own runs (those with a std; not the quoted baselines), CSV order."""
    return [p for p in _index().values() if p.std is not None]


def _setting(p: PaperScore) -> dict[str, str]:
    """What a published cell ran: method, task, OCEAN's u_T and delta (OCEAN cells only), steps, statistic."""
    table, algo, ocean, task, param, value = p.where
    out = {"method": ALGO_LABELS.get(algo, algo) + ("+OCEAN" if ocean else ""), "task": short_task(task)}
    if ocean:
        out |= {k: (value if param == k else v) for k, v in GRID_DEFAULTS.items()}
    out["gradient steps"] = f"{(p.steps or 0) / 1e6:g}M"
    out["statistic"] = "final" if table in ("table1", "table2") else "last-10 mean"
    return out


def _label(p: PaperScore, shared: set[str]) -> str:
    """``Table 4 (δ=1, 3M)``: the table, then what is not shared by the whole group."""
    table, _, _, _, param, value = p.where
    s = _setting(p)
    parts = [s[k] for k in ("method", "task") if k not in shared]
    if param:
        parts.append(f"{_SYMBOL[param]}={value}")
    parts += [f"{s[k]} steps" if k == "gradient steps" else s[k] for k in ("gradient steps", "statistic")
              if k not in shared]
    return f"Table {table[-1]}" + (f" ({', '.join(parts)})" if parts else "")


@dataclass(frozen=True)
class Duplicate:
    """Published cells with the same mean and std: ``cells`` (CSV order) and ``text``, one sentence."""

    mean: float
    std: float
    cells: tuple[PaperScore, ...]
    text: str


@cache
def duplicated_cells() -> tuple[Duplicate, ...]:
    """Groups of >= 2 published cells that print the same mean (std), found in the reference CSV.
    The sentence names the cells and whether they are one setting (u_T, delta, steps, method, task)
    printed twice, or different settings that cannot all have given these numbers."""
    groups: dict[tuple[float, float], list[PaperScore]] = {}
    for p in published_cells():
        if p.where[3] != "average":
            groups.setdefault((p.mean, p.std), []).append(p)
    out = []
    for (mean, std), cells in groups.items():
        if len(cells) < 2:
            continue
        settings = [_setting(p) for p in cells]
        shared = {k for k in settings[0] if all(s[k] == settings[0][k] for s in settings)}
        differ = [k for k in ("method", "task", "u_T", "delta", "gradient steps") if k not in shared
                  and any(k in s for s in settings)]
        head = " ".join(settings[0][k] for k in ("method", "task") if k in shared)
        where = ", ".join(_label(p, shared) for p in cells)
        if differ:
            names = [_SYMBOL.get(k, k) for k in differ]
            verdict = (f"these cells differ in {', '.join(names[:-1]) + ' and ' if len(names) > 1 else ''}{names[-1]}"
                       f" yet print the same numbers, so (barring a coincidence to the printed digit) not all of "
                       f"them are their own setting's result")
        elif "statistic" not in shared:
            by = {st: [f"{p.where[0][-1]}" for p, s in zip(cells, settings) if s["statistic"] == st]
                  for st in ("final", "last-10 mean")}
            verdict = (f"one setting, but Table{'s' * (len(by['final']) > 1)} {', '.join(by['final'])} print"
                       f"{'s' * (len(by['final']) == 1)} its final evaluation and Table"
                       f"{'s' * (len(by['last-10 mean']) > 1)} {', '.join(by['last-10 mean'])} the mean of its "
                       f"last 10 evaluations, which are rarely equal")
        else:
            verdict = "one setting printed twice (consistent)"
        out.append(Duplicate(mean, std, tuple(cells),
                             f"The paper prints {mean:.1f} ({std:.1f}) for {head + ' in ' if head else ''}{where}: "
                             f"{verdict}."))
    return tuple(out)


def duplicate_notes(shown: set[tuple]) -> list[str]:
    """The duplicate sentences that concern a table showing the published cells ``shown`` (their ``where``)."""
    return [d.text for d in duplicated_cells() if any(p.where in shown for p in d.cells)]
