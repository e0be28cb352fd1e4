"""Regression check of final normalized scores against a stored baseline, cell by cell.

A cell is (task, algo, rollout, n, delta, u_T, selection, estimator, lam, profile); its seeds are
the samples. Rule (as docs/regression.md states it): with d = mean(current) - mean(baseline) over the cell's
seeds, the tolerance is

    tol = max(abs_floor, t_{1 - alpha/2, nu} * sqrt(s_b^2 / n_b + s_c^2 / n_c))

(a Welch interval on the difference of means, nu the Welch-Satterthwaite degrees of freedom; with
one seed on a side, or zero spread, only the floor applies). |d| <= tol: ok; d < -tol: regressed;
d > tol: improved (the baseline needs an update). A seed whose config hash differs from the
baseline's makes the cell "config changed" (not a score verdict); a cell with no current final
score is "missing"; a cell whose plugin cannot be used here is "plugin unusable" (not judged).
Everything but ok fails the check.

When a seed's baseline run and current run carry the same compute record (:mod:`ocean_bench.record`:
numeric path, thread count, library versions, device, and the CPU model unless both are on the portable
path), the same config and seed must give the same numbers: the cell is judged exactly instead. Every
seed's score and explored fraction must equal the baseline's to ``EXACT_TOL``, else the cell is "numbers
differ under the same record". A cell with any seed under another record (or a baseline written before
records were stored) is judged by the statistical rule above, and says so (``mode``).

Scores at CI scale are noisy (a few seeds of a short run), so a break in OCEAN's mechanism can hide
inside a score tolerance. The check therefore also compares each cell's fraction of stored model
transitions that are exploration transitions (``rollout_frac_explored`` of the final row), a
near-deterministic statistic of the rollouts: when the means differ by more than
max(``EXPLORED_FLOOR``, the same Welch half-width), the cell is "rollouts changed" (unless its score
already regressed), which fails the check too.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from ocean_bench import OceanBenchError, write_atomic
from ocean_bench.record import COLUMNS, KEYS, differences, same_numbers_expected

#: the verdict of a baseline cell whose plugin cannot be used here (its runs cannot be named)
UNUSABLE = "plugin unusable"
CELL = ["task", "algo", "rollout", "n", "delta", "u_T", "selection", "estimator", "lam", "profile"]
BASELINE_COLUMNS = [*CELL, "seed", "config_hash", "run_id", "score", "frac_explored"]
DEFAULT_FLOOR = 2.0
#: smallest tolerance on the mean fraction of explored transitions of a cell
EXPLORED_FLOOR = 0.05
DEFAULT_ALPHA = 0.05
#: how far two numbers computed under the same record may differ: only what the Parquet round trip of a
#: float64 could change (nothing), with room for the mean taken over the seeds
EXACT_TOL = 1e-9
#: the record's columns a baseline keeps beside BASELINE_COLUMNS (when its runs carried them)
RECORD_COLUMNS = [COLUMNS[k] for k in KEYS]
#: a baseline's column of each run's hashed config (JSON, ``RunSpec.hashed_config``): what names the keys of
#: a "config changed" cell; baselines written before it was kept lack it
CONFIG = "config"


def final_scores(results: pd.DataFrame) -> pd.DataFrame:
    """One row per run: the cell keys, seed, config_hash, run_id and its final normalized score."""
    if results.empty:
        return pd.DataFrame(columns=BASELINE_COLUMNS)
    final = results[results["final"]]
    out = final[[*CELL, "seed", "config_hash", "run_id"]].copy()
    out["score"] = final["normalized_score_mean"].astype(float)
    out["frac_explored"] = (final["rollout_frac_explored"].astype(float) if "rollout_frac_explored" in final
                            else float("nan"))
    for col in RECORD_COLUMNS:
        if col in final:
            out[col] = final[col]
    return out.sort_values([*CELL, "seed"]).reset_index(drop=True)


def cell_of(spec) -> tuple:
    """The ``CELL`` key of a :class:`~ocean_bench.config.RunSpec`, as its result rows spell it."""
    r = spec.rollout
    return (spec.data.task, spec.algo_label, spec.rollout_label, r.n, str(r.delta), str(r.u_T), r.selection,
            r.estimator, float(r.lam), spec.profile)


def baseline_cells(baseline: pd.DataFrame, cells: set[tuple]) -> pd.DataFrame:
    """The rows of ``baseline`` whose cell is one of ``cells``."""
    keep = [tuple(row) in cells for row in baseline[CELL].itertuples(index=False)]
    return baseline[keep]


def _uses(cell: tuple, run) -> bool:
    """Whether baseline cell ``cell`` is the cell of :class:`~ocean_bench.suites.UnusableRun` ``run``
    (its labels begin with the run's algo and rollout names; the plugin's parameters follow them)."""
    parts = dict(zip(CELL, cell))
    return (parts["task"], str(parts["algo"]).split(" ")[0], str(parts["rollout"]).split(" ")[0],
            parts["profile"]) == (run.task, run.algo, run.rollout, run.profile)


def unusable_cells(baseline: pd.DataFrame, runs) -> pd.DataFrame:
    """The rows of ``baseline`` whose cell is that of one of ``runs`` (runs whose plugin cannot be used)."""
    keep = [any(_uses(tuple(row), r) for r in runs) for row in baseline[CELL].itertuples(index=False)]
    return baseline[keep]


def mark_unusable(verdicts: list[CellVerdict], runs) -> list[CellVerdict]:
    """``verdicts`` with each cell of ``runs`` (runs whose plugin cannot be used) not judged: verdict
    "plugin unusable", and the plugin's one-line problem as ``why``."""
    out = []
    for v in verdicts:
        hit = next((r for r in runs if _uses(v.cell, r)), None)
        out.append(v if hit is None else replace(v, verdict=UNUSABLE, why=hit.error))
    return out


def write_baseline(scores: pd.DataFrame, path: Path) -> None:
    """The scores and, where the runs carried it, their compute record (what exact judging compares)."""
    cols = BASELINE_COLUMNS + [c for c in [*RECORD_COLUMNS, CONFIG] if c in scores]
    write_atomic(path, lambda tmp: scores[cols].to_parquet(tmp, index=False))


def row_record(row: pd.Series, suffix: str = "") -> dict:
    """The compute record of one scores row (``suffix``: ``_b`` / ``_c`` of a merged row); keys whose column
    is absent or empty are left out."""
    out = {}
    for k in KEYS:
        v = row.get(COLUMNS[k] + suffix)
        if v is not None and not (isinstance(v, float) and math.isnan(v)):
            out[k] = v
    return out


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to EXACT_TOL, NaN equal to NaN (a cell whose rollouts store no statistic)."""
    both_nan = np.isnan(a) & np.isnan(b)
    return bool(np.all(both_nan | (np.abs(a - b) <= EXACT_TOL)))


def read_baseline(path: Path) -> pd.DataFrame:
    if not path.exists():
        raise OceanBenchError(f"baseline {path} does not exist; create it with --update-baseline")
    if path.is_dir():
        raise OceanBenchError(f"baseline {path} is a folder; a baseline is one Parquet file "
                              "(e.g. baselines/ci.parquet)")
    try:
        df = pd.read_parquet(path)
    except Exception as exc:
        raise OceanBenchError(f"baseline {path} is not a readable Parquet file ({type(exc).__name__})") from None
    missing = [c for c in BASELINE_COLUMNS if c not in df.columns]
    if missing:
        raise OceanBenchError(f"baseline {path} lacks columns {', '.join(missing)}")
    return df


@dataclass(frozen=True)
class CellVerdict:
    cell: tuple
    baseline_mean: float
    current_mean: float
    delta: float
    tolerance: float
    n_baseline: int
    n_current: int
    verdict: str  # ok | regressed | improved | rollouts changed | config changed | missing | numbers differ ...
    explored_baseline: float = math.nan
    explored_current: float = math.nan
    #: "exact" (every seed under the same record: numbers must be equal) or "statistical"
    mode: str = "statistical"
    #: why: for a statistical cell, how its records differ from the baseline's; for numbers that differ
    #: under the same record, the two records' CPU models and numeric path
    why: str = ""

    @property
    def ok(self) -> bool:
        return self.verdict == "ok"

    def label(self) -> str:
        parts = dict(zip(CELL, self.cell))
        base = f"{parts['task']} {parts['algo']}+{parts['rollout']}"
        extra = [f"{k}={parts[k]}" for k in ("delta", "u_T", "selection", "estimator") if parts[k] not in
                 ("0.5", "mean", "min", "max_aleatoric")]
        return " ".join([base, *extra])


def tolerance(base: np.ndarray, cur: np.ndarray, abs_floor: float, alpha: float) -> float:
    """max(abs_floor, Welch half-width of the difference of means) -- see the module docstring."""
    nb, nc = len(base), len(cur)
    if nb < 2 or nc < 2:
        return abs_floor
    vb, vc = base.var(ddof=1) / nb, cur.var(ddof=1) / nc
    se = math.sqrt(vb + vc)
    if se == 0:
        return abs_floor
    nu = (vb + vc) ** 2 / (vb**2 / (nb - 1) + vc**2 / (nc - 1))
    return max(abs_floor, float(stats.t.ppf(1 - alpha / 2, nu)) * se)


def compare(baseline: pd.DataFrame, current: pd.DataFrame, abs_floor: float = DEFAULT_FLOOR,
            alpha: float = DEFAULT_ALPHA) -> list[CellVerdict]:
    """Verdict per baseline cell (cells only in ``current`` are new and not judged)."""
    out = []
    cur_groups = {k: g for k, g in current.groupby(CELL, sort=False)} if len(current) else {}
    for key, b in baseline.groupby(CELL, sort=True):
        b_scores = b["score"].to_numpy(float)
        c = cur_groups.get(key)
        if c is None or c.empty:
            out.append(CellVerdict(key, b_scores.mean(), math.nan, math.nan, math.nan, len(b), 0, "missing"))
            continue
        merged = b.merge(c, on="seed", suffixes=("_b", "_c"))
        c_scores = c["score"].to_numpy(float)
        d = float(c_scores.mean() - b_scores.mean())
        exact = len(merged) == len(b) and all(same_numbers_expected(row_record(r, "_b"), row_record(r, "_c"))
                                              for _, r in merged.iterrows())
        tol = 0.0 if exact else tolerance(b_scores, c_scores, abs_floor, alpha)
        eb, ec = b["frac_explored"].to_numpy(float), c["frac_explored"].to_numpy(float)
        checked = np.isfinite(eb).all() and np.isfinite(ec).all()
        changed = merged["config_hash_b"] != merged["config_hash_c"]
        if changed.any():
            verdict = "config changed"
        elif len(merged) < len(b):
            verdict = "missing"
        elif exact:
            same = (_equal(merged["score_b"].to_numpy(float), merged["score_c"].to_numpy(float))
                    and _equal(merged["frac_explored_b"].to_numpy(float), merged["frac_explored_c"].to_numpy(float)))
            verdict = "ok" if same else "numbers differ under the same record"
        elif abs(d) <= tol:
            verdict = "ok"
        else:
            verdict = "regressed" if d < 0 else "improved"
        if not exact and checked and verdict in ("ok", "improved") and \
                abs(ec.mean() - eb.mean()) > tolerance(eb, ec, EXPLORED_FLOOR, alpha):
            verdict = "rollouts changed"
        out.append(CellVerdict(key, float(b_scores.mean()), float(c_scores.mean()), d, tol, len(b), len(c), verdict,
                               float(eb.mean()) if checked else math.nan, float(ec.mean()) if checked else math.nan,
                               "exact" if exact else "statistical",
                               config_changes(merged[changed]) if verdict == "config changed"
                               else _why(merged, exact, verdict)))
    return out


def _flat(config: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in config.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(merged: pd.DataFrame) -> str:
    """The keys whose value differs between the baseline's and the current hashed configs of the seeds in
    ``merged`` (rows whose config hashes differ), e.g. "agent.penalty_coef 5.0 -> 1.0"."""
    if f"{CONFIG}_b" not in merged or f"{CONFIG}_c" not in merged or merged[f"{CONFIG}_b"].isna().any():
        return "the baseline keeps no configs to name the keys (make it again with --update-baseline)"
    found: dict[str, str] = {}
    for b, c in zip(merged[f"{CONFIG}_b"], merged[f"{CONFIG}_c"], strict=True):
        fb, fc = _flat(json.loads(b)), _flat(json.loads(c)) if isinstance(c, str) else {}
        for key in sorted(set(fb) | set(fc)):
            was, now = fb.get(key, "(absent)"), fc.get(key, "(absent)")
            if was != now:
                found.setdefault(key, f"{key} {was} -> {now}")
    return "changed: " + "; ".join(found.values()) if found else ""


def _why(merged: pd.DataFrame, exact: bool, verdict: str) -> str:
    """:attr:`CellVerdict.why` of a cell's seeds (baseline and current rows merged on the seed)."""
    pairs = [(row_record(r, "_b"), row_record(r, "_c")) for _, r in merged.iterrows()]
    if exact:
        if verdict != "numbers differ under the same record":
            return ""
        b, c = pairs[0]
        return (f"baseline on {b.get('cpu_model', '?')}, current on {c.get('cpu_model', '?')}, numeric path "
                f"{c.get('numerics', '?')}")
    if not pairs:
        return ""
    if any(not b for b, _ in pairs):
        return "the baseline has no compute record"
    if any(not c for _, c in pairs):
        return "the current runs have no compute record"
    found = sorted({d for b, c in pairs for d in differences(b, c)})
    missing = sorted({k for b, c in pairs for k in set(b) ^ set(c)})
    if found:
        return "their records differ from the baseline's: " + "; ".join(found)
    return f"a record lacks {', '.join(missing)}" if missing else ""


def junit_xml(verdicts: list[CellVerdict], suite: str) -> str:
    """A JUnit XML report: one testcase per cell, a failure for every verdict but ok."""
    from xml.sax.saxutils import quoteattr

    fails = sum(not v.ok for v in verdicts)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<testsuite name={quoteattr("regress-" + suite)} tests="{len(verdicts)}" failures="{fails}">']
    for v in verdicts:
        lines.append(f"  <testcase classname={quoteattr(suite)} name={quoteattr(v.label())}>")
        if not v.ok:
            msg = (f"{v.verdict} ({v.mode}): baseline {v.baseline_mean:.2f}, current {v.current_mean:.2f}, "
                   f"delta {v.delta:+.2f}, tolerance {v.tolerance:.2f}, explored fraction "
                   f"{v.explored_baseline:.3f} -> {v.explored_current:.3f}" + (f"; {v.why}" if v.why else ""))
            lines.append(f"    <failure message={quoteattr(msg)}/>")
        lines.append("  </testcase>")
    lines.append("</testsuite>")
    return "\n".join(lines) + "\n"
