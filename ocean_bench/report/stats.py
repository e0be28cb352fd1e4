"""Statistics over seeds and tasks (rliable-style): mean (std), IQM, stratified bootstrap
intervals and the probability of improvement.

Scores are normalized scores. "Strata" are tasks: a bootstrap resample draws, for every task
independently, as many seeds (with replacement) as that task has, so each task keeps its weight.
Every interval uses a generator seeded with :data:`SEED`, so a report is the same each time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import trim_mean

SEED = 0
N_RESAMPLES = 2000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A point estimate and its percentile bootstrap interval [lo, hi]."""

    point: float
    lo: float
    hi: float


def mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and std (ddof=0, numpy's) of seed scores; (None, None) for no seeds, std None for one."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return None, None
    return float(x.mean()), (float(x.std()) if x.size > 1 else None)


def average_std(task_stds: Sequence[float]) -> float:
    """The paper's std of an Average row: sqrt(sum_t sigma_t^2) / T over the T tasks' stds over seeds,
    i.e. the std of the task average if the tasks' scores were independent. (T,) -> float. The
    paper's six published Average stds (Tables 1-2) all follow from their rows by this formula."""
    x = np.asarray(task_stds, dtype=float)
    return float(np.sqrt(np.sum(x**2)) / x.size)


def iqm(scores: np.ndarray) -> np.ndarray:
    """Interquartile mean along the last axis: the mean of the middle 50% (25% cut from each end,
    ``scipy.stats.trim_mean(x, 0.25)``). (..., N) -> (...)."""
    return trim_mean(np.asarray(scores, dtype=float), 0.25, axis=-1)


def mean(scores: np.ndarray) -> np.ndarray:
    """(..., N) -> (...)."""
    return np.asarray(scores, dtype=float).mean(axis=-1)


def _resample(strata: Sequence[np.ndarray], n_resamples: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Each stratum (n_t,) -> (n_resamples, n_t) drawn with replacement within the stratum."""
    out = []
    for x in strata:
        x = np.asarray(x, dtype=float)
        out.append(x[rng.integers(0, x.size, size=(n_resamples, x.size))])
    return out


def _interval(point: float, stats: np.ndarray, confidence: float) -> Interval:
    tail = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(stats, [tail, 100 - tail])
    return Interval(float(point), float(lo), float(hi))


def stratified_bootstrap(strata: Sequence[np.ndarray], statistic: Callable[[np.ndarray], np.ndarray],
                         n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                         seed: int = SEED) -> Interval:
    """``statistic`` of all scores pooled (strata concatenated, (B, N) -> (B,)) with a percentile
    interval over stratified resamples. ``strata``: one (n_t,) array of seed scores per task."""
    strata = [np.asarray(x, dtype=float) for x in strata if len(x)]
    if not strata:
        raise ValueError("no scores")
    point = statistic(np.concatenate(strata)[None, :])[0]
    rng = np.random.default_rng(seed)
    stats = statistic(np.concatenate(_resample(strata, n_resamples, rng), axis=1))
    return _interval(point, stats, confidence)


def _p_greater(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs: (B, nx), (B, ny) -> (B,)."""
    gt = (x[:, :, None] > y[:, None, :]).mean(axis=(1, 2))
    eq = (x[:, :, None] == y[:, None, :]).mean(axis=(1, 2))
    return gt + 0.5 * eq


def probability_of_improvement(x_by_task: Sequence[np.ndarray], y_by_task: Sequence[np.ndarray],
                               n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                               seed: int = SEED) -> Interval:
    """P(X > Y): per task the Mann-Whitney probability that a seed of X scores above a seed of Y
    (ties count half), averaged over tasks; the interval resamples X's and Y's seeds independently
    within each task. Inputs: per task, (nx,) and (ny,) seed scores; tasks missing either are dropped."""
    pairs = [(np.asarray(x, float), np.asarray(y, float)) for x, y in zip(x_by_task, y_by_task, strict=True)
             if len(x) and len(y)]
    if not pairs:
        raise ValueError("no task has scores for both methods")
    point = float(np.mean([_p_greater(x[None], y[None])[0] for x, y in pairs]))
    rng = np.random.default_rng(seed)
    per_task = []
    for x, y in pairs:
        xb, yb = _resample([x, y], n_resamples, rng)
        per_task.append(_p_greater(xb, yb))
    return _interval(point, np.mean(per_task, axis=0), confidence)


def aggregates(scores_by_task: Sequence[np.ndarray], seed: int = SEED) -> dict[str, Interval]:
    """IQM and mean of the pooled seed scores of one method, each with its stratified interval."""
    return {"IQM": stratified_bootstrap(scores_by_task, iqm, seed=seed),
            "Mean": stratified_bootstrap(scores_by_task, mean, seed=seed)}
