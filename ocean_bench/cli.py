"""The ``ocean-bench`` command line. Thin: parse, call, print."""

from __future__ import annotations

import contextlib
import dataclasses
import math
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
from ocean_bench.cli_data import console, data_app, err_console

app = typer.Typer(help="OCEAN benchmark harness: model-based offline RL runs, reports and regression checks.",
                  no_args_is_help=True, add_completion=False)
run_app = typer.Typer(help="Train runs.", no_args_is_help=True)
app.add_typer(run_app, name="run")
app.add_typer(data_app, name="data")


NUMERICS_HELP = ("Numeric path: default (the libraries pick by CPU) | portable (MKL, ATen and oneDNN pinned to "
                 "AVX2 and one torch thread unless asked: the same numbers on every x86-64 CPU with AVX2).")


def _fail(exc: Exception) -> None:
    """One line on stderr (the text printed as it is, never read as markup), exit code 2."""
    err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def _warn(line: str) -> None:
    err_console.print(f"[yellow]warning:[/] {escape(line)}", highlight=False, soft_wrap=True)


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
        _fail(exc)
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
        _fail(exc)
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
            _fail(exc)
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


def plugin_params(kind: str, name: str, items: list[str]) -> tuple:
    """``--rollout-param`` / ``--agent-param`` ``KEY=VALUE`` items -> (key, value) pairs, each value
    read as its parameter's type; checked (names, types, ranges) when the config is built."""
    from ocean_bench import plugins
    from ocean_bench.config import ALGOS, ROLLOUTS, find_plugin

    if not items:
        return ()
    flag = f"--{kind}-param"
    if name in (ROLLOUTS if kind == "rollout" else ALGOS):
        raise OceanBenchError(f"{flag}: {kind} {name!r} is built in and takes no plugin parameters")
    cls = plugins.load(find_plugin(kind, name))
    hints = plugins.param_hints(cls) if plugins.param_fields(cls) else {}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise OceanBenchError(f"{flag} expects KEY=VALUE, got {item!r}")
        out[key] = plugins.parse_value(value, hints[key]) if key in hints else value
    return tuple(out.items())


def data_changed(results: Path, specs) -> list[str]:
    """One line per task whose done runs (``specs``) on a local D4RL or Minari dataset were trained on
    data of another fingerprint than the dataset there now (replaced under the same id). A dataset that
    is not there is not looked for: reading a store never needs the data."""
    from ocean_bench.config import DataSpec
    from ocean_bench.data import load_dataset
    from ocean_bench.data.d4rl import d4rl_path
    from ocean_bench.data.minari import minari_present
    from ocean_bench.store import DamagedRun, read_manifest

    by_data: dict[tuple[str, str], list] = {}
    for sp in specs:
        if sp.data.source in ("minari", "d4rl"):
            by_data.setdefault((sp.data.task, sp.data.source), []).append(sp)
    lines = []
    for (task, source), group in sorted(by_data.items()):
        try:
            if not (minari_present(task) if source == "minari" else d4rl_path(task).exists()):
                continue
            now = load_dataset(DataSpec(task=task, source=source)).fingerprint
        except OceanBenchError:
            continue  # damaged data: the run that needs them says so
        old = []
        for sp in group:
            try:
                fp = ((read_manifest(results, sp.suite, sp.run_id) or {}).get("data") or {}).get("fingerprint")
            except DamagedRun:
                continue
            if isinstance(fp, str) and fp != now:
                old.append(fp)
        if old:
            lines.append(f"{len(old)} done run(s) of {task} ({source}) were trained on data of fingerprint "
                         f"{', '.join(sorted(set(old)))}; the dataset there now has {now}: their numbers are of "
                         f"the old data (move their files aside to train them on these)")
    return lines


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


def _cell_label(spec) -> str:
    """The variant part of a cell: rollout params that differ from the defaults."""
    from ocean_bench.config import RolloutConfig

    default = RolloutConfig()
    diffs = [f"{k}={getattr(spec.rollout, k)}" for k in ("n", "delta", "u_T", "selection", "estimator", "lam")
             if getattr(spec.rollout, k) != getattr(default, k)]
    # a plugin's parameters other than its defaults
    diffs += [part for label in (spec.algo_label, spec.rollout_label) for part in label.split(" ")[1:]]
    return " ".join(diffs)


def _load(suite: str, profile: str | None, seeds: str | None, only: list[str] | None, reading: bool = False):
    from ocean_bench.suites import filter_specs, load_suite, parse_seeds

    s = load_suite(suite, profile=profile, seeds=parse_seeds(seeds), reading=reading)
    specs = filter_specs(s.specs, only or [])
    if not specs:  # a typo in --only must not read as "nothing to do" or an empty table
        raise OceanBenchError(f"suite {s.name}: no run matches --only {' '.join(only or [])}")
    return s, specs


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
            s, specs = _load(suite, profile, seeds, only)
            if device is not None:
                specs = [dataclasses.replace(sp, device=device) for sp in specs]
        check_machine_bounds(backend, workers, threads)
        check_gpus(backend, gpus_per_run, sorted({sp.device for sp in specs}))
        k = _population_size(population)
        specs = _with_numerics(specs, numerics)
    except OceanBenchError as exc:
        _fail(exc)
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
        if backend == "local" and threads is not None and workers * threads > (os.cpu_count() or 1):
            _warn(f"--workers {workers} x --threads {threads} = {workers * threads} threads on "
                  f"{os.cpu_count() or 1} cores: the machine is oversubscribed (a step can be many times slower); "
                  f"use --threads {max(1, (os.cpu_count() or 1) // workers)}")
        return
    states = {sp.run_id: run_state(results, sp) for sp in specs}
    todo = [sp for sp in specs if states[sp.run_id].state != "done"]
    for line in data_changed(results, [sp for sp in specs if states[sp.run_id].state == "done"]):
        _warn(line)
    try:
        check_data(todo)
        if todo:  # a store whose runs are all done is only read: it may be read-only
            check_writable(results, s.name)
        for sp in todo:
            if states[sp.run_id].state == "damaged":
                dest = move_aside(results, sp.suite, sp.run_id)
                _warn(f"{states[sp.run_id].error}: moved its files to {dest}; training {sp.run_id} again")
    except OceanBenchError as exc:
        _fail(exc)
    except OSError as exc:
        _fail(OceanBenchError(f"cannot move a damaged run aside in {results} ({exc.strerror}: {exc.filename})"))
    # a run that resumes or is trained again keeps its recorded grouping and thread count by default
    pops, regrouped = recorded_populations(results, group_populations(todo, k), explicit=k is not None)
    pop_threads, rethreaded = plan_threads(results, pops, threads, threads_per_worker(workers),
                                           max_threads=(os.cpu_count() or 1) if backend == "local" else None)
    for line in regrouped + rethreaded + plugin_warnings(results, todo):
        _warn(line)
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
            _fail(exc)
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

    from ocean_bench.estimate import estimate_seconds, kept_rates, rates_for_estimate, scaled_rates

    cells: dict[tuple, list] = {}
    for sp in specs:
        cells.setdefault((sp.data.task, sp.agent.algo, sp.rollout_name, _cell_label(sp)), []).append(sp)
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
    if dev.startswith("cuda") and not _rates_here(dev, sorted(set(size.values())), path):
        console.print(f"{len(specs)} runs in {_populations_line(pops)}, {total_steps:,} gradient steps; cost "
                      f"unknown here: this machine keeps no {dev} rates and has no GPU to measure them "
                      "(`ocean-bench bench --device cuda` keeps them on a GPU machine)")
        return
    sizes = sorted(set(size.values()))
    if not all(kept_rates(dev, p, path) is not None or scaled_rates(dev, p, path) is not None for p in sizes):
        console.print(escape(f"measuring this machine's update rates at {torch.get_num_threads()} torch threads "
                             f"(none kept for {dev}, {path} numerics; `ocean-bench bench` keeps them): "
                             f"{len(sizes)} population size{'s' * (len(sizes) > 1)}, each 0.7 s of updates per "
                             "algorithm and precision, longer under load"), highlight=False, soft_wrap=True)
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
        s, specs = _load(suite, profile, seeds, only, reading=True)
    except OceanBenchError as exc:
        _fail(exc)
    cells: dict[tuple, list] = {}
    records: dict[tuple, list] = {}
    for sp in specs:
        key = (sp.data.task, sp.agent.algo, sp.rollout_name, _cell_label(sp))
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
    console.print(table)
    console.print(", ".join(f"{totals[st]} {st}" for st in STATES))
    done = {r.run_id for states in cells.values() for r in states if r.state == "done"}
    for line in data_changed(results, [sp for sp in specs if sp.run_id in done]):
        _warn(line)
    for states in cells.values():  # a done run with a file the report cannot use (its state samples)
        for r in states:
            if r.state == "done" and r.error:
                _warn(r.error)
    for key, recs in records.items():
        if mixed := distinct(recs):
            _warn(f"cell {' '.join(k for k in key if k)}: its done runs ran under different records "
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
        s, specs = _load(suite, profile, seeds, only, reading=True)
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
                _warn(f"{exc}; left out")
        current = rg.final_scores(pd.concat(frames) if frames else pd.DataFrame())
        if update_baseline:
            if missing or damaged:
                raise OceanBenchError(f"{missing + len(damaged)} of {len(specs)} runs of suite {s.name} have no "
                                      f"readable results in {results}; run the suite first")
            _write_out(baseline, "baseline", lambda: rg.write_baseline(current, baseline))
            console.print(escape(f"baseline {baseline}: {len(current)} runs in {current.groupby(rg.CELL).ngroups} "
                                 f"cells"))
            return
        base = rg.read_baseline(baseline)
        ours = rg.baseline_cells(base, {rg.cell_of(sp) for sp in specs})
        if ours.empty and not only:  # another suite's baseline: every cell would read as missing
            raise OceanBenchError(f"baseline {baseline} has no cell of suite {s.name}: its runs are of profile "
                                  f"{', '.join(sorted(base['profile'].astype(str).unique()))} on "
                                  f"{', '.join(sorted(base['task'].astype(str).unique()))}; pass suite {s.name}'s "
                                  "own baseline")
        if only:  # judge the baseline's cells that --only selects
            base = ours
    except OceanBenchError as exc:
        _fail(exc)
    verdicts = rg.compare(base, current, abs_floor=abs_floor, alpha=alpha)
    if not verdicts:
        _fail(OceanBenchError(f"baseline {baseline} has no cell to judge" +
                              (f" among the runs --only {' '.join(only)} selects" if only else "")))
    if junit is not None:
        try:
            _write_out(junit, "JUnit report", lambda: (junit.parent.mkdir(parents=True, exist_ok=True),
                                                       junit.write_text(rg.junit_xml(verdicts, s.name))))
        except OceanBenchError as exc:
            _fail(exc)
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
        frac = "" if math.isnan(v.explored_baseline) else f"{v.explored_baseline:.2f}>{v.explored_current:.2f}"
        table.add_row(escape(v.label()), f"{v.n_current}/{v.n_baseline}", f"{v.baseline_mean:.2f}",
                      f"{v.current_mean:.2f}", f"{v.delta:+.2f}",
                      "exact" if v.mode == "exact" else f"{v.tolerance:.2f}", *([frac] * explored),
                      f"[{colour.get(v.verdict, 'red')}]{escape(v.verdict)}[/]"
                      + (escape(f" ({v.why})") if v.mode == "exact" and v.why else ""))
    console.print(table)
    bad = [v for v in verdicts if not v.ok]
    missing = sum(v.verdict == "missing" for v in verdicts)
    exact = sum(v.mode == "exact" and v.verdict != "missing" for v in verdicts)
    console.print(f"{len(verdicts) - len(bad)} of {len(verdicts)} cells within tolerance ({exact} judged exactly, "
                  f"{len(verdicts) - exact - missing} by the statistical tolerance"
                  + (f", {missing} missing: not judged" if missing else "") + ")")
    whys = {}
    for v in verdicts:
        if v.mode == "statistical" and v.why and v.verdict != "missing":
            whys.setdefault(v.why, []).append(v)
    for why, cells in whys.items():
        console.print(escape(f"statistical, not exact, for {len(cells)} cell(s): {why}"))
    if damaged:
        _fail(OceanBenchError(f"{len(damaged)} run file(s) of suite {s.name} could not be read (named above); "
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


@app.command("report")
def report(
    suite: str = typer.Argument(..., help="Suite name (suites/<name>.toml) or a path to a suite file; its results "
                                          "are <results>/<name>/."),
    results: Path = typer.Option(Path("results"), help="Results root."),
    out: Path = typer.Option(Path("reports"), help="Reports root; files go to <out>/<suite>/."),
    profile: str = typer.Option(None, help="Report only runs of this profile (needed when the store mixes them)."),
) -> None:
    """Tables (Markdown, LaTeX), figures (PNG, SVG) and one HTML page from the store, next to the paper's numbers."""
    from ocean_bench.report import write_report

    try:
        files = write_report(results, suite, out, profile=profile, warn=_warn)
    except OceanBenchError as exc:
        _fail(exc)
    except OSError as exc:
        _fail(OceanBenchError(f"cannot write the report to {out} ({exc.strerror}: {exc.filename})"))
    for f in files:
        console.print(escape(str(f)), highlight=False, soft_wrap=True)


@app.command("plugins")
def plugins_cmd(
    check: str = typer.Option(None, metavar="NAME", help="Run the rules every built-in passes (seed p of a "
                              "population as alone; no host reads in a rollout; a resume gives the same "
                              "numbers) on plugin NAME, and print which hold."),
    param: list[str] = typer.Option(None, metavar="KEY=VALUE", help="With --check: a parameter of the plugin "
                                    "(repeatable; default: its defaults)."),
) -> None:
    """The installed plugins (entry points ocean_bench.rollouts and ocean_bench.agents): name, kind,
    distribution and version, parameters with defaults, and the --check status. A plugin that cannot be
    used is listed with its error; it fails only the runs that use it."""
    from rich.table import Table

    from ocean_bench import plugins
    from ocean_bench.config import ALGOS, ROLLOUTS, check_like
    from ocean_bench.plugin_check import RULES, read_status, run_check

    if check is not None:
        try:
            kinds = [k for k in plugins.GROUPS if any(p.name == check for p in plugins.declared(k))]
            params = plugin_params(kinds[0], check, param or []) if kinds else ()
            kind, outcome = run_check(check, params)
        except OceanBenchError as exc:
            _fail(exc)
        for rule in RULES:
            ok = outcome[rule] == "pass"
            console.print(f"[{'green' if ok else 'red'}]{'holds' if ok else 'fails'}[/] {rule}"
                          + ("" if ok else escape(f": {outcome[rule][len('fail: '):]}")), highlight=False,
                          soft_wrap=True)
        held = sum(v == "pass" for v in outcome.values())
        console.print(escape(f"{kind} plugin {check}: {held} of {len(RULES)} rules hold"))
        if held < len(RULES):
            raise typer.Exit(1)
        return
    status = read_status()
    table = Table(title="ocean-bench plugins")
    for col in ("name", "kind", "distribution", "parameters (defaults)", "check", "problem"):
        table.add_column(col, overflow="fold")
    rows = 0
    for kind in plugins.GROUPS:
        for p in plugins.declared(kind):
            rows += 1
            problem, params, checked = "", "", "not run"
            try:
                plugins.find(kind, p.name, ROLLOUTS if kind == "rollout" else ALGOS)  # a duplicate, a built-in's name
                cls = plugins.load(p)
                if kind == "agent":
                    check_like(p)
                params = ", ".join(f"{k}={v!r}" for k, v in plugins.param_defaults(cls).items()) or "none"
                rec = status.get(f"{kind}:{p.name}")
                if rec:
                    held = sum(v == "pass" for v in rec["rules"].values())
                    fresh = (rec.get("identity"), rec.get("source_sha256")) == (p.identity,
                                                                                plugins.source_digest(cls))
                    checked = f"{held}/{len(rec['rules'])} hold" + ("" if fresh else " (for other code: run again)")
            except OceanBenchError as exc:
                problem = str(exc)
            table.add_row(escape(p.name), kind, escape(p.identity), escape(params), checked, escape(problem))
    if not rows:
        console.print("no plugins installed (entry-point groups: " + ", ".join(plugins.GROUPS.values()) + ")")
        return
    console.print(table)


#: the largest ``bench --population`` (its networks are allocated at once)
MAX_BENCH_POPULATION = 1024


@app.command("bench")
def bench(
    seconds: float = typer.Option(0.7, help="Measuring time per item, in 5 windows whose median counts."),
    population: int = typer.Option(8, help="The population size measured beside P = 1 (CUDA: twice this)."),
    numerics: str = typer.Option("default", help="The numeric path measured: default | portable (measured in a "
                                 "child process on that path, at one torch thread)."),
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
    from ocean_bench.numerics import PORTABLE_THREADS, check_cpu, check_name

    try:
        check_range("--seconds", seconds, "> 0")
        check_range("--population", population, f"[1, {MAX_BENCH_POPULATION}]")
        check_name(numerics)
        if numerics == "portable" or compare_numerics:
            check_cpu()
    except OceanBenchError as exc:
        _fail(exc)
    paths = ["default", "portable"] if compare_numerics else [numerics]
    if "portable" in paths:  # the same thread count on both sides of a ratio, and in the kept rates' key
        torch.set_num_threads(PORTABLE_THREADS)
    columns = [("cpu", p, path) for p in (1, population) for path in paths]
    if torch.cuda.is_available():
        columns += [("cuda", 1, "default"), ("cuda", 2 * population, "default")]
    table = Table(title=f"ocean-bench throughput (walker2d sizes, batch 256 per seed; torch {torch.__version__}, "
                        f"{torch.get_num_threads()} CPU threads)")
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
            kept = keep_rates(d, p, r, load, path)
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
        _warn(f"cannot keep these rates in {not_kept}; dry runs measure their own (load {load:.2f} per core)")
    else:
        console.print(escape(f"kept in {kept} for `run suite --dry-run` at {torch.get_num_threads()} torch threads "
                             f"(load {load:.2f} per core; other population sizes are scaled from these)"),
                      highlight=False)
    if load >= HIGH_LOAD:
        _warn(f"the load was high ({load:.2f} per core): these rates are low; run `ocean-bench bench` again on "
              "an idle machine")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
