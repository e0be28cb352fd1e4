"""``ocean-bench regress``: a suite's final scores against a baseline."""

from __future__ import annotations

import math
import shlex
from pathlib import Path

import typer
from rich.markup import escape

from ocean_bench import OceanBenchError
from ocean_bench.cli.common import app, console, fail, load_specs, warn


@app.command("regress")
def regress(
    suite: str = typer.Argument(..., help="Suite name or path (its runs are compared)."),
    baseline: Path = typer.Option(..., help="Baseline Parquet file, e.g. baselines/ci.parquet."),
    results: Path = typer.Option(Path("results")),
    profile: str = typer.Option(None),
    seeds: str = typer.Option(None),
    only: list[str] = typer.Option(None, help="Judge only runs matching key=value (task=, algo=, rollout=...; "
                                              "a key given twice: either value); with --update-baseline: "
                                              "the baseline of those runs."),
    abs_floor: float = typer.Option(2.0, help="Smallest tolerance, in normalized score points."),
    alpha: float = typer.Option(0.05, help="Two-sided level of the Welch interval on the difference of means."),
    junit: Path = typer.Option(None, help="Also write a JUnit XML report here."),
    update_baseline: bool = typer.Option(False, "--update-baseline", help="Write the baseline from current results."),
) -> None:
    """Compare the suite's final scores with a baseline. Exit 0: every cell within tolerance; 1: a cell's
    verdict is not ok; 2: a usage error, or a file it could not read (the baseline, a damaged run)."""
    import pandas as pd
    from rich.table import Table

    from ocean_bench import regress as rg
    from ocean_bench.config import check_range
    from ocean_bench.store import DamagedRun, read_run, run_path

    try:
        check_range("--abs-floor", abs_floor, ">= 0")
        check_range("--alpha", alpha, "(0, 1)")
        s, specs, unusable = load_specs(suite, profile, seeds, only, reading=True)
        frames, missing, damaged = [], 0, []
        for sp in specs:
            f = run_path(results, sp.suite, sp.run_id)
            if not f.exists():
                missing += 1
                continue
            try:
                frames.append(read_run(f))
            except DamagedRun as exc:
                damaged.append(sp.run_id)
                warn(f"{exc}; left out")
        current = rg.final_scores(pd.concat(frames) if frames else pd.DataFrame())
        configs = {sp.run_id: sp.hashed_config() for sp in specs}  # a run file is of its id's spec
        current[rg.CONFIG] = current["run_id"].map(configs)
        if update_baseline:
            if unusable:
                raise OceanBenchError(f"{len(unusable)} run(s) of suite {s.name} use a plugin that cannot be used "
                                      f"here ({unusable[0].error}); a baseline holds every run of the suite")
            if missing or damaged:
                raise OceanBenchError(f"{missing + len(damaged)} of {len(specs)} runs of suite {s.name} have no "
                                      f"readable results in {results}; run the suite first")
            _write_out(baseline, "baseline", lambda: rg.write_baseline(current, baseline))
            console.print(escape(f"baseline {baseline}: {len(current)} runs in {current.groupby(rg.CELL).ngroups} "
                                 f"cells"))
            return
        base = rg.read_baseline(baseline)
        ours = rg.baseline_cells(base, {rg.cell_of(sp) for sp in specs})
        blocked = rg.unusable_cells(base, unusable)
        if ours.empty and blocked.empty and not only:  # another suite's baseline: every cell would read as missing
            raise OceanBenchError(f"baseline {baseline} has no cell of suite {s.name}: its runs are of profile "
                                  f"{', '.join(sorted(base['profile'].astype(str).unique()))} on "
                                  f"{', '.join(sorted(base['task'].astype(str).unique()))}; pass suite {s.name}'s "
                                  "own baseline")
        if only:  # judge the baseline's cells that --only selects
            base = pd.concat([ours, blocked])
    except OceanBenchError as exc:
        fail(exc)
    verdicts = rg.mark_unusable(rg.compare(base, current, abs_floor=abs_floor, alpha=alpha), unusable)
    if not verdicts:
        fail(OceanBenchError(f"baseline {baseline} has no cell to judge" +
                              (f" among the runs --only {' '.join(only)} selects" if only else "")))
    if junit is not None:
        try:
            _write_out(junit, "JUnit report", lambda: (junit.parent.mkdir(parents=True, exist_ok=True),
                                                       junit.write_text(rg.junit_xml(verdicts, s.name))))
        except OceanBenchError as exc:
            fail(exc)
    modes = {v.mode for v in verdicts}
    rule = {"exact": "exact where the runs have the baseline's record",
            "statistical": f"max({abs_floor}, Welch {1 - alpha:.0%})" + (" elsewhere" if len(modes) > 1 else "")}
    table = Table(title=escape(f"regress {s.name} vs {baseline} (tolerance: "
                               + "; ".join(rule[m] for m in sorted(modes)) + ")"))
    # the explored fraction (baseline -> current) only where a cell's rollouts explore
    explored = any(v.explored_baseline > 0 or v.explored_current > 0 for v in verdicts)
    for col in ("cell", "seeds", "baseline", "current", "delta", "tolerance", *(["explored"] * explored), "verdict"):
        table.add_column(col)
    colour = {"ok": "green", "improved": "yellow", "config changed": "yellow"}
    for v in verdicts:
        # a statistical cell's why (its records) is summed up below the table
        shown = v.why and (v.mode == "exact" or v.verdict in (rg.UNUSABLE, "config changed"))
        frac = "" if math.isnan(v.explored_baseline) else f"{v.explored_baseline:.2f}>{v.explored_current:.2f}"
        table.add_row(escape(v.label()), f"{v.n_current}/{v.n_baseline}", f"{v.baseline_mean:.2f}",
                      f"{v.current_mean:.2f}", f"{v.delta:+.2f}",
                      "exact" if v.mode == "exact" else f"{v.tolerance:.2f}", *([frac] * explored),
                      f"[{colour.get(v.verdict, 'red')}]{escape(v.verdict)}[/]"
                      + (escape(f" ({v.why})") if shown else ""))
    console.print(table)
    bad = [v for v in verdicts if not v.ok]
    missing = sum(v.verdict == "missing" for v in verdicts)
    blocked = sum(v.verdict == rg.UNUSABLE for v in verdicts)
    exact = sum(v.mode == "exact" and v.verdict not in ("missing", rg.UNUSABLE) for v in verdicts)
    console.print(f"{len(verdicts) - len(bad)} of {len(verdicts)} cells within tolerance ({exact} judged exactly, "
                  f"{len(verdicts) - exact - missing - blocked} by the statistical tolerance"
                  + (f", {missing} missing: not judged" if missing else "")
                  + (f", {blocked} not judged: their plugin cannot be used here" if blocked else "") + ")")
    whys = {}
    for v in verdicts:
        if v.mode == "statistical" and v.why and v.verdict not in ("missing", rg.UNUSABLE, "config changed"):
            whys.setdefault(v.why, []).append(v)
    for why, cells in whys.items():
        console.print(escape(f"statistical, not exact, for {len(cells)} cell(s): {why}"))
    if damaged:
        fail(OceanBenchError(f"{len(damaged)} run file(s) of suite {s.name} could not be read (named above); "
                              f"no verdict on them: rerun `ocean-bench run suite {shlex.quote(suite)}` to retrain "
                              "them"))
    if bad:
        raise typer.Exit(1)


def _write_out(path: Path, what: str, write) -> None:
    """``write()``, with an unwritable ``path`` turned into one line naming it."""
    try:
        write()
    except OSError as exc:
        raise OceanBenchError(f"cannot write the {what} {path} ({exc.strerror or type(exc).__name__})") from None

