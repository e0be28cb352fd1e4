"""What a report reads: the runs of one suite in the results store, one row per run, grouped into
cells (task x algo x rollout x OCEAN parameters), and how many seeds the suite file expects per cell.

Nothing here computes anything the store does not hold: a run's final score is its ``final``
row; its last-10 score is the mean of its ``tail`` rows' ``tail_score`` (the last ``tail_evals``
evaluations of ``eval_episodes`` each, every ``tail_eval_every`` steps up to the final step: under the
paper profile every 1000 steps in the last 10k, as OfflineRL-Kit evaluates; the final row counts
its first ``eval_episodes`` episodes). Runs stored before those columns existed: the mean of the
last 10 evaluation rows.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from ocean_bench import OceanBenchError
from ocean_bench.config import RolloutConfig
from ocean_bench.record import COLUMNS as RECORD_COLUMNS
from ocean_bench.record import describe_mixed, distinct
from ocean_bench.report.paper import ALGO_LABELS, norm_value
from ocean_bench.store import read_suite, samples_path

#: per-run rollout statistics of the store (see ``rollout.base``), shown beside Tables 3-4 and Figure 3
ROLLOUT_STATS = ("rollout_mean_length", "rollout_frac_truncated", "rollout_frac_explored")
LAST_N = 10  # Tables 3-4: "averaged over the final 10 evaluations"
PARAMS = ("n", "delta", "u_T", "selection", "estimator", "lam")
ROLLOUT_LABELS = {"mbpo": "", "ocean": "+OCEAN", "noise": "+noise", "truncation": "+truncation", "none": ""}


class CellKey(NamedTuple):
    """One cell of a suite: everything that defines a run except its seed (and its profile)."""

    task: str
    algo: str
    rollout: str
    n: str
    delta: str
    u_T: str
    selection: str
    estimator: str
    lam: str

    def params(self) -> dict[str, str]:
        return {p: getattr(self, p) for p in PARAMS}

    def non_default(self) -> dict[str, str]:
        """The OCEAN parameters that differ from the paper's defaults (mbpo and the model-free "none" use
        none of them)."""
        if self.rollout in ("mbpo", "none"):
            return {}
        return {p: v for p, v in self.params().items() if v != DEFAULTS[p]}

    def is_default(self) -> bool:
        return not self.non_default()

    def method(self) -> str:
        """``MOPO``, ``MOPO+OCEAN``, ``RAMBO+OCEAN u_T=1`` ..."""
        base = ALGO_LABELS.get(self.algo, self.algo.upper()) + ROLLOUT_LABELS.get(self.rollout, f"+{self.rollout}")
        extra = " ".join(f"{k}={v}" for k, v in self.non_default().items())
        return f"{base} {extra}".strip()

    def without_task(self) -> tuple:
        return tuple(self)[1:]


@dataclass(frozen=True)
class RolloutStats:
    """How a cell's model rollouts went, mean over its seeds (those that recorded them) of each run's mean:
    ``h`` the rollout length (None when seeds differ), ``mean_length`` stored steps per trajectory,
    ``frac_truncated`` of trajectories stopped by the lambda * u_max rule (OCEAN, +truncation),
    ``frac_explored`` of stored transitions that are exploration actions."""

    h: int | None
    mean_length: float
    frac_truncated: float
    frac_explored: float


DEFAULTS = {p: norm_value(getattr(RolloutConfig(), p)) for p in PARAMS}


def key_of_row(row) -> CellKey:
    """CellKey of a store row (a Series or a namedtuple from itertuples)."""
    return CellKey(row.task, row.algo, row.rollout, *(norm_value(getattr(row, p)) for p in PARAMS))


def key_of_spec(spec) -> CellKey:
    r = spec.rollout
    return CellKey(spec.data.task, spec.algo_label, spec.rollout_label, *(norm_value(getattr(r, p)) for p in PARAMS))


@dataclass
class SuiteResults:
    """``runs``: one row per finished run (columns run_id, seed, key (CellKey), profile, data_source,
    data_fingerprint, eval_env, reference (what its scores are normalized against), steps,
    final_episodes, final_score, last_score, last_n, rollout_length and ROLLOUT_STATS: step-weighted
    means over the run's rows, NaN where the store has none); ``curves``: one row per evaluation
    (run_id, key, seed, step, score); ``expected``: seeds the suite file asks for per cell."""

    suite: str
    root: Path
    profile: str
    runs: pd.DataFrame
    curves: pd.DataFrame
    expected: dict[CellKey, int]
    description: str = ""
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._by_key: dict[CellKey, pd.DataFrame] = {}
        for key in dict.fromkeys(self.runs["key"]):
            rows = self.runs[[k == key for k in self.runs["key"]]]
            self._by_key[key] = rows.sort_values(["seed", "run_id"])

    def cell(self, key: CellKey) -> pd.DataFrame:
        """The runs of one cell (rows of ``runs``), seed order; empty when none is in."""
        return self._by_key.get(key, self.runs.iloc[:0])

    def seeds_of(self, key: CellKey) -> list[int]:
        return self.cell(key)["seed"].tolist()

    def scores(self, key: CellKey, rule: str = "final") -> list[float]:
        """Per-seed scores of a cell, seed order; rule "final" (the final row) or "last" (last-10 mean)."""
        return self.cell(key)["final_score" if rule == "final" else "last_score"].tolist()

    def sources(self, key: CellKey) -> tuple[str, ...]:
        """The data sources of a cell's runs, sorted ("d4rl", "builtin", ...); () when none is in."""
        return tuple(sorted(set(self.cell(key)["data_source"])))

    def references(self, key: CellKey) -> tuple[str, ...]:
        """What a cell's runs are normalized against (:func:`reference_label`), sorted; () when none is in."""
        return tuple(sorted(set(self.cell(key)["reference"])))

    def rollout(self, key: CellKey) -> RolloutStats | None:
        """Rollout statistics of a cell, or None when none of its runs recorded them."""
        c = self.cell(key)
        if c.empty or c["rollout_mean_length"].isna().all():
            return None
        hs = set(c["rollout_length"].dropna().astype(int))
        return RolloutStats(h=hs.pop() if len(hs) == 1 else None,
                            **{col.removeprefix("rollout_"): float(c[col].mean()) for col in ROLLOUT_STATS})

    def n_expected(self, key: CellKey) -> int:
        return max(self.expected.get(key, 0), len(self.seeds_of(key)))

    def keys(self) -> list[CellKey]:
        """Every cell, expected or present, in a stable order."""
        return sorted(set(self.expected) | set(self._by_key))

    def samples_file(self, run_id: str) -> Path:
        return samples_path(self.root, self.suite, run_id)


def _expected(suite: str, profile: str, notes: list[str]) -> tuple[dict[CellKey, int], str]:
    from ocean_bench.suites import load_suite

    try:
        s = load_suite(suite, profile=profile, reading=True)
    except OceanBenchError as exc:
        notes.append(f"suite file not usable ({exc}); expected seed counts are those found in the store")
        return {}, ""
    out: dict[CellKey, int] = {}
    for spec in s.specs:
        k = key_of_spec(spec)
        out[k] = out.get(k, 0) + 1
    return out, s.description


def _weighted(values: pd.Series, weights) -> float:
    """Mean of the finite values weighted by ``weights`` (same length); NaN when none is finite."""
    v = values.astype(float).to_numpy()
    ok = np.isfinite(v)
    if not ok.any():
        return float("nan")
    w = np.asarray(weights, dtype=float)[ok]
    return float(np.average(v[ok], weights=w if w.sum() > 0 else None))


REFERENCE_LABELS = {"d4rl": "D4RL's constants", "minari": "the dataset's Minari ref scores"}


def reference_label(row) -> str:
    """What a run's scores are normalized against, e.g. ``D4RL's constants [-20.272305, 3234.3]``. Rows
    stored before the reference was recorded (no ``score_reference``) used D4RL's constants of the task."""
    ref = row.get("score_reference")
    if not isinstance(ref, str):
        from ocean_bench.data.tasks import get_task

        try:
            info = get_task(row["task"])
            lo, hi = info.ref_min, info.ref_max
        except OceanBenchError:
            lo = hi = None
        return REFERENCE_LABELS["d4rl"] + (f" [{lo:g}, {hi:g}]" if lo is not None else "")
    return f"{REFERENCE_LABELS.get(ref, ref)} [{float(row['score_ref_min']):g}, {float(row['score_ref_max']):g}]"


def load_results(root: Path, suite: str, profile: str | None = None, warn=None) -> SuiteResults:
    """Read ``<root>/<suite>/runs/*.parquet`` (``suite``: a name or a path to its file, as
    :func:`~ocean_bench.suites.resolve_suite` reads it). Raises OceanBenchError (one line) when the suite is
    unknown and has no results, when it has none, or when several profiles are mixed and none is chosen.
    A damaged run file is left out: ``warn(line)`` names it, and so do the report's notes."""
    from ocean_bench.suites import find_suite, resolve_suite

    root = Path(root)
    arg = suite
    suite, path = resolve_suite(arg)
    damaged: list[str] = []
    df = read_suite(root, suite, warn=damaged.append)
    for line in damaged:
        if warn is not None:
            warn(line)
    if df.empty:
        try:
            find_suite(arg)
        except OceanBenchError as exc:
            raise OceanBenchError(f"{exc} (and no results for it in {root})") from None
        raise OceanBenchError(f"no results for suite {suite!r} in {root}; run `ocean-bench run suite "
                              f"{shlex.quote(arg)} --results {shlex.quote(str(root))}` first")
    profiles = sorted(df["profile"].unique())
    if profile is None:
        if len(profiles) > 1:
            raise OceanBenchError(f"results of suite {suite!r} in {root} mix profiles {', '.join(profiles)}; "
                                  f"choose one with --profile")
        profile = profiles[0]
    elif profile not in profiles:
        raise OceanBenchError(f"no results of profile {profile!r} for suite {suite!r} in {root} "
                              f"(it has: {', '.join(profiles)})")
    df = df[df["profile"] == profile].copy()
    notes: list[str] = list(damaged)
    df["key"] = [key_of_row(r) for r in df.itertuples(index=False)]
    runs, curves = [], []
    for run_id, g in df.groupby("run_id", sort=True):
        g = g.sort_values("step", kind="stable")
        fin = g[g["final"].astype(bool)]
        if fin.empty:
            notes.append(f"run {run_id} has no final evaluation row; left out")
            continue
        f = fin.iloc[-1]
        tail = g[g["tail"].fillna(False).astype(bool)] if "tail" in g else g.iloc[:0]
        last = tail["tail_score"] if len(tail) else g.tail(LAST_N)["normalized_score_mean"]
        # each row holds the mean over the refills since the previous row: weight rows by their steps
        gap = g["step"].astype(float).diff().fillna(g["step"].iloc[0]).to_numpy()
        roll = {c: _weighted(g[c], gap) if c in g else float("nan") for c in ("rollout_length", *ROLLOUT_STATS)}
        cols = [c for c in RECORD_COLUMNS.values() if c in g]
        records = [dict(zip([c.removeprefix("record_") for c in cols], r))
                   for r in g[cols].drop_duplicates().itertuples(index=False)] if cols else []
        runs.append({"run_id": run_id, "seed": int(f["seed"]), "key": f["key"], "profile": f["profile"],
                     "records": records,
                     "data_source": f["data_source"], "data_fingerprint": f["data_fingerprint"],
                     # the env the run was evaluated on, e.g. "Walker2d-v4 (walker2d.xml)"
                     "eval_env": (f"{f['eval_env_id']} ({f['eval_model_file']})"
                                  if isinstance(f.get("eval_env_id"), str) else "eval env not recorded"),
                     "reference": reference_label(f),
                     "steps": int(f["step"]), "final_episodes": int(f["eval_episodes"]),
                     "final_score": float(f["normalized_score_mean"]),
                     "last_score": float(last.mean()), "last_n": len(last), **roll})
        curves.append(pd.DataFrame({"run_id": run_id, "key": [f["key"]] * len(g), "seed": int(f["seed"]),
                                    "step": g["step"].astype(int).to_numpy(),
                                    "score": g["normalized_score_mean"].astype(float).to_numpy()}))
    runs_df = pd.DataFrame(runs)
    if runs_df.empty:
        raise OceanBenchError(f"no finished runs of suite {suite!r} (profile {profile}) in {root}")
    dup = runs_df.groupby(["key", "seed"]).size()
    for (k, seed), count in dup[dup > 1].items():
        notes.append(f"{k.task} {k.method()} seed {seed}: {count} runs with different configs; all counted")
    for key in dict.fromkeys(runs_df["key"]):
        cell = runs_df[[k == key for k in runs_df["key"]]]
        mixed = distinct([r for records in cell["records"] for r in records])
        if mixed:
            notes.append(f"{key.task} {key.method()}: its runs ran under different records ({describe_mixed(mixed)}); "
                         "a run id's numbers are bit-identical only under one record")
    expected, description = _expected(str(path) if path is not None else suite, profile, notes)
    return SuiteResults(suite=suite, root=root, profile=profile, runs=runs_df,
                        curves=pd.concat(curves, ignore_index=True), expected=expected,
                        description=description, notes=notes)
