"""``ocean-bench status``: where a suite's runs stand."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from ocean_bench import OceanBenchError
from ocean_bench.cli.common import app, cell_label, console, data_changed, fail, load_specs, warn


@app.command("status")
def status(
    suite: str = typer.Argument(..., help="Suite name or path."),
    profile: str = typer.Option(None),
    seeds: str = typer.Option(None),
    only: list[str] = typer.Option(None),
    results: Path = typer.Option(Path("results")),
    show_errors: bool = typer.Option(False, "--errors", help="After the table, each run that failed, was interrupted "
                                "or is damaged: its error, and for a failure the last frames of its traceback."),
) -> None:
    """Per cell of the suite: how many seeds are done / running / interrupted / failed / damaged / missing."""
    from rich.table import Table

    from ocean_bench.record import describe_mixed, distinct
    from ocean_bench.schedule import STATES, run_records, run_state

    try:
        s, specs, unusable = load_specs(suite, profile, seeds, only, reading=True)
    except OceanBenchError as exc:
        fail(exc)
    cells: dict[tuple, list] = {}
    records: dict[tuple, list] = {}
    for sp in specs:
        key = (sp.data.task, sp.agent.algo, sp.rollout_name, cell_label(sp))
        cells.setdefault(key, []).append(state := run_state(results, sp))
        if state.state == "done":
            records.setdefault(key, []).extend(run_records(results, sp))
    table = Table(title=escape(f"{s.name} [{s.profile} profile] in {results}"))
    for col in ("task", "algo", "rollout", "params", *STATES, "last error"):
        table.add_column(col)
    totals = dict.fromkeys(STATES, 0)
    for key, states in cells.items():
        n = {st: sum(r.state == st for r in states) for st in STATES}
        for st in STATES:
            totals[st] += n[st]
        errors = [r.error for r in states if r.error]
        table.add_row(*(escape(str(k)) for k in key), *(str(n[st]) if n[st] else "" for st in STATES),
                      escape(errors[-1]) if errors else "")
    broken: dict[tuple, list] = {}  # runs whose plugin cannot be used: no id, so no state to count
    for r in unusable:
        broken.setdefault((r.task, r.algo, r.rollout), []).append(r)
    for (task, algo, strat), runs in broken.items():
        table.add_row(escape(task), escape(algo), escape(strat), "", *([""] * len(STATES)), escape(runs[0].error))
    console.print(table)
    console.print(", ".join(f"{totals[st]} {st}" for st in STATES))
    if unusable:
        warn(f"{len(unusable)} run(s) of {len(broken)} cell(s) not read: their plugin cannot be used here (its "
             "problem is in their row); their files stay in the store, and `run suite` refuses the suite until "
             "the plugin imports")
    done = {r.run_id for states in cells.values() for r in states if r.state == "done"}
    for line in data_changed(results, [sp for sp in specs if sp.run_id in done]):
        warn(line)
    for states in cells.values():  # a done run with a file the report cannot use (its state samples)
        for r in states:
            if r.state == "done" and r.error:
                warn(r.error)
    for key, recs in records.items():
        if mixed := distinct(recs):
            warn(f"cell {' '.join(k for k in key if k)}: its done runs ran under different records "
                  f"({describe_mixed(mixed)}); a run id's numbers are bit-identical only under one record")
    if show_errors:
        _print_errors(results, specs, [r for states in cells.values() for r in states])


def _print_errors(results: Path, specs: list, states: list) -> None:
    """``status --errors``: per run that failed, was interrupted or is damaged, its error line and, for a
    failure, the traceback its manifest kept."""
    from ocean_bench.store import DamagedRun, read_manifest

    by_id = {sp.run_id: sp for sp in specs}
    bad = [r for r in states if r.state in ("failed", "interrupted", "damaged")]
    if not bad:
        console.print("no run failed, was interrupted or is damaged")
    for r in bad:
        console.print(escape(f"\n{r.state} {r.run_id}: {r.error or ''}"), highlight=False, soft_wrap=True)
        try:
            tb = (read_manifest(results, by_id[r.run_id].suite, r.run_id) or {}).get("traceback")
        except (DamagedRun, OceanBenchError):
            tb = None
        if isinstance(tb, str) and tb.strip():
            console.print(escape(tb.rstrip()), highlight=False, soft_wrap=True)

