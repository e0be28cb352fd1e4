"""``ocean-bench bench``: this machine's update rates, kept for dry runs."""

from __future__ import annotations

import typer
from rich.markup import escape

from ocean_bench import OceanBenchError
from ocean_bench.cli.common import app, console, fail, warn

#: the largest ``bench --population`` (its networks are allocated at once)
MAX_BENCH_POPULATION = 1024


@app.command("bench")
def bench(
    seconds: float = typer.Option(0.7, help="Measuring time per item, in 5 windows whose median counts."),
    population: int = typer.Option(8, help="The population size measured beside P = 1 (CUDA: twice this)."),
    numerics: str = typer.Option("both", help="The numeric paths measured and kept: both | default | portable "
                                 "(the portable path in a child process on that path, at its one torch thread; the "
                                 "default path at this process's threads)."),
    compare_numerics: bool = typer.Option(False, "--compare-numerics", help="Measure the default and the portable "
                                          "path side by side, both at the portable path's one torch thread, and "
                                          "print each rate's portable/default ratio."),
) -> None:
    """Throughput on this machine (CPU, and CUDA when present): agent updates in seed-steps/s for a
    single seed and for a population (seeds batched in one process); OfflineRL-Kit's reference rates
    beside them (issue 10's measurement on a 2-core CPU, not this run's: no ratio is taken)."""
    import torch
    from rich.table import Table

    from ocean_bench.config import check_range
    from ocean_bench.estimate import HIGH_LOAD, REFERENCE, keep_rates, load_per_core, measured_rates_on, rates_path
    from ocean_bench.numerics import NUMERICS, PORTABLE_THREADS, check_cpu

    try:
        check_range("--seconds", seconds, "> 0")
        check_range("--population", population, f"[1, {MAX_BENCH_POPULATION}]")
        if numerics not in (*NUMERICS, "both"):
            raise OceanBenchError(f"unknown numerics {numerics!r}; allowed: {', '.join(NUMERICS)}, both")
        if numerics == "portable" or compare_numerics:
            check_cpu()
    except OceanBenchError as exc:
        fail(exc)
    paths = ["default", "portable"] if compare_numerics or numerics == "both" else [numerics]
    if numerics == "both" and not compare_numerics:
        try:
            check_cpu()
        except OceanBenchError as exc:  # this CPU cannot run the portable path: keep the default path's
            warn(f"{exc}: only the default path is measured")
            paths = ["default"]
    if compare_numerics or paths == ["portable"]:  # one thread count on both sides of a ratio
        torch.set_num_threads(PORTABLE_THREADS)
    threads = {"default": torch.get_num_threads(), "portable": PORTABLE_THREADS}
    columns = [("cpu", p, path) for p in (1, population) for path in paths]
    if torch.cuda.is_available():
        columns += [("cuda", 1, "default"), ("cuda", 2 * population, "default")]
    split = len({threads[path] for path in paths}) > 1  # each path at its own thread count
    at = ", ".join(f"{path} path at {threads[path]}" for path in paths) if split else str(torch.get_num_threads())
    table = Table(title=f"ocean-bench throughput (walker2d sizes, batch 256 per seed; torch {torch.__version__}, "
                        f"{at} CPU threads)")
    table.add_column("item")
    for dev, p, path in columns:
        table.add_column(f"{dev} P={p}" + (f" {path}" if len(paths) > 1 or path != "default" else ""))
        if compare_numerics and path == "portable":
            table.add_column(f"P={p} portable/default")
    table.add_column("OfflineRL-Kit (reference, 2-core CPU, one seed)")
    load = load_per_core()
    rates = {(d, p, path): measured_rates_on(path, d, seconds, population=p) for d, p, path in columns}
    load = max(load, load_per_core())
    kept, not_kept = None, None
    try:
        for (d, p, path), r in rates.items():
            kept = keep_rates(d, p, r, load, path, threads[path])
    except OSError as exc:  # a folder at the file's place, a read-only cache: the table still counts
        not_kept = f"{rates_path()} ({exc.strerror or type(exc).__name__})"
    labels = {"sac_steps_per_s": "SAC update, seed-steps/s",
              "sac_bf16_steps_per_s": "  same, bf16 hidden layers (opt-in: agent.precision)",
              "combo_steps_per_s": "COMBO update, seed-steps/s",
              "combo_bf16_steps_per_s": "  same, bf16 hidden layers (opt-in: agent.precision)",
              "cql_steps_per_s": "CQL update (model-free), seed-steps/s",
              "td3bc_steps_per_s": "TD3+BC update (model-free; actor every 2nd), seed-steps/s",
              "iql_steps_per_s": "IQL update (model-free), seed-steps/s",
              "dynamics_steps_per_s": "dynamics training step (7 members), steps/s",
              "dynamics_bf16_steps_per_s": "  same, bf16 matmuls (opt-in: dynamics.precision)",
              "model_rows_per_s": "model step + uncertainty (all 7 members), rows/s",
              "model_rows_bf16_per_s": "  same, bf16 matmuls (opt-in: rollout.model_precision)"}
    for key, label in labels.items():
        per_seed = key.endswith("_steps_per_s") and not key.startswith("dynamics")
        cells = []
        for d, p, path in columns:
            cells.append(f"{rates[(d, p, path)][key] * (p if per_seed else 1):,.0f}")
            if compare_numerics and path == "portable":
                cells.append(f"{rates[(d, p, path)][key] / rates[(d, p, 'default')][key]:.2f}")
        ref = REFERENCE.get(key.replace("_bf16", "")) if "bf16" not in key else None
        table.add_row(label, *cells, f"{ref:,.0f}" if ref else "")
    console.print(table)
    if not_kept:
        warn(f"cannot keep these rates in {not_kept}; dry runs measure their own (load {load:.2f} per core)")
    else:
        console.print(escape(f"kept in {kept} for `run suite --dry-run` ({at if split else 'at ' + at} torch "
                             f"threads; load {load:.2f} per core; other population sizes are scaled from these)"),
                      highlight=False)
    if load >= HIGH_LOAD:
        warn(f"the load was high ({load:.2f} per core): these rates are low; run `ocean-bench bench` again on "
              "an idle machine")

