"""Aggregates over tasks (rliable-style), per method: IQM and mean of the final scores with
stratified bootstrap intervals, and the probability that a rollout variant beats its base (mbpo), and
that +OCEAN beats each model-free baseline (CQL, TD3+BC, IQL) run in the suite."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocean_bench.report import stats
from ocean_bench.report.formats import Entry, Grid
from ocean_bench.report.provenance import describe
from ocean_bench.report.results import CellKey, SuiteResults
from ocean_bench.report.tables import method_sort


@dataclass(frozen=True)
class MethodAggregate:
    """One method (a cell without its task): its per-task seed scores and their aggregates."""

    method: str
    tasks: int
    runs: int
    iqm: stats.Interval
    mean: stats.Interval


@dataclass(frozen=True)
class Improvement:
    """P(``method`` > ``base``) over the ``tasks`` both have, with its interval."""

    method: str
    base: str
    tasks: int
    p: stats.Interval


def _methods(res: SuiteResults) -> list[tuple]:
    return sorted({k.without_task() for k in res.runs["key"]}, key=lambda m: method_sort(CellKey("", *m)))


def _by_task(res: SuiteResults, method: tuple) -> dict[str, np.ndarray]:
    out = {}
    for task in sorted({k.task for k in res.runs["key"]}):
        scores = res.scores(CellKey(task, *method), "final")
        if scores:
            out[task] = np.asarray(scores)
    return out


def method_aggregates(res: SuiteResults) -> list[MethodAggregate]:
    out = []
    for m in _methods(res):
        strata = _by_task(res, m)
        agg = stats.aggregates(list(strata.values()))
        out.append(MethodAggregate(CellKey("", *m).method(), len(strata), sum(len(v) for v in strata.values()),
                                   agg["IQM"], agg["Mean"]))
    return out


def improvements(res: SuiteResults) -> list[Improvement]:
    """Each non-mbpo method against the mbpo method of the same algorithm (when there is exactly one);
    then each +OCEAN method at the paper's defaults against each model-free baseline (rollout "none":
    CQL, TD3+BC, IQL), Table 1's other columns."""
    methods = _methods(res)
    pairs = []
    for m in methods:
        key = CellKey("", *m)
        if key.rollout in ("mbpo", "none"):
            continue
        bases = [b for b in methods if b[0] == key.algo and b[1] == "mbpo"]
        if len(bases) == 1:
            pairs.append((m, bases[0]))
    baselines = [b for b in methods if b[1] == "none"]
    pairs += [(m, b) for m in methods if m[1] == "ocean" and CellKey("", *m).is_default() for b in baselines]
    out = []
    for m, base in pairs:
        x, y = _by_task(res, m), _by_task(res, base)
        common = sorted(set(x) & set(y))
        if not common:
            continue
        p = stats.probability_of_improvement([x[t] for t in common], [y[t] for t in common])
        out.append(Improvement(CellKey("", *m).method(), CellKey("", *base).method(), len(common), p))
    return out


def _iv(i: stats.Interval) -> str:
    return f"{i.point:.1f} [{i.lo:.1f}, {i.hi:.1f}]"


def _degenerate(res: SuiteResults) -> str:
    sizes = {len(res.cell(k)) for k in set(res.runs["key"])}
    if sizes == {1}:
        return " Every cell has a single seed, so resampling cannot vary it: the intervals collapse to the point."
    return ""


def _how() -> str:
    return (f"{int(stats.CONFIDENCE * 100)}% percentile intervals from {stats.N_RESAMPLES} stratified bootstrap "
            f"resamples (tasks are strata; seeds are resampled within each task; generator seed {stats.SEED})")


def aggregate_grids(res: SuiteResults) -> list[Grid]:
    """Two tables: IQM and mean per method; P(variant > base) per pair."""
    aggs = method_aggregates(res)
    rows = [[Entry(a.method), Entry(str(a.tasks)), Entry(str(a.runs)), Entry(_iv(a.iqm)), Entry(_iv(a.mean))]
            for a in aggs]
    out = [Grid(name="aggregates", title="Aggregate scores", header=["Method", "tasks", "runs", "IQM [95% CI]",
                                                                      "Mean [95% CI]"], rows=rows,
                caption=("Final normalized scores of all (task, seed) runs of each method: IQM = mean of the middle "
                         f"50% (scipy trim_mean, 0.25 cut each end), Mean = their mean; {_how()}."
                         f"{_degenerate(res)} Ours: {describe(res)}"))]
    imps = improvements(res)
    if imps:
        rows = [[Entry(i.method), Entry(i.base), Entry(str(i.tasks)),
                 Entry(f"{i.p.point:.2f} [{i.p.lo:.2f}, {i.p.hi:.2f}]")] for i in imps]
        out.append(Grid(name="improvement", title="Probability of improvement", header=[
            "X", "Y", "tasks", "P(X > Y) [95% CI]"], rows=rows, caption=(
            "Per task, the probability that a seed of X has a higher final score than a seed of Y (Mann-Whitney, "
            f"ties count half), averaged over the tasks both have; {_how()}; 0.5 = no difference."
            f"{_degenerate(res)}")))
    return out
