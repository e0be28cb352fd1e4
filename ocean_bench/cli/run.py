"""``ocean-bench run``: train one run, or every run of a suite (its dry run: the matrix and its cost)."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shlex
import signal
import sys
from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from ocean_bench import OceanBenchError
from ocean_bench.cli.common import (
    NUMERICS_HELP,
    app,
    cell_label,
    console,
    data_changed,
    fail,
    load_specs,
    plugin_params,
    warn,
)

run_app = typer.Typer(help="Train runs.", no_args_is_help=True)
app.add_typer(run_app, name="run")


def _number_or(value: str, word: str, name: str) -> float | str:
    if value == word:
        return value
    try:
        return float(value)
    except ValueError:
        raise OceanBenchError(f"--{name} must be a number or '{word}', got {value!r}") from None


@run_app.command("single")
def run_single(
    task: str = typer.Option("hopper-random-v2", help="D4RL task name (e.g. hopper-medium-replay-v2) or Minari "
                                                      "dataset id (e.g. mujoco/hopper/simple-v0)."),
    algo: str = typer.Option("mopo", help="Base algorithm, or an installed agent plugin (`ocean-bench plugins`)."),
    rollout: str = typer.Option("mbpo", help="Rollout strategy: mbpo | ocean | noise | truncation, or an "
                                             "installed rollout plugin (`ocean-bench plugins`)."),
    seed: int = typer.Option(0),
    profile: str = typer.Option("smoke", help="paper | mini | evidence | smoke | ci | test."),
    source: str = typer.Option(None, help="Data source: builtin | d4rl | minari | auto (default: minari for a "
                                          "Minari dataset id, else builtin)."),
    delta: str = typer.Option("0.5", help="Exploration noise std delta, or 'random'."),
    u_t: str = typer.Option("mean", "--u-t", help="State-evaluation threshold u_T, or 'mean'."),
    selection: str = typer.Option("min", help="min | median | random."),
    estimator: str = typer.Option("max_aleatoric", help="max_aleatoric | max_pairwise_diff | ensemble_std."),
    lam: float = typer.Option(1.0, "--lambda", help="Truncation coefficient lambda (threshold lambda * u_max)."),
    n: int = typer.Option(10, "--n-explore", help="Exploration actions per state."),
    noise_centre: str = typer.Option("sample", help="What exploration noise is added to: sample (a fresh "
                                     "pi(.|s) draw, the paper's pi^e) | mean (the deterministic action)."),
    uncertainty_scope: str = typer.Option("all", help="Members the estimators see: all (the paper, "
                                          "OfflineRL-Kit) | elites (elites' next-state heads only)."),
    model_precision: str = typer.Option("fp32", help="Ensemble forward in rollouts: fp32 | bf16 (opt-in, faster)."),
    dynamics_precision: str = typer.Option("fp32", help="Matmuls of dynamics training: fp32 | bf16 (opt-in, "
                                                        "faster)."),
    agent_precision: str = typer.Option("fp32", help="Hidden layers of the actor and critics: fp32 | bf16 "
                                                     "(opt-in, faster at one thread)."),
    steps: int = typer.Option(None, help="Override the profile's gradient steps."),
    rollout_length: int = typer.Option(None, help="Override the per-task rollout length."),
    penalty_coef: float = typer.Option(None, help="Override the per-task MOPO penalty coefficient."),
    results: Path = typer.Option(Path("results"), help="Results root."),
    device: str = typer.Option("cpu"),
    numerics: str = typer.Option("default", help=NUMERICS_HELP),
    rollout_param: list[str] = typer.Option(None, metavar="KEY=VALUE", help="A parameter of the rollout "
                                            "plugin (repeatable), e.g. quantile=0.3."),
    agent_param: list[str] = typer.Option(None, metavar="KEY=VALUE", help="A parameter of the agent plugin "
                                          "(repeatable)."),
) -> None:
    """Train one run and write results/<suite>/runs/<run_id>.parquet."""
    from ocean_bench import numerics as num

    try:
        num.apply(numerics)  # before torch loads
    except OceanBenchError as exc:
        fail(exc)
    from ocean_bench.config import AgentConfig, DataSpec, DynamicsConfig, RolloutConfig, RunSpec, override
    from ocean_bench.data.tasks import is_minari_id
    from ocean_bench.profiles import apply_profile
    from ocean_bench.schedule import sigterm_as_interrupt
    from ocean_bench.store import check_writable
    from ocean_bench.suites import resolve_sources
    from ocean_bench.train import run

    if source is None:
        source = "minari" if is_minari_id(task) else "builtin"
    try:
        spec = RunSpec(
            data=DataSpec(task=task, source=source),
            dynamics=DynamicsConfig(precision=dynamics_precision),
            agent=AgentConfig(algo=algo, rollout_length=rollout_length, penalty_coef=penalty_coef,
                              precision=agent_precision,
                              params=plugin_params("agent", algo, agent_param or [])),
            rollout=RolloutConfig(strategy=rollout, params=plugin_params("rollout", rollout, rollout_param or []),
                                  n=n, delta=_number_or(delta, "random", "delta"),
                                  u_T=_number_or(u_t, "mean", "u-t"), selection=selection, estimator=estimator,
                                  lam=lam, model_precision=model_precision, noise_centre=noise_centre,
                                  uncertainty_scope=uncertainty_scope),
            seed=seed, device=device, numerics=numerics)
        spec = override(apply_profile(spec, profile), total_steps=steps)
        (spec,) = resolve_sources([spec])
        check_data([spec])
        check_writable(results, spec.suite)
    except OceanBenchError as exc:
        fail(exc)
    console.print(f"[bold]{spec.run_id}[/]  " + escape(f"task={task} algo={algo} rollout={spec.rollout_name} "
                                                          f"profile={profile}"))
    console.print(escape(settings_line(spec)), highlight=False, soft_wrap=True)
    if numerics == "portable":
        import torch

        torch.set_num_threads(num.PORTABLE_THREADS)
    columns = [TextColumn("{task.description:<9}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TimeRemainingColumn()]
    with Progress(*columns, console=console, disable=not sys.stdout.isatty()) as bar:
        tasks: dict[str, int] = {}

        def progress(phase: str, done: int, total: int) -> None:
            if phase not in tasks:
                tasks[phase] = bar.add_task(phase, total=total or None)
            bar.update(tasks[phase], completed=done, total=total or None)

        previous = signal.signal(signal.SIGTERM, sigterm_as_interrupt)  # `kill <pid>` stops it as Ctrl-C does
        try:
            df = run(spec, results, progress)
        except OceanBenchError as exc:
            fail(exc)
        except KeyboardInterrupt:
            print(f"interrupted: {spec.run_id} keeps its last checkpoint; the same `run single` resumes it",
                  file=sys.stderr, flush=True)
            raise typer.Exit(130) from None
        finally:
            signal.signal(signal.SIGTERM, previous)
    last = df.iloc[-1]
    console.print(
        f"done {spec.run_id}: normalized score {last.normalized_score_mean:.1f} "
        f"(std {last.normalized_score_std:.1f}, {int(last.eval_episodes)} episodes) after {int(last.step)} steps, "
        f"{last.wall_time_s:.0f}s -> {results / spec.suite / 'runs' / (spec.run_id + '.parquet')}")


#: the most Ray workers and CPUs per task (a cluster's cores are not this machine's)
MAX_RAY_WORKERS = 4096


def check_machine_bounds(backend: str, workers: int, threads: int | None) -> None:
    """``--workers`` and ``--threads`` in [1, this machine's cores] for the local backend (a run at
    9999 threads did not finish a 20-second run in 240 s); for Ray, in [1, 4096]."""
    cores = os.cpu_count() or 1
    top, what = (cores, "this machine's cores") if backend == "local" else (MAX_RAY_WORKERS, "the Ray bound")
    for name, value in (("--workers", workers), ("--threads", threads)):
        if value is not None and not 1 <= value <= top:
            raise OceanBenchError(f"{name} must be in [1, {top}] ({what}), got {value}")


def check_data(specs) -> None:
    """One-line error, before anything is written, when a Minari dataset the specs read is absent or unusable,
    or a D4RL file that is there has a layout (keys, shapes; a maze file's ``infos/*``) not its task's (a
    missing D4RL file fails its own run, as before)."""
    from ocean_bench.data import check_minari_data
    from ocean_bench.data.d4rl import check_d4rl_file, d4rl_path
    from ocean_bench.data.tasks import get_task

    for task in sorted({sp.data.task for sp in specs if sp.data.source == "minari"}):
        get_task(task)  # an unknown or unsupported id, before its data are looked for
        check_minari_data(task)
    for task in sorted({sp.data.task for sp in specs if sp.data.source == "d4rl"}):
        if d4rl_path(task).exists():
            check_d4rl_file(d4rl_path(task), task)


def settings_line(spec) -> str:
    """The per-task settings of ``spec`` and where they come from, e.g. ``mujoco/hopper/simple-v0 mopo:
    rollout_length 5, penalty_coef 5.0 (OfflineRL-Kit's hopper-medium-v2 row)``."""
    from ocean_bench.train import resolved_settings

    st = resolved_settings(spec)
    keys = [k for k in ("rollout_length", "penalty_coef", "cql_weight", "adv_weight")
            if k in st and not (k == "rollout_length" and st[k] == 0)]  # model-free: nothing rolled out
    if not keys:
        return f"{spec.data.task} {spec.agent.algo}: no per-task settings"
    a = spec.agent
    given = {"rollout_length": a.rollout_length, "penalty_coef": a.penalty_coef, "cql_weight": a.cql_weight,
             "adv_weight": a.adv_weight}
    src = st.get("hparams_from")
    from ocean_bench.data.tasks import is_maze

    who = "ocean-bench's (not given by the paper)" if src and is_maze(src) else "OfflineRL-Kit's"
    where = (f"{who} {src} row" if src else "the algorithm's default")
    given_keys = [k for k in keys if given.get(k) is not None]
    if given_keys:
        where += f"; {', '.join(given_keys)} set by the run"
    return f"{spec.data.task} {a.algo}: " + ", ".join(f"{k} {st[k]}" for k in keys) + f" ({where})"


@run_app.command("suite")
def run_suite(
    suite: str = typer.Argument(..., help="Suite name (suites/<name>.toml) or a path to a suite file."),
    profile: str = typer.Option(None, help="Override the suite's profile: paper | mini | evidence | smoke | ci | "
                                           "test."),
    seeds: str = typer.Option(None, help="N (seeds 0..N-1) or a comma list, instead of the suite's."),
    only: list[str] = typer.Option(None, help="Keep runs matching key=value (task=, algo=, rollout=, seed=...); "
                                           "a key given twice keeps either value."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the matrix and the estimated cost; run nothing."),
    workers: int = typer.Option(1, help="Worker processes, each training one population at a time."),
    threads: int = typer.Option(None, help="Torch threads per worker (Ray: CPUs per task); default cores/workers. "
                                           "Use 1 on a machine other jobs share: OpenMP threads that wait on a "
                                           "busy core can make a step 50x slower."),
    backend: str = typer.Option("local", help="local | ray."),
    population: str = typer.Option(None, metavar="K", help="Seeds per population (one cell's seeds trained "
                                   "together in one process): K >= 1; 1 trains each run alone. Default: all of "
                                   "a cell's seeds, capped so memory fits."),
    address: str = typer.Option(None, help="Ray cluster address ('auto', host:port); none: a local instance "
                                           "(or $RAY_ADDRESS, as in a `ray job submit` driver)."),
    gpus_per_run: float = typer.Option(None, "--gpus-per-run", help="Ray: GPUs each population's task asks "
                                       "for, with --device cuda (fractional: populations share a GPU); Ray "
                                       "sets the task's CUDA_VISIBLE_DEVICES."),
    results: Path = typer.Option(Path("results"), help="Results root (shared by all nodes for --backend ray)."),
    device: str = typer.Option(None, help="cpu | cuda | cuda:N for every run (not part of run ids); default: "
                                          "the suite's (cpu)."),
    numerics: str = typer.Option(None, help=NUMERICS_HELP + " Not part of run ids; default: the suite's "
                                 "(defaults.numerics), else default."),
) -> None:
    """Run every run of a suite that is not done yet (finished runs are skipped, interrupted ones resume,
    damaged ones are moved to <results>/<suite>/_damaged/ and trained again), the seeds of each cell
    grouped into populations."""
    from ocean_bench.config import devices_elsewhere
    from ocean_bench.schedule import (
        group_populations,
        plan_threads,
        plugin_changes,
        plugin_warnings,
        recorded_populations,
        run_state,
    )
    from ocean_bench.schedule.local import threads_per_worker
    from ocean_bench.store import check_writable, move_aside

    try:
        if backend not in ("local", "ray"):
            raise OceanBenchError(f"unknown backend {backend!r}; valid: local, ray")
        # on Ray the GPUs are the workers' (the driver may have none): a CUDA device is checked there
        with devices_elsewhere() if backend == "ray" else contextlib.nullcontext():
            s, specs, _ = load_specs(suite, profile, seeds, only)
            if device is not None:
                specs = [dataclasses.replace(sp, device=device) for sp in specs]
        check_machine_bounds(backend, workers, threads)
        check_gpus(backend, gpus_per_run, sorted({sp.device for sp in specs}))
        k = _population_size(population)
        specs = _with_numerics(specs, numerics)
    except OceanBenchError as exc:
        fail(exc)
    if dry_run:
        import torch

        from ocean_bench.numerics import PORTABLE_THREADS

        portable = all(sp.numerics == "portable" for sp in specs)
        # the estimate's rates are those of the runs' thread count (kept, or measured at it)
        before = torch.get_num_threads()
        torch.set_num_threads(threads or (PORTABLE_THREADS if portable else threads_per_worker(workers)))
        try:
            _print_matrix(s, specs, group_populations(specs, k), gpus_per_run)
        finally:
            torch.set_num_threads(before)
        for line in plugin_changes(results, specs):
            console.print(escape(line), highlight=False, soft_wrap=True)
        if backend == "local" and threads is not None and workers * threads > (os.cpu_count() or 1):
            warn(f"--workers {workers} x --threads {threads} = {workers * threads} threads on "
                  f"{os.cpu_count() or 1} cores: the machine is oversubscribed (a step can be many times slower); "
                  f"use --threads {max(1, (os.cpu_count() or 1) // workers)}")
        return
    states = {sp.run_id: run_state(results, sp) for sp in specs}
    todo = [sp for sp in specs if states[sp.run_id].state != "done"]
    for line in data_changed(results, [sp for sp in specs if states[sp.run_id].state == "done"]):
        warn(line)
    try:
        check_data(todo)
        if todo:  # a store whose runs are all done is only read: it may be read-only
            check_writable(results, s.name)
        for sp in todo:
            if states[sp.run_id].state == "damaged":
                dest = move_aside(results, sp.suite, sp.run_id)
                warn(f"{states[sp.run_id].error}: moved its files to {dest}; training {sp.run_id} again")
    except OceanBenchError as exc:
        fail(exc)
    except OSError as exc:
        fail(OceanBenchError(f"cannot move a damaged run aside in {results} ({exc.strerror}: {exc.filename})"))
    # a run that resumes or is trained again keeps its recorded grouping and thread count by default
    pops, regrouped = recorded_populations(results, group_populations(todo, k), explicit=k is not None)
    pop_threads, rethreaded = plan_threads(results, pops, threads, threads_per_worker(workers),
                                           max_threads=(os.cpu_count() or 1) if backend == "local" else None)
    for line in regrouped + rethreaded + plugin_warnings(results, todo):
        warn(line)
    for line in plugin_changes(results, todo):
        console.print(escape(line), highlight=False, soft_wrap=True)
    paths = sorted({sp.numerics for sp in specs})
    console.print(f"suite [bold]{escape(s.name)}[/] ({s.profile} profile, {'/'.join(paths)} numerics): "
                  f"{len(specs)} runs, "
                  f"{len(specs) - len(todo)} already done, {len(todo)} to run on {backend}"
                  + (f" in {_populations_line(pops)}" if todo else ""))
    if not todo:
        return
    outcome = _run_with_progress(pops, results, backend, workers, address, pop_threads, gpus_per_run)
    failed = [rid for rid, st in outcome.items() if st == "failed"]
    skipped = [rid for rid, st in outcome.items() if st == "skipped"]
    lost = [rid for rid, st in outcome.items() if st == "interrupted"]
    console.print(escape(f"suite {s.name}: {len(outcome) - len(failed) - len(skipped) - len(lost)} finished, "
                         f"{len(failed)} failed"
                         + (f", {len(skipped)} skipped (another process has them)" if skipped else "")
                         + (f", {len(lost)} interrupted (their worker process or Ray node was lost: `run suite` "
                            "again resumes them from their checkpoints)" if lost else "")
                         + (f"; see `ocean-bench status {shlex.quote(suite)}`" if failed else "")))
    if failed or lost:
        raise typer.Exit(1)


def check_gpus(backend: str, gpus_per_run: float | None, devices: list[str]) -> None:
    """``--gpus-per-run``: a number in (0, 64], only on Ray and only with every run on ``cuda``; a Ray
    suite on ``cuda`` must ask for it (a task that asks for no GPU sees them all and trains on the first,
    every task on one GPU)."""
    cuda = [d for d in devices if d.startswith("cuda")]
    if gpus_per_run is None:
        if backend == "ray" and cuda:
            raise OceanBenchError(f"--device {cuda[0]} on --backend ray needs --gpus-per-run (e.g. 1, or 0.5 for "
                                  "two populations per GPU): a Ray task that asks for no GPU sees every GPU of its "
                                  "node and trains on the first")
        return
    if backend != "ray":
        raise OceanBenchError("--gpus-per-run is for --backend ray; the local backend trains on --device")
    if not 0 < gpus_per_run <= 64:
        raise OceanBenchError(f"--gpus-per-run must be in (0, 64], got {gpus_per_run:g}")
    if devices != ["cuda"]:
        raise OceanBenchError(f"--gpus-per-run needs --device cuda (Ray picks the GPU), got device "
                              f"{', '.join(devices)}")


def _with_numerics(specs: list, numerics: str | None) -> list:
    """``specs`` on the numeric path ``--numerics`` names (None: each spec's own); a one-line refusal
    when one is portable and this CPU cannot run that path."""
    from ocean_bench.numerics import check_cpu, check_name

    if numerics is not None:
        check_name(numerics)
        specs = [dataclasses.replace(sp, numerics=numerics) for sp in specs]
    if any(sp.numerics == "portable" for sp in specs):
        check_cpu()
    return specs


def _population_size(value: str | None) -> int | None:
    """``--population``: None (all of a cell's seeds) or an integer K >= 1."""
    if value is None:
        return None
    try:
        k = int(value)
    except ValueError:
        k = 0
    if k < 1:
        raise OceanBenchError(f"--population must be an integer >= 1 (seeds per population), got {value!r}")
    return k


def _populations_line(pops: list[list]) -> str:
    """"4 populations (2 of P = 3, 2 of P = 2)": how many populations of each size P, largest first."""
    sizes = sorted({len(p) for p in pops}, reverse=True)
    counts = ", ".join(f"{sum(len(p) == n for p in pops)} of P = {n}" for n in sizes)
    return f"{len(pops)} population{'s' * (len(pops) != 1)} ({counts})"


def _sizes(sizes: list[int]) -> str:
    """A cell's population sizes, largest first, each with its count: [3, 3, 2] -> "3 ×2, 2"."""
    return ", ".join(f"{n} ×{sizes.count(n)}" if sizes.count(n) > 1 else str(n)
                     for n in sorted(set(sizes), reverse=True))


#: seconds between two progress lines of a suite whose output is not a terminal (a log), at most
PROGRESS_EVERY_S = 30


def _run_with_progress(pops, results: Path, backend: str, workers: int, address: str | None,
                       threads: list[int], gpus_per_run: float | None = None) -> dict:
    """Train ``pops`` (``threads``: torch threads of each) with live progress; run_id -> outcome."""
    import time as _time

    from ocean_bench.schedule import read_progress

    todo = [sp for pop in pops for sp in pop]

    tty = sys.stdout.isatty()
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TimeRemainingColumn()]
    bar = Progress(*columns, console=console, disable=not tty)
    overall = bar.add_task("[bold]suite", total=len(todo))
    run_bars: dict[str, int] = {}
    running: dict[str, object] = {}
    counts = {"done": 0, "failed": 0, "skipped": 0, "interrupted": 0}
    last_line: list = [_time.monotonic(), None]

    def on_event(kind: str, spec, err: str | None) -> None:
        if kind == "start":
            running[spec.run_id] = spec
            run_bars[spec.run_id] = bar.add_task(spec.run_id, total=spec.total_steps)
            if not tty:
                print(f"start  {spec.run_id}", flush=True)
            return
        running.pop(spec.run_id, None)
        if spec.run_id in run_bars:
            bar.remove_task(run_bars.pop(spec.run_id))
        counts[kind] += 1
        bar.advance(overall)
        msg = f"{kind:<6} {spec.run_id}" + (f": {err}" if err else "") + _resumed(results, spec, kind)
        n = sum(counts.values())
        if tty:
            bar.console.print(escape(f"[{n}/{len(todo)}] {msg}"), highlight=False)
        else:
            print(f"[{n}/{len(todo)}] {msg}", flush=True)

    def poll() -> None:
        for rid, spec in list(running.items()):
            p = read_progress(results, spec)
            if p and rid in run_bars:
                bar.update(run_bars[rid], completed=p["done"] if p["phase"] == "train" else 0,
                           description=f"{rid} [{p['phase']}]")
        line = f"progress: {sum(counts.values())}/{len(todo)} finished, {len(running)} running"
        if not tty and _time.monotonic() - last_line[0] > PROGRESS_EVERY_S and line != last_line[1]:  # only on change
            last_line[:] = [_time.monotonic(), line]
            print(line, flush=True)

    with bar:
        try:
            if backend == "ray":
                from ocean_bench.schedule.ray import run_ray

                return run_ray(pops, results, address=address, cpus_per_run=threads, gpus_per_run=gpus_per_run,
                               on_event=on_event, poll=poll)
            from ocean_bench.schedule.local import run_local

            return run_local(pops, results, workers=workers, threads=threads, on_event=on_event, poll=poll)
        except OceanBenchError as exc:
            fail(exc)
        except KeyboardInterrupt:  # Ctrl-C, or SIGTERM (the local backend turns it into this)
            print(f"interrupted: {counts['done']} runs finished and kept; `run suite` again resumes the rest "
                  "from their checkpoints", file=sys.stderr, flush=True)
            raise typer.Exit(130) from None


def _resumed(results: Path, spec, kind: str) -> str:
    """" (resumed from step N)" for a run that finished after a resume (its worker said so when it
    resumed, where its output reaches this console: not from a Ray node)."""
    from ocean_bench.store import DamagedRun, read_manifest

    if kind != "done":
        return ""
    try:
        step = (read_manifest(results, spec.suite, spec.run_id) or {}).get("resumed_from_step")
    except DamagedRun:
        return ""
    return f" (resumed from step {step})" if isinstance(step, int) and step > 0 else ""


def _print_matrix(s, specs, pops: list[list], gpus_per_run: float | None = None) -> None:
    """The matrix (a row per cell: its seeds and the sizes P of the populations they train in), the
    population count and the estimated cost (with ``gpus_per_run``, the GPU-hours Ray's tasks hold)."""
    import torch
    from rich.table import Table

    from ocean_bench.estimate import (
        ITEMS_FIRST,
        ITEMS_MORE,
        estimate_seconds,
        kept_rates,
        rates_for_estimate,
        scaled_rates,
        telling,
    )

    cells: dict[tuple, list] = {}
    for sp in specs:
        cells.setdefault((sp.data.task, sp.agent.algo, sp.rollout_name, cell_label(sp)), []).append(sp)
    size = {sp.run_id: len(pop) for pop in pops for sp in pop}
    first = {pop[0].run_id for pop in pops}
    table = Table(title=escape(f"{s.name}: {s.description} [{s.profile} profile]"))
    for col in ("task", "algo", "rollout", "params", "seeds", "P", "steps/run"):
        table.add_column(col)
    for (task, algo, strat, label), group in cells.items():
        table.add_row(task, algo, strat, label, ",".join(str(g.seed) for g in group),
                      _sizes([size[g.run_id] for g in group if g.run_id in first]), f"{group[0].total_steps:,}")
    console.print(table)
    lines = dict.fromkeys(settings_line(sp) for sp in specs)
    console.print("per-task settings:\n" + "\n".join(f"  {escape(line)}" for line in lines), highlight=False,
                  soft_wrap=True)
    _print_missing_minari(specs)
    total_steps = sum(sp.total_steps for sp in specs)
    dev = specs[0].device

    path = specs[0].numerics if len({sp.numerics for sp in specs}) == 1 else "default"
    sizes = sorted(set(size.values()))
    if dev.startswith("cuda") and not _rates_here(dev, sizes, path):
        console.print(f"{len(specs)} runs in {_populations_line(pops)}, {total_steps:,} gradient steps; cost "
                      f"unknown here: this machine keeps no {dev} rates and has no GPU to measure them "
                      "(`ocean-bench bench --device cuda` keeps them on a GPU machine)")
        return
    unknown = [p for p in sizes if kept_rates(dev, p, path) is None and scaled_rates(dev, p, path) is None]
    if unknown:
        console.print(escape(f"measuring this machine's update rates at {torch.get_num_threads()} torch threads "
                             f"(none kept for {dev}, {path} numerics; `ocean-bench bench` keeps them): "
                             f"{len(unknown)} population size{'s' * (len(unknown) > 1)}, each 0.7 s of updates per "
                             "algorithm and precision, longer under load"), highlight=False, soft_wrap=True)
    items = ITEMS_FIRST + ITEMS_MORE * (len(unknown) - 1) if unknown else 0
    with Progress(TextColumn("measuring"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console,
                  disable=not (unknown and sys.stdout.isatty()), transient=True) as bar:
        timed = bar.add_task("measuring", total=items)
        with telling(lambda: bar.advance(timed)):
            rates = {p: rates_for_estimate(dev, p, path) for p in sizes}

    def cost(group) -> float:
        return sum(estimate_seconds(sp, size[sp.run_id], dev, rates[size[sp.run_id]][0]) for sp in group) / 3600

    unit = "GPU" if dev.startswith("cuda") else "CPU"
    console.print(f"{len(specs)} runs in {_populations_line(pops)}, {total_steps:,} gradient steps; estimated "
                  f"{cost(specs):.1f} {unit}-hours on this machine ({dev}; one population at a time; excluding "
                  f"data generation and dynamics training)")
    for line in dict.fromkeys(f"  P = {p}: {source}" for p, (_, source) in rates.items()):
        console.print(escape(line), highlight=False)
    if gpus_per_run:
        console.print(f"  --gpus-per-run {gpus_per_run:g}: each population's Ray task holds {gpus_per_run:g} GPU "
                      f"while it trains, {cost(specs) * gpus_per_run:.1f} GPU-hours in all at these rates (populations "
                      "that share a GPU train slower, so more)")
    from ocean_bench.config import MODEL_FREE

    free = [sp for sp in specs if sp.agent.algo in MODEL_FREE]
    if free:
        for algo in sorted({sp.agent.algo for sp in free}):
            group = [sp for sp in free if sp.agent.algo == algo]
            console.print(f"  of which {algo} (model-free baseline): {len(group)} runs, "
                          f"{sum(sp.total_steps for sp in group):,} gradient steps, {cost(group):.1f} {unit}-hours")
        rest = [sp for sp in specs if sp.agent.algo not in MODEL_FREE]
        if rest:
            console.print(f"  model-based runs: {len(rest)} runs, {cost(rest):.1f} {unit}-hours")


def _rates_here(device: str, sizes: list[int], numerics: str) -> bool:
    """True when a cost estimate on ``device`` can be had here: kept (or scaled) rates for every
    population size, or the GPU to measure them."""
    import torch

    from ocean_bench.estimate import kept_rates, scaled_rates

    return torch.cuda.is_available() or all(kept_rates(device, p, numerics) is not None
                                            or scaled_rates(device, p, numerics) is not None for p in sizes)


def _print_missing_minari(specs) -> None:
    """The Minari datasets the specs read that are not under the Minari root, each with its fetch command."""
    from ocean_bench.data.minari import minari_id, minari_present, minari_root

    missing = sorted({minari_id(sp.data.task) for sp in specs
                      if sp.data.source == "minari" and not minari_present(sp.data.task)})
    if missing:
        console.print(escape(f"missing Minari datasets ({len(missing)}, not under {minari_root()}); fetch each "
                             "before running:"), highlight=False, soft_wrap=True)
        for did in missing:
            console.print(escape(f"  ocean-bench data fetch {did}"), highlight=False, soft_wrap=True)

