"""The paper's Figure 1 from the store: where the trained policy, uniform random actions and OCEAN's
exploration go in a maze run's own dynamics model (the rollouts of
:mod:`ocean_bench.rollout.figure`, ``<suite>/_rollouts/<run_id>.parquet``).

Three panels on the maze's x-y plane (walls, a grey scatter of dataset states, one seed's rollouts)
and a table per policy, each number the mean over seeds with a 95% percentile bootstrap interval
over seeds:

- squares: the share of the 0.25-m squares the point mass can reach (:func:`ocean_bench.maze.reachable_squares`)
  that some predicted state of the seed's rollouts falls in;
- goal arm, bridge, opposite arm: the shares of predicted states in the goal's row of cells (1, 1)-(1, 3),
  the bridge cell (2, 3) and the opposite row (3, 1)-(3, 3);
- outside: the share of predicted states inside a wall or off the map (where the model leaves the world).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ocean_bench import maze
from ocean_bench.report.figures import Plot
from ocean_bench.report.formats import Entry, Grid
from ocean_bench.report.provenance import describe
from ocean_bench.report.results import SuiteResults
from ocean_bench.report.stats import mean, stratified_bootstrap
from ocean_bench.store import DamagedRun, read_rollouts, rollouts_path

#: the panels, left to right: rollout kind -> label
PANELS = {"policy": "MOPO's policy (paper, left)", "random": "uniform random actions (paper, right)",
          "ocean": "MOPO+OCEAN's exploration (not in the paper)"}
COLORS = {"policy": "#1f77b4", "random": "#d62728", "ocean": "#2ca02c"}
METRICS = ("squares", "goal_arm", "bridge", "opposite_arm", "outside")
HEADERS = {"squares": "reachable 0.25-m squares visited", "goal_arm": "goal arm", "bridge": "bridge cell",
           "opposite_arm": "opposite arm", "outside": "in walls / off the map"}


def maze_runs(res: SuiteResults) -> pd.DataFrame:
    """The runs of ``res`` on a maze task (rows of ``res.runs``)."""
    from ocean_bench.data.tasks import get_task

    keep = [get_task(k.task).env == "maze2d" for k in res.runs["key"]]
    return res.runs[keep].sort_values(["seed", "run_id"])


def metrics(xy: np.ndarray) -> dict[str, float]:
    """(N, 2) predicted positions -> :data:`METRICS` (shares in [0, 1])."""
    regions = maze.region_of(xy)
    out = {"squares": maze.square_coverage(xy[regions != "outside"])}
    for name in ("goal_arm", "bridge", "opposite_arm", "outside"):
        out[name] = float(np.mean(regions == name)) if len(xy) else float("nan")
    return out


def _rollouts(res: SuiteResults, runs: pd.DataFrame, warn) -> tuple[dict[str, pd.DataFrame], list[str]]:
    """(run_id -> its rollouts, for the runs with a readable file of finite positions; a line per run left
    out). A run whose config asks for Figure 1's rollouts (``rollout.figure_horizon``) and has no file, a
    file that does not read, and one with non-finite positions are each named in the report's notes (and
    ``warn``) and left out of every number."""
    from ocean_bench.store import read_manifest

    out, left_out = {}, []
    seed_of = dict(zip(runs["run_id"], runs["seed"], strict=True))

    def leave_out(rid: str, why: str) -> None:
        seed = int(seed_of[rid])
        left_out.append(f"seed {seed} ({why})")
        line = f"Figure 1 leaves out seed {seed} ({rid}): {why}"
        res.notes.append(line)
        if warn is not None:
            warn(line)

    paths = {rid: rollouts_path(res.root, res.suite, rid) for rid in runs["run_id"]}
    some = any(p.exists() for p in paths.values())
    for rid, path in paths.items():
        if not path.exists():
            try:
                config = (read_manifest(res.root, res.suite, rid) or {}).get("config")
            except DamagedRun:
                config = None
            # its config says whether it records them; without one, its companions' files do
            asked = (config.get("rollout") or {}).get("figure_horizon") is not None if isinstance(config, dict) \
                else some
            if asked:
                leave_out(rid, f"its rollouts file {path} is missing")
            continue
        try:
            df = read_rollouts(path)
        except DamagedRun as exc:
            leave_out(rid, str(exc))
            continue
        bad = int((~np.isfinite(df[["obs_0", "obs_1"]].to_numpy(float))).any(axis=1).sum())
        if bad:
            leave_out(rid, f"its rollouts file {path} holds {bad} of {len(df)} rows with non-finite positions")
            continue
        out[rid] = df
    return out, left_out


def _interval_text(values: list[float]) -> str:
    x = np.asarray([v for v in values if np.isfinite(v)], float)
    if not x.size:
        return "—"
    if x.size == 1:
        return f"{x[0]:.2f} [1 seed]"
    iv = stratified_bootstrap([x], mean)
    return f"{iv.point:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]"


def _draw_maze(ax) -> None:
    for w, h in maze.cells("wall"):
        ax.add_patch(Rectangle((h - 0.7, w - 0.7), 1.0, 1.0, facecolor="#d9c7a7", edgecolor="none", zorder=0))
    ax.plot([maze.GOAL[1]], [maze.GOAL[0]], marker="*", ms=12, color="gold", mec="black", zorder=5, ls="none")
    rows, cols = len(maze.U_MAZE), len(maze.U_MAZE[0])
    ax.set_xlim(-0.7, cols - 0.7)
    ax.set_ylim(rows - 0.7, -0.7)  # rows top to bottom, as the map is written
    ax.set_aspect("equal")
    ax.set_xlabel("y (map column)")
    ax.set_ylabel("x (map row)")


def figure1(res: SuiteResults, warn=None) -> tuple[Plot | None, Grid | None]:
    """(the three panels, the table), or (None, None) when no maze run of ``res`` has rollouts."""
    runs = maze_runs(res)
    if runs.empty:
        return None, None
    data, left_out = _rollouts(res, runs, warn)
    if not data:
        if left_out:
            res.notes.append(f"Figure 1 is not drawn: none of the maze runs has a usable rollouts file (left out: "
                             f"{'; '.join(left_out)})")
        return None, None
    rids = [r for r in runs["run_id"] if r in data]
    per_run = {rid: {kind: metrics(df.loc[df["kind"] == kind, ["obs_0", "obs_1"]].to_numpy(float))
                     for kind in ("dataset", *PANELS)} for rid, df in data.items()}
    first = data[rids[0]]
    horizon = int(first.loc[first["kind"] == "policy", "step"].max())
    starts = int((first["kind"] == "start").sum())
    task = runs.iloc[0]["key"].task
    seed0 = int(runs.set_index("run_id").loc[rids[0], "seed"])

    fig = Figure(figsize=(13.5, 4.8), layout="constrained")
    ds = first.loc[first["kind"] == "dataset", ["obs_0", "obs_1"]].to_numpy(float)
    for i, (kind, label) in enumerate(PANELS.items()):
        ax = fig.add_subplot(1, 3, i + 1)
        _draw_maze(ax)
        ax.scatter(ds[:, 1], ds[:, 0], s=3, c="#9a9a9a", alpha=0.4, lw=0, label=f"dataset ({len(ds)})",
                   rasterized=True, zorder=1)
        pts = first.loc[first["kind"] == kind, ["obs_0", "obs_1"]].to_numpy(float)
        ax.scatter(pts[:, 1], pts[:, 0], s=2, c=COLORS[kind], alpha=0.35, lw=0, label=f"rollout states ({len(pts)})",
                   rasterized=True, zorder=2)
        m = per_run[rids[0]][kind]
        ax.set_title(f"{label}\nseed {seed0}: {100 * m['squares']:.0f}% of squares, "
                     f"{100 * m['goal_arm']:.0f}% in the goal arm", fontsize=9)
        ax.legend(fontsize=7, markerscale=3, loc="lower left")

    labels = {"dataset": f"dataset states ({len(ds)} per seed)", **PANELS}
    rows = [[Entry(labels[kind])] + [Entry(_interval_text([per_run[r][kind][m] for r in rids])) for m in METRICS]
            for kind in ("dataset", *PANELS)]
    scale = (f"{task}, {len(rids)} seed{'s' if len(rids) > 1 else ''} ({', '.join(rids)})"
             + (f", left out of every number: {'; '.join(left_out)}" if left_out else "")
             + f"; rollouts of H = {horizon} steps from N = {starts} dataset states in each run's own dynamics model")
    grid = Grid(name="fig1", title="Figure 1: where rollouts go in the maze",
                header=["states", *(HEADERS[m] for m in METRICS)], rows=rows,
                caption=(f"Shares of each seed's predicted states (rollout rows) and of its dataset sample, mean over "
                         f"seeds [95% bootstrap interval over seeds]. {scale}. Squares: of the "
                         f"{len(maze.reachable_squares())} 0.25-m squares the point mass can reach; arms: the goal's "
                         f"row of cells (1, 1)-(1, 3), the bridge cell (2, 3), the opposite row (3, 1)-(3, 3); in "
                         f"walls / off the map: where the model leaves the world. "
                         f"{describe(res, list(dict.fromkeys(runs['key'])))}"))
    caption = (f"The paper's Figure 1 on {scale}: the seed-{seed0} run's rollouts (colour) over dataset states "
               f"(grey) and the walls (tan; the star is the goal (1, 1)), with its trained policy, with uniform "
               f"random actions and with OCEAN's rule (exploration, selection, truncation). Numbers over all "
               f"seeds in the Figure 1 table.")
    return Plot("fig1", "Figure 1: MOPO's policy vs random actions in the model", fig, caption), grid
