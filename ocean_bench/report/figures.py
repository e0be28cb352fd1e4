"""Figures from the store (matplotlib, no pyplot state): learning curves, the Figure 3 ablation
panels, the "where rollouts go" state projection (Figures 1-2 analogue) and the aggregate intervals.

Curves: mean over seeds of the normalized score at each evaluation step, shaded +- one std over
seeds (no band where a step has a single seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from ocean_bench.report.paper import ABLATION_TASK, ALGO_LABELS, task_order
from ocean_bench.report.provenance import describe
from ocean_bench.report.results import DEFAULTS, CellKey, SuiteResults
from ocean_bench.report.summary import MethodAggregate
from ocean_bench.report.tables import method_sort, rollout_caption, rollout_texts
from ocean_bench.store import DamagedRun, read_samples

BAND = "shaded: mean +- one std over seeds"
ROLLOUT_COLORS = {"mbpo": "#4C72B0", "ocean": "#DD8452", "noise": "#55A868", "truncation": "#8172B3"}
CYCLE = ("#4C72B0", "#DD8452", "#55A868", "#C44E52", "#8172B3", "#937860", "#DA8BC3", "#8C8C8C", "#CCB974",
         "#64B5CD")


@dataclass
class Plot:
    """A rendered figure: file stem ``name``, ``title`` and ``caption`` for the report."""

    name: str
    title: str
    figure: Figure
    caption: str


def curve(res: SuiteResults, key: CellKey) -> pd.DataFrame:
    """Per evaluation step of a cell: columns step, mean, std (NaN for one seed), n; (T, 4)."""
    runs = set(res.cell(key)["run_id"])
    c = res.curves[res.curves["run_id"].isin(runs)]
    g = c.groupby("step")["score"]
    out = pd.DataFrame({"mean": g.mean(), "std": g.std(ddof=0), "n": g.size()}).reset_index()
    out.loc[out["n"] < 2, "std"] = np.nan
    return out


def _steps(x: float, _pos=None) -> str:
    """Tick label: 2000 -> 2k, 1500000 -> 1.5M."""
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    return f"{x / 1e3:g}k" if abs(x) >= 1e3 else f"{x:g}"


def _draw(ax, res: SuiteResults, keys: list[CellKey], labels: list[str], colors: list[str],
          rollout: bool = False) -> list[tuple[str, str]]:
    """One line per cell; with ``rollout`` each legend entry gets the cell's rollout statistics. A curve
    equal to one drawn before it (the same steps and numbers) is drawn dashed over it and its legend entry
    says so; returns those (label, the label it equals)."""
    drawn: list[tuple[str, object]] = []
    same: list[tuple[str, str]] = []
    for key, label, color in zip(keys, labels, colors):
        c = curve(res, key)
        if c.empty:
            continue
        n = len(res.seeds_of(key))
        text = f"{label} ({n} seed{'s' if n != 1 else ''})"
        if rollout and res.rollout(key) is not None:
            text += "\nlen {}, trunc {}, expl {}".format(*rollout_texts(res.rollout(key)))
        twin = next((lab for lab, other in drawn if other[["step", "mean"]].equals(c[["step", "mean"]])), None)
        if twin is not None:
            same.append((label, twin))
            text += f"\nidentical to {twin} (dashed over it)"
        drawn.append((label, c.reset_index(drop=True)))
        ax.plot(c["step"], c["mean"], color=color, lw=1.6, marker="o" if len(c) < 15 else None, ms=3,
                label=text, ls="--" if twin is not None else "-")
        band = c.dropna(subset=["std"])
        if not band.empty:
            ax.fill_between(band["step"], band["mean"] - band["std"], band["mean"] + band["std"], color=color,
                            alpha=0.2, lw=0)
    ax.set_xlabel("gradient steps")
    ax.xaxis.set_major_formatter(FuncFormatter(_steps))
    ax.set_ylabel("normalized score")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return same


def _identical_note(same: list[tuple[str, str, str]]) -> str:
    """A caption sentence naming the curves equal to another (task, label, the label it equals)."""
    if not same:
        return ""
    return (" Identical curves, drawn dashed over the one they equal: "
            + "; ".join(f"{lab} = {twin} ({task})" for task, lab, twin in same) + ".")


def _colors(keys: list[CellKey]) -> list[str]:
    rollouts = [k.rollout for k in keys]
    if len(set(rollouts)) == len(rollouts) and all(r in ROLLOUT_COLORS for r in rollouts):
        return [ROLLOUT_COLORS[r] for r in rollouts]
    return [CYCLE[i % len(CYCLE)] for i in range(len(keys))]


def learning_curves(res: SuiteResults) -> Plot:
    """One panel per task, one line per method present in the store."""
    present = sorted(set(res.runs["key"]), key=method_sort)
    tasks = task_order(k.task for k in present)
    cols = min(3, len(tasks))
    rows = -(-len(tasks) // cols)
    fig = Figure(figsize=(5.2 * cols, 3.8 * rows), layout="constrained")
    same: list[tuple[str, str, str]] = []
    for i, task in enumerate(tasks):
        ax = fig.add_subplot(rows, cols, i + 1)
        keys = [k for k in present if k.task == task]
        same += [(task, *pair) for pair in _draw(ax, res, keys, [k.method() for k in keys], _colors(keys))]
        ax.set_title(task, fontsize=10)
    caption = (f"Normalized score at each evaluation vs gradient steps, per task and method; "
               f"{BAND}. The last point is the final evaluation.{_identical_note(same)} {describe(res)}")
    return Plot("curves", "Learning curves", fig, caption)


def _panel_keys(task: str) -> dict[str, tuple[str, list[CellKey], list[str]]]:
    def k(algo: str, rollout: str, **p: str) -> CellKey:
        return CellKey(task, algo, rollout, *({**DEFAULTS, **p}[q] for q in DEFAULTS))

    return {
        "a": ("MOPO, MOPO+noise, MOPO+OCEAN (is conservatism needed?)",
              [k("mopo", "mbpo"), k("mopo", "noise"), k("mopo", "ocean")], ["MOPO", "MOPO+noise", "MOPO+OCEAN"]),
        "b": ("MOPO+OCEAN vs MOPO+truncation (is exploration needed?)",
              [k("mopo", "ocean"), k("mopo", "truncation")], ["MOPO+OCEAN", "MOPO+truncation"]),
        "c": ("RAMBO+OCEAN by uncertainty estimator",
              [k("rambo", "ocean", estimator=e) for e in ("max_aleatoric", "max_pairwise_diff", "ensemble_std")],
              ["max aleatoric", "max pairwise diff", "ensemble std"]),
        "d": ("RAMBO+OCEAN by exploration-action selection",
              [k("rambo", "ocean", selection=s) for s in ("min", "median", "random")], ["min", "median", "random"]),
    }


def figure3(res: SuiteResults) -> Plot | None:
    """The Figure 3 panels the store can fill (>= 2 lines, and for a / b the noise / truncation line),
    each on the paper's task when present, else on the first task that has them."""
    present = set(res.runs["key"])
    tasks = sorted(task_order(k.task for k in present), key=lambda t: t != ABLATION_TASK)
    panels = []
    for letter in "abcd":
        for task in tasks:
            title, keys, labels = _panel_keys(task)[letter]
            have = [(k, lab) for k, lab in zip(keys, labels) if k in present]
            # a and b are about their ablation line (noise, truncation); c and d about >= 2 settings
            needs = {"a": keys[1], "b": keys[1]}.get(letter)
            if len(have) >= 2 and (needs is None or needs in present):
                panels.append((letter, task, title, have))
                break
    if not panels:
        return None
    fig = Figure(figsize=(5.2 * min(2, len(panels)), 3.9 * (-(-len(panels) // 2))), layout="constrained")
    cols = min(2, len(panels))
    used, stats, same = [], {}, []
    for i, (letter, task, title, have) in enumerate(panels):
        ax = fig.add_subplot(-(-len(panels) // cols), cols, i + 1)
        keys = [k for k, _ in have]
        used += keys
        same += [(task, *pair) for pair in _draw(ax, res, keys, [lab for _, lab in have], _colors(keys),
                                                 rollout=True)]
        ax.set_title(f"({letter}) {title}\n{task}", fontsize=9)
        for k, lab in have:
            stats.setdefault(lab if letter in "ab" else f"RAMBO+OCEAN {lab}", []).append(res.rollout(k))
    off = sorted({t for _, t, _, _ in panels if t != ABLATION_TASK})
    where = (f" Panels on {', '.join(off)}, not the paper's {ABLATION_TASK}." if off else "")
    roll = (f" Legend: each line's rollout statistics; {rollout_caption(stats)}"
            if any(r is not None for v in stats.values() for r in v) else "")
    caption = (f"Panels {', '.join(p[0] for p in panels)}: ablations, normalized score vs gradient steps; {BAND}."
               f" Paper: MOPO 2M steps, RAMBO 1M, 8 seeds.{where}{roll}{_identical_note(same)} {describe(res, used)}")
    return Plot("figure3", "Figure 3: ablations", fig, caption)


def _samples(res: SuiteResults, run_id: str) -> pd.DataFrame | None:
    path = res.samples_file(run_id)
    return read_samples(path) if path.exists() else None


def _coverage_pair(res: SuiteResults) -> tuple[str, str, pd.Series, pd.Series] | None:
    """(task, algo, base run row, OCEAN run row) of the same seed with samples: the paper's task and
    MOPO first."""
    present = set(res.runs["key"])
    tasks = sorted(task_order(k.task for k in present), key=lambda t: t != ABLATION_TASK)
    for task in tasks:
        for algo in sorted(ALGO_LABELS, key=lambda a: a != "mopo"):
            base = CellKey(task, algo, "mbpo", *DEFAULTS.values())
            ocean = CellKey(task, algo, "ocean", *DEFAULTS.values())
            if base not in present or ocean not in present:
                continue
            b, o = res.cell(base), res.cell(ocean)
            for seed in sorted(set(b["seed"]) & set(o["seed"])):
                rb, ro = b[b["seed"] == seed].iloc[0], o[o["seed"] == seed].iloc[0]
                if res.samples_file(rb["run_id"]).exists() and res.samples_file(ro["run_id"]).exists():
                    return task, algo, rb, ro
    return None


def _plugin_runs(res: SuiteResults, task: str, seed: int) -> list[pd.Series]:
    """The runs of ``seed`` on ``task`` with samples whose cell uses a plugin (an algo or a rollout that
    ocean-bench does not build in), in method order: the coverage figure draws them beside the pair."""
    from ocean_bench.config import ALGOS, ROLLOUTS

    out = []
    for key in sorted({k for k in res.runs["key"] if k.task == task}, key=method_sort):
        if key.algo.split(" ")[0] in ALGOS and key.rollout.split(" ")[0] in (*ROLLOUTS, "none"):
            continue
        cell = res.cell(key)
        rows = cell[cell["seed"] == seed]
        if len(rows) and res.samples_file(rows.iloc[0]["run_id"]).exists():
            out.append(rows.iloc[0])
    return out


def pca_fit(states: np.ndarray, k: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PCA of (N, D) states after standardising each dimension: (mean (D,), scale (D,),
    components (k, D), explained variance ratio (k,))."""
    mu = states.mean(axis=0)
    scale = states.std(axis=0)
    scale[scale < 1e-8] = 1.0
    z = (states - mu) / scale
    _, s, vt = np.linalg.svd(z, full_matrices=False)
    var = s**2
    comps = vt[:k]
    comps = comps * np.where(comps[np.arange(len(comps)), np.abs(comps).argmax(axis=1)] < 0, -1, 1)[:, None]
    return mu, scale, comps, var[:k] / var.sum()


class DensityRegion:
    """A smoothed 2-D histogram of (N, 2) points over the box [lo, hi] and its highest-density regions."""

    BINS = 80

    def __init__(self, points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        from scipy.ndimage import gaussian_filter

        self.xe = np.linspace(lo[0], hi[0], self.BINS + 1)
        self.ye = np.linspace(lo[1], hi[1], self.BINS + 1)
        h, _, _ = np.histogram2d(points[:, 0], points[:, 1], bins=[self.xe, self.ye])
        self.density = gaussian_filter(h, 1.5)  # (BINS, BINS), x first
        self.xc, self.yc = (self.xe[:-1] + self.xe[1:]) / 2, (self.ye[:-1] + self.ye[1:]) / 2

    def level(self, mass: float) -> float:
        """The density above which the bins hold ``mass`` of the total."""
        d = np.sort(self.density.ravel())[::-1]
        return float(d[np.searchsorted(np.cumsum(d) / d.sum(), mass)])

    def outside(self, points: np.ndarray, mass: float) -> np.ndarray:
        """(M, 2) -> (M,) bool: the point lies outside the ``mass`` region (or outside the box)."""
        i = np.searchsorted(self.xe, points[:, 0]) - 1
        j = np.searchsorted(self.ye, points[:, 1]) - 1
        inside_box = (i >= 0) & (i < self.BINS) & (j >= 0) & (j < self.BINS)
        dens = np.zeros(len(points))
        dens[inside_box] = self.density[i[inside_box], j[inside_box]]
        return dens < self.level(mass)


def coverage(res: SuiteResults, warn=None) -> Plot | None:
    """Dataset states vs model-buffer states of the base rollout (mbpo) and of OCEAN, projected on the
    first two principal components of the dataset states (standardised), one seed, one task. None when no
    pair has samples, or when a samples file of the pair is damaged: ``warn(line)`` and the report's
    notes name it."""
    pair = _coverage_pair(res)
    if pair is None:
        return None
    task, algo, rb, ro = pair
    extras = _plugin_runs(res, task, int(rb["seed"]))
    try:
        sb, so = _samples(res, rb["run_id"]), _samples(res, ro["run_id"])
        sx = [_samples(res, r["run_id"]) for r in extras]
    except DamagedRun as exc:
        line = f"{exc}; the coverage figure is left out"
        res.notes.append(line)
        if warn is not None:
            warn(line)
        return None
    obs = [c for c in sb.columns if c.startswith("obs_")]
    data = sb.loc[sb["kind"] == "dataset", obs].to_numpy(float)
    mu, scale, comps, ratio = pca_fit(data)

    def proj(df: pd.DataFrame, kind: str) -> np.ndarray:
        return ((df.loc[df["kind"] == kind, obs].to_numpy(float) - mu) / scale) @ comps.T

    d2, b2, o2 = proj(sb, "dataset"), proj(sb, "model"), proj(so, "model")
    x2 = [proj(df, "model") for df in sx]
    allp = np.concatenate([d2, b2, o2, *x2])
    lo, hi = np.percentile(allp, 0.5, axis=0), np.percentile(allp, 99.5, axis=0)
    pad = 0.05 * (hi - lo)
    region = DensityRegion(d2, lo - pad, hi + pad)
    fig = Figure(figsize=(5.2 * (2 + len(extras)), 4.6), layout="constrained")
    label = ALGO_LABELS[algo]
    outside = []
    panels = [(b2, f"{label} (mbpo rollouts)", ROLLOUT_COLORS["mbpo"]), (o2, f"{label}+OCEAN", ROLLOUT_COLORS["ocean"]),
              *((pts, r["key"].method(), CYCLE[(3 + i) % len(CYCLE)]) for i, (pts, r) in enumerate(zip(x2, extras)))]
    for i, (pts, name, color) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1)
        ax.scatter(d2[:, 0], d2[:, 1], s=3, c="#9a9a9a", alpha=0.35, lw=0, label=f"dataset ({len(d2)})",
                   rasterized=True)
        ax.scatter(pts[:, 0], pts[:, 1], s=3, c=color, alpha=0.5, lw=0, label=f"model buffer ({len(pts)})",
                   rasterized=True)
        ax.contour(region.xc, region.yc, region.density.T, levels=[region.level(0.9), region.level(0.5)],
                   colors=["#222222", "#222222"], linewidths=[0.9, 0.9], linestyles=["--", "-"])
        frac = float(np.mean(region.outside(pts, 0.9)))
        outside.append(frac)
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
        ax.set_title(f"{name}, seed {int(rb['seed'])}\n{100 * frac:.0f}% of model states outside the dataset's "
                     f"90% region", fontsize=9)
        ax.set_xlabel(f"PC1 ({100 * ratio[0]:.0f}% of dataset variance)")
        ax.set_ylabel(f"PC2 ({100 * ratio[1]:.0f}%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, markerscale=3, loc="best")
    caption = (f"{task}, Figures 1-2 analogue: dataset states (grey) and states of the final "
               f"model buffer, left {label} with its own policy's rollouts (mbpo), right {label}+OCEAN, same seed; "
               f"projected on the first two principal components of the dataset states (each dimension "
               f"standardised by the dataset's mean and std; axes clipped to the 0.5-99.5 percentiles). Contours: "
               f"the smallest regions holding 50% (solid) and 90% (dashed) of the dataset states in this projection "
               f"(histogram density, 80x80 bins, Gaussian smoothing 1.5 bins); outside the 90% region: "
               f"{100 * outside[0]:.0f}% ({label}) and {100 * outside[1]:.0f}% ({label}+OCEAN) of model states. "
               f"Runs {rb['run_id']} and {ro['run_id']}. "
               + (" Then the plugin methods, same task and seed: " + "; ".join(
                   f"{r['key'].method()} ({100 * f:.0f}% outside, run {r['run_id']})"
                   for r, f in zip(extras, outside[2:])) + ". " if extras else "")
               + f"{describe(res, [rb['key'], ro['key'], *(r['key'] for r in extras)])}")
    return Plot("coverage", "Where rollouts go", fig, caption)


def aggregate_plot(aggs: list[MethodAggregate], caption: str) -> Plot:
    """IQM and mean per method with their intervals (horizontal bars)."""
    fig = Figure(figsize=(10, 0.5 * len(aggs) + 1.6), layout="constrained")
    y = np.arange(len(aggs))[::-1]
    for i, metric in enumerate(("iqm", "mean")):
        ax = fig.add_subplot(1, 2, i + 1)
        for j, a in enumerate(aggs):
            iv = getattr(a, metric)
            color = CYCLE[j % len(CYCLE)]
            ax.plot([iv.lo, iv.hi], [y[j], y[j]], color=color, lw=6, alpha=0.45, solid_capstyle="butt")
            ax.plot([iv.point], [y[j]], "|", color="black", ms=14, mew=2)
        ax.set_ylim(-0.6, len(aggs) - 0.4)
        ax.set_yticks(y)
        ax.set_yticklabels([a.method for a in aggs] if i == 0 else [])
        ax.set_title("IQM" if metric == "iqm" else "Mean", fontsize=10)
        ax.set_xlabel("normalized score")
        ax.grid(axis="x", alpha=0.3)
    if all(getattr(a, m).lo == getattr(a, m).hi for a in aggs for m in ("iqm", "mean")):
        fig.suptitle("every interval has zero width: one seed per cell, nothing to resample", fontsize=8)
    return Plot("aggregates", "Aggregate scores", fig, caption)
