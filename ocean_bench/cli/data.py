"""``ocean-bench data``: list, inspect and fetch datasets. Thin: parse, call, print."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer
from rich import box
from rich.markup import escape
from rich.progress import (
    BarColumn,
    DownloadColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
    TransferSpeedColumn,
)
from rich.table import Table

from ocean_bench import OceanBenchError, inside
from ocean_bench.cli.common import app, console, err_console, fail, warn

data_app = typer.Typer(help="List, inspect, fetch and generate datasets (D4RL files, Minari datasets, built-in).",
                       no_args_is_help=True)
app.add_typer(data_app, name="data")


def _builtin_summaries(task: str) -> list:
    """Summaries of the built-in datasets already cached for ``task`` (never generates)."""
    from ocean_bench.data.dataset import CacheUnreadable, cache_dir, read_cache
    from ocean_bench.data.summary import DataSummary, episode_returns

    def summary(path: Path) -> DataSummary:
        import numpy as np

        with np.load(path, allow_pickle=False) as z:
            rewards, terminals, timeouts = z["rewards"], z["terminals"], z["timeouts"]
        return DataSummary("builtin", str(path), len(rewards), episode_returns(rewards, terminals, timeouts))

    out = []
    for path in sorted((cache_dir() / "datasets").glob(f"builtin-{task}-n*-s*.npz")):
        try:
            out.append(read_cache(path, summary))
        except CacheUnreadable as exc:
            out.append(exc)
    return out


def _missing_file(reason: str) -> str:
    """The path named in a missing-behaviour-file message (the message itself if none is found)."""
    import re

    m = re.search(r"behaviour (?:file|record) (\S+),", reason)
    return m.group(1) if m else reason


def _fmt_score(info, summary) -> str:
    if summary.episodes == 0:
        return "-"
    import numpy as np

    return f"{float(np.mean(info.normalize(summary.returns))):.1f}"


@data_app.command("list")
def data_list(
    all_sources: bool = typer.Option(False, "--all", help="Also show a row for every absent D4RL / Minari dataset."),
) -> None:
    """Every task and the data present for it: transitions, episodes, normalized score of the data
    (for a full-size built-in set not generated here yet: the numbers recorded when it was made)."""
    from ocean_bench.data.builtin import builtin_missing, builtin_path, recorded_fingerprints
    from ocean_bench.data.d4rl import d4rl_dir, d4rl_filename, d4rl_path, summarize_d4rl
    from ocean_bench.data.dataset import cache_dir
    from ocean_bench.data.minari import minari_id, minari_present, minari_root, summarize_minari
    from ocean_bench.data.policy_data import policy_key
    from ocean_bench.data.tasks import BUILTIN_MAZE_REFERENCE, all_task_names, get_task, is_maze

    table = Table(title="datasets (score: mean D4RL-normalized return of the data's own episodes)",
                  box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 1, 0, 0),
                  caption=f"D4RL: {d4rl_dir()}  Minari: {minari_root()}  built-in: {cache_dir() / 'datasets'}")
    table.add_column("task", no_wrap=True)
    table.add_column("source", no_wrap=True)
    table.add_column("present?", no_wrap=True, min_width=8)
    for col in ("transitions", "episodes", "score"):
        table.add_column(col, justify="right", no_wrap=True, min_width=len(col))
    table.add_column("where", overflow="fold")
    problems: list[str] = []
    try:
        recorded = recorded_fingerprints()
    except OceanBenchError as exc:
        fail(exc)
    for task in all_task_names():
        info = get_task(task)
        rows: list[tuple] = []
        candidates = [("d4rl", d4rl_path(task).exists(), lambda t=task: summarize_d4rl(t), d4rl_filename(task)),
                      ("minari", minari_present(task), lambda t=task: summarize_minari(t), minari_id(task))]
        for source, present, summarize, where in candidates:
            if not present:
                if all_sources:
                    rows.append((source, "no", "-", "-", "-", where))
                continue
            try:
                s = summarize()
            except OceanBenchError as exc:
                problems.append(str(exc))
                rows.append((source, "[red]refused[/]", "-", "-", "-", where))
                continue
            rows.append((source, "yes", f"{s.transitions:,}", f"{s.episodes:,}", _fmt_score(info, s), where))
        cached = _builtin_summaries(task)
        missing = builtin_missing(task)
        key = None if missing or info.kind == "random" or is_maze(task) else policy_key(task)
        binfo = info.scored_with(BUILTIN_MAZE_REFERENCE.get(task))  # the maze's own data: its own references
        for s in cached:
            if isinstance(s, OceanBenchError):
                problems.append(str(s))
                rows.append(("builtin", "[red]unreadable[/]", "-", "-", "-", ""))
            else:  # a policy dataset made from other snapshots than the shipped ones is stale
                stale = key is not None and not Path(s.path).stem.endswith(f"-p{key}")
                rows.append(("builtin", "[yellow]stale[/]" if stale else "cached", f"{s.transitions:,}",
                             f"{s.episodes:,}", _fmt_score(binfo, s), Path(s.path).name))
        full = None if missing else builtin_path(task).name
        rec = recorded.get(full) if full else None
        if rec and not any(Path(s.path).name == full for s in cached if not isinstance(s, OceanBenchError)):
            # the full-size set is not here yet: its size and score as recorded when it was made
            rows.append(("builtin", "no", f"{rec['transitions']:,}", f"{rec['episodes']:,}", f"{rec['normalized']:.1f}",
                         escape(f"as recorded; make it: ocean-bench data generate {task}")))
        elif not cached:  # every built-in set gets a row: how to make it, or what it lacks
            rows.append(("builtin", "no", "-", "-", "-", escape(f"ocean-bench data generate {task}") if missing is None
                         else escape(f"needs {_missing_file(missing)}")))
        for row in rows:
            table.add_row(task, *row)
    console.print(table)
    _minari_table(problems)
    for p in problems:
        warn(p)


def _ref_text(ref: dict | None) -> str:
    return "D4RL's constants" if ref is None else f"[{ref['min']:g}, {ref['max']:g}]"


def minari_facts(dataset_id: str) -> tuple[dict, list[str]]:
    """What ``data list`` and ``data info`` show of a local Minari dataset ({id, env, steps, episodes,
    ref, eval_env}, each a string) and its problems (warnings, one line each). Never raises."""
    from ocean_bench.data.minari import check_layout, env_spec_problem, minari_data_dir, read_metadata
    from ocean_bench.data.tasks import get_task, maze_task_of, recorded_env_spec, score_reference
    from ocean_bench.envs import eval_env_spec

    facts = {"id": dataset_id, "env": "-", "steps": "-", "episodes": "-", "ref": "-", "eval_env": "-"}
    problems: list[str] = []
    try:
        meta = read_metadata(minari_data_dir(dataset_id))
    except OceanBenchError as exc:
        return facts, [str(exc)]
    spec = recorded_env_spec(meta)
    facts["env"] = spec["id"] if spec else "none recorded"
    facts["steps"] = f"{meta['total_steps']:,}" if isinstance(meta.get("total_steps"), int) else "?"
    facts["episodes"] = f"{meta['total_episodes']:,}" if isinstance(meta.get("total_episodes"), int) else "?"
    try:
        facts["ref"] = _ref_text(score_reference(meta, dataset_id))
    except OceanBenchError as exc:
        problems.append(str(exc))
    if (problem := env_spec_problem(meta)) is not None:
        problems.append(f"Minari dataset {dataset_id}: {problem}; a run on it is refused")
    task = maze_task_of(dataset_id) or dataset_id  # a maze's dataset is read as its task's
    try:
        get_task(task)
        env = eval_env_spec(task, "minari", spec)
        facts["eval_env"] = f"{env.env_id} ({env.model_file})"
        if spec is None and problem is None:
            problems.append(f"Minari dataset {dataset_id}: metadata.json records no env_spec; runs evaluate on "
                            f"{env.env_id}")
        check_layout(task)  # the data file, empty episodes, wrong action sizes: not only the metadata
        if task != dataset_id:
            facts["eval_env"] += f"; runs name it as task {task} (--source minari)"
    except OceanBenchError as exc:
        problems.append(f"{exc}; a run on it is refused")
    return facts, problems


def _minari_table(problems: list[str]) -> None:
    """The Minari datasets present under the Minari root (every id, D4RL-named or not)."""
    from ocean_bench.data.d4rl import one_line
    from ocean_bench.data.minari import local_minari_ids, minari_root

    ids = local_minari_ids()
    table = Table(title=f"Minari datasets under {minari_root()} (ref: the reference scores runs normalize against)",
                  box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 1, 0, 0))
    for col in ("id", "env", "steps", "episodes", "ref", "eval env"):
        table.add_column(col, no_wrap=col in ("id", "env", "ref"),
                         justify="right" if col in ("steps", "episodes") else "left")
    for did in ids:
        try:
            facts, probs = minari_facts(did)
        except Exception as exc:  # a listing never dies of one dataset: its row says it cannot be read
            facts = {"id": did, "env": "-", "steps": "-", "episodes": "-", "ref": "-", "eval_env": "unreadable"}
            probs = [f"Minari dataset {did}: cannot be read ({type(exc).__name__}: {one_line(exc)})"]
        problems.extend(probs)
        table.add_row(*(escape(facts[k]) for k in ("id", "env", "steps", "episodes", "ref", "eval_env")))
    if not ids:
        table.caption = escape("none; fetch one with `ocean-bench data fetch mujoco/hopper/simple-v0`")
    console.print(table)


@data_app.command("info")
def data_info(
    task: str = typer.Argument(..., help="D4RL task name (e.g. hopper-medium-replay-v2) or Minari dataset id "
                                         "(e.g. mujoco/hopper/simple-v0)."),
    source: str = typer.Option("auto", help="builtin | d4rl | minari | auto."),
    size: int = typer.Option(None, help="Transitions of the built-in dataset (default: the full size)."),
    rebuild: bool = typer.Option(False, "--rebuild", help="Generate an unreadable cached built-in set again."),
) -> None:
    """Load one dataset and print its fields, shapes, fingerprint, episodes and returns."""
    from ocean_bench.config import DataSpec
    from ocean_bench.data import load_dataset
    from ocean_bench.data.dataset import FIELDS
    from ocean_bench.data.tasks import get_task

    try:
        info = get_task(task)
        ds = load_dataset(DataSpec(task=task, source=source, size=size), rebuild=rebuild)
    except OceanBenchError as exc:
        fail(exc)
    console.print(f"[bold]{task}[/]  source={ds.source}  fingerprint={ds.fingerprint}", highlight=False)
    table = Table(show_header=True)
    for col in ("field", "shape", "dtype"):
        table.add_column(col)
    for name in FIELDS:
        arr = getattr(ds, name)
        table.add_row(name, str(tuple(arr.shape)), str(arr.dtype))
    console.print(table)
    returns = ds.episode_returns()
    scored = info.scored_with(ds.meta.get("score_reference"))
    scores = scored.normalize(returns)
    console.print(f"transitions {len(ds):,}  episodes {len(returns):,}  terminals {int(ds.terminals.sum()):,}  "
                  f"timeouts {int(ds.timeouts.sum()):,}", highlight=False)
    console.print(f"episode return mean {returns.mean():.1f}  std {returns.std():.1f}  min {returns.min():.1f}  "
                  f"max {returns.max():.1f}", highlight=False)
    ref = {"d4rl": "D4RL ref min/max", "ocean_bench": "ocean-bench's env's ref min/max (random, controller)"}.get(
        scored.reference, "the dataset's Minari ref_min_score/ref_max_score")
    console.print(f"normalized score ({ref} {scored.ref_min:g} / {scored.ref_max:g}) mean {scores.mean():.1f}  "
                  f"min {scores.min():.1f}  max {scores.max():.1f}", highlight=False)
    for key, value in ds.meta.items():
        if isinstance(value, (str, int, float, bool)) or value is None:
            console.print(f"{key}: {value}", highlight=False, soft_wrap=True)
    if ds.source == "minari":
        _print_minari(ds)
    if info.env == "maze2d":
        _print_maze_cells(ds)


def _print_maze_cells(ds) -> None:
    """How many observations lie in each free cell of the maze (and how many in none)."""
    from ocean_bench.maze import cell_counts, cells

    counts = cell_counts(ds.observations[:, :2])
    visited = sum(v > 0 for v in counts.values())
    outside = len(ds) - sum(counts.values())
    console.print(f"x-y cells (row, column) visited: {visited} of {len(cells())} free cells; "
                  + ", ".join(f"{c}: {n:,}" for c, n in counts.items()) + f"; in no free cell: {outside:,}",
                  highlight=False, soft_wrap=True)


def _print_minari(ds) -> None:
    """The Minari facts of ``ds``'s dataset, the env spec its metadata records, and its problems as warnings."""
    from ocean_bench.data.minari import minari_data_dir, minari_id, read_metadata

    did = minari_id(ds.task)
    facts, problems = minari_facts(did)
    console.print(escape(f"minari: id {did}  env {facts['env']}  steps {facts['steps']}  episodes "
                         f"{facts['episodes']}  ref scores {facts['ref']}  eval env {facts['eval_env']}"),
                  highlight=False, soft_wrap=True)
    meta = read_metadata(minari_data_dir(did))
    for key in ("env_spec", "eval_env_spec"):
        console.print(escape(f"{key}: {meta.get(key)}"), highlight=False, soft_wrap=True)
    for p in problems:
        warn(p)


@data_app.command("fetch")
def data_fetch(
    task: str = typer.Argument(..., help="D4RL task name (e.g. hopper-medium-replay-v2) or Minari dataset id "
                                         "(e.g. mujoco/hopper/simple-v0)."),
    base_url: str = typer.Option(None, help="Where the files are published (default: D4RL's gym_mujoco_v2 folder)."),
    dest: Path = typer.Option(None, help="Folder to write to (default: $D4RL_DATASET_DIR or ~/.d4rl/datasets; for a "
                                         "Minari id the Minari root, $MINARI_DATASETS_PATH or ~/.minari/datasets)."),
) -> None:
    """Download a task's D4RL file (resumes an interrupted download), or a Minari dataset through Minari's
    own client (the `minari` extra)."""
    from ocean_bench.data.d4rl import d4rl_dir, d4rl_filename
    from ocean_bench.data.fetch import BASE_URL, check_base_url, d4rl_url, fetch_d4rl, fetch_minari
    from ocean_bench.data.tasks import check_task_id, is_minari_id

    try:
        check_task_id(task)
    except OceanBenchError as exc:
        fail(exc)
    if is_minari_id(task):
        try:
            if base_url is not None:
                raise OceanBenchError("--base-url is for D4RL files; Minari datasets come from Minari's server")
            path = fetch_minari(task, dest)
        except OceanBenchError as exc:
            fail(exc)
        console.print(f"done: {path} (minari.download_dataset)", highlight=False, soft_wrap=True)
        return
    try:
        if base_url is not None:
            check_base_url(base_url, "--base-url")
        target = (dest or d4rl_dir()) / d4rl_filename(task)
        if target.exists():
            console.print(f"already present: {target}", highlight=False, soft_wrap=True)
            return
        url = d4rl_url(task, base_url or BASE_URL)
        console.print(f"downloading {url} -> {target}", highlight=False, soft_wrap=True)
        columns = [TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
                   TimeRemainingColumn()]
        with Progress(*columns, console=console, disable=not sys.stdout.isatty()) as bar:
            job = bar.add_task(target.name, total=None)
            path = fetch_d4rl(task, base_url or BASE_URL, dest,
                              progress=lambda done, total: bar.update(job, completed=done, total=total))
    except OceanBenchError as exc:
        fail(exc)
    console.print(f"done: {path}", highlight=False, soft_wrap=True)


@data_app.command("export")
def data_export(
    task: str = typer.Argument(..., help="D4RL task name or Minari dataset id."),
    fmt: str = typer.Option(..., "--format", help="Output format: minari."),
    out: Path = typer.Option(None, help="Minari root to write under (default: $MINARI_DATASETS_PATH or "
                                        "~/.minari/datasets)."),
    dataset_id: str = typer.Option(None, "--id", help="Minari id of the export (default: "
                                                      "mujoco/<env>/<kind>-<source>-v0)."),
    source: str = typer.Option("auto", help="builtin | d4rl | minari | auto."),
    size: int = typer.Option(None, help="Transitions of the built-in dataset (default: the full size)."),
    seed: int = typer.Option(0, help="Generation seed of the built-in dataset."),
    author: str = typer.Option("ocean-bench", help="Minari's author field."),
    author_email: str = typer.Option(None, help="Minari's author_email field (default: left out)."),
) -> None:
    """Write a dataset (built-in, a D4RL file, a Minari dataset) in Minari's layout, with its env spec,
    reference scores and ocean-bench data fingerprint in the metadata: copy the folder to another
    machine's Minari root to run on exactly these data there."""
    from ocean_bench.config import DataSpec
    from ocean_bench.data import load_dataset
    from ocean_bench.data.minari_export import default_export_id, export_minari
    from ocean_bench.data.tasks import MINARI_ID, get_task, is_minari_id, minari_root
    from ocean_bench.envs import eval_env_spec

    root, did = None, None
    try:
        if fmt != "minari":
            raise OceanBenchError(f"--format must be minari, got {fmt!r}")
        info = get_task(task)
        if size is not None and (source in ("d4rl", "minari") or is_minari_id(task)):
            raise OceanBenchError(f"--size is for built-in data (--source builtin); {task}'s "
                                  f"{'minari' if is_minari_id(task) else source} dataset is exported whole")
        if dataset_id is not None and not MINARI_ID.match(dataset_id):
            raise OceanBenchError(f"--id {dataset_id!r} is not a Minari dataset id (namespace/name-vN; no part may "
                                  "be '.' or '..')")
        root = out if out is not None else minari_root()
        ds = load_dataset(DataSpec(task=task, source=source, size=size, seed=seed), rebuild=True)
        did = dataset_id or default_export_id(task, ds.source)
        if inside(root, did).exists():
            raise OceanBenchError(f"{root / did} already exists; remove it or choose another --id")
        env = eval_env_spec(task, ds.source, ds.meta.get("env_spec"))
        ref = ds.meta.get("score_reference")
        if ref is None:
            lo, hi, note = info.ref_min, info.ref_max, (f"D4RL's constants for {info.env}, which ocean-bench "
                                                        f"normalizes {ds.source} data with")
        else:
            lo, hi, note = ref["min"], ref["max"], f"those of the source Minari dataset {task}"
        data_dir = export_minari(ds, did, root, env.env_id, env.kwargs, (lo, hi), note, author, author_email)
    except OceanBenchError as exc:
        fail(exc)
    except KeyboardInterrupt:
        err_console.print(escape(f"interrupted: nothing was written at {root / did}" if did else
                                 "interrupted before anything was written"), highlight=False, soft_wrap=True)
        raise typer.Exit(130) from None
    console.print(escape(f"wrote {did} ({len(ds):,} transitions, fingerprint {ds.fingerprint}, env {env.env_id}, "
                         f"ref scores [{lo:g}, {hi:g}]) -> {data_dir}"), highlight=False, soft_wrap=True)
    if out is not None and root.resolve() != minari_root().resolve():
        console.print(escape(f"run on it with MINARI_DATASETS_PATH={shlex.quote(str(root))} ocean-bench run single "
                             f"--task {shlex.quote(did)}"),
                      highlight=False, soft_wrap=True)


def _step_progress(total: int, description: str):
    """(rich Progress or a no-op context, advance(n) callback); plain stdout lines every 10% when
    stdout is not a terminal."""
    tty = sys.stdout.isatty()
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TimeRemainingColumn(), console=console, disable=not tty)
    job = bar.add_task(description, total=total)
    done = [0, 0]

    def advance(n: int) -> None:
        done[0] += n
        bar.update(job, completed=min(done[0], total))
        if not tty and done[0] * 10 // max(total, 1) > done[1]:
            done[1] = done[0] * 10 // max(total, 1)
            print(f"{description}: {done[0]:,}/{total:,} steps", flush=True)

    return bar, advance


@data_app.command("generate")
def data_generate(
    task: str = typer.Argument(..., help="D4RL task name (e.g. hopper-medium-replay-v2, maze2d-umaze-v1), or "
                                         "'all' for all 16."),
    size: int = typer.Option(None, help="Transitions (whole episodes for policy data; default: the full size)."),
    seed: int = typer.Option(0, help="Generation seed."),
    record_fingerprint: bool = typer.Option(
        False, "--record-fingerprint",
        help="Maintainers: store each dataset's fingerprint in the shipped record (behaviour/fingerprints.json), "
             "which later generations are checked against."),
    rebuild: bool = typer.Option(False, "--rebuild", help="Generate an unreadable cached set again."),
) -> None:
    """Generate (or find in the cache) built-in datasets and print each one's measured normalized score
    and fingerprint, and whether that fingerprint is the recorded one."""
    from ocean_bench.config import RANGES, check_range
    from ocean_bench.data import builtin
    from ocean_bench.data.builtin import builtin_missing, builtin_path, load_builtin
    from ocean_bench.data.policy_data import default_size
    from ocean_bench.data.tasks import all_task_names, get_task, is_maze

    try:
        check_range("--size", size, RANGES["data.size"])
        check_range("--seed", seed, RANGES["data.seed"])
        tasks = all_task_names() if task == "all" else [get_task(task).name]
    except OceanBenchError as exc:
        fail(exc)
    skipped = 0
    for name in tasks:
        missing = builtin_missing(name)
        if missing is not None:
            if task != "all":
                fail(OceanBenchError(missing))
            err_console.print(f"[yellow]skipped:[/] {escape(missing)}", highlight=False, soft_wrap=True)
            skipped += 1
            continue
        try:
            info = get_task(name)
            path = builtin_path(name, size, seed)
            cached = path.exists()
            total = size or (1_000_000 if info.kind == "random" or is_maze(name) else default_size(name))
            bar, advance = _step_progress(total, name)
            with bar:
                ds = load_builtin(name, size, seed, progress=advance, rebuild=rebuild)
            if record_fingerprint:
                builtin.record_fingerprint(path, ds)
            status = builtin.FINGERPRINT_STATUS[builtin.fingerprint_matches(path, ds)]
        except OceanBenchError as exc:
            fail(exc)
        scores = info.scored_with(ds.meta.get("score_reference")).normalize(ds.episode_returns())
        console.print(f"{name}: {'cached' if cached else 'generated'}  {len(ds):,} transitions  "
                      f"{len(scores):,} episodes  normalized score {scores.mean():.1f}  fingerprint {ds.fingerprint} "
                      f"({'recorded now' if record_fingerprint else status})", highlight=False, soft_wrap=True)
    if skipped:
        err_console.print(f"{skipped} of {len(tasks)} skipped: their behaviour snapshots are not shipped",
                          highlight=False)


@data_app.command("train-behaviour")
def data_train_behaviour(
    env: str = typer.Argument(..., help="halfcheetah | hopper | walker2d."),
    steps: int = typer.Option(1_000_000, help="Total env steps (a larger number extends a finished run)."),
    seed: int = typer.Option(0),
    threads: int = typer.Option(1, help="torch threads."),
    export: bool = typer.Option(False, help="Write the shipped files (export-behaviour) when done."),
) -> None:
    """Online SAC on the Gymnasium v5 env: evaluates and snapshots the actor every 10k steps and
    checkpoints into the cache; rerun to continue from the checkpoint (same numbers)."""
    import torch

    from ocean_bench.behaviour_policy import BehaviourConfig, format_eval, run_dir, train_behaviour

    torch.set_num_threads(threads)
    cfg = BehaviourConfig(env=env, total_steps=steps, seed=seed)
    state = run_dir(env) / "state.pt"
    console.print(f"behaviour run {env} seed {seed} -> {run_dir(env)}"
                  + (" (continuing from the checkpoint)" if state.exists() else ""), highlight=False, soft_wrap=True)
    tty = sys.stdout.isatty()
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TimeRemainingColumn(), console=console, disable=not tty)
    job = bar.add_task(env, total=steps)

    def progress(step: int, total: int, ev: dict | None) -> None:
        bar.update(job, completed=step)
        if ev is not None:
            line = format_eval(ev, total)
            if tty:
                bar.console.print(line, highlight=False)
                bar.update(job, description=f"{env} [{ev['normalized_mean']:.1f}]")
            else:
                print(line, flush=True)

    try:
        with bar:
            out = train_behaviour(cfg, progress)
    except OceanBenchError as exc:
        fail(exc)
    hist = out["history"]
    best = max(hist, key=lambda h: h["normalized_mean"]) if hist else None
    console.print(f"done: step {out['step']:,}" + (f", best normalized {best['normalized_mean']:.1f} at step "
                                                     f"{best['step']:,}" if best else ""), highlight=False)
    if export:
        _export(env)


def _export(env: str, dest: Path | None = None, fraction: float = 1 / 3, replay_snapshots: int = 5,
            medium_target: float | None = None, expert: bool = True) -> None:
    from ocean_bench.behaviour_policy import export_behaviour

    try:
        rec = export_behaviour(env, dest, fraction, replay_snapshots, medium_target, expert)
    except OceanBenchError as exc:
        fail(exc)
    m, e = rec["medium"], rec["expert"]
    console.print(f"{env}: medium = step {m['step']:,} (stochastic {m['stochastic_normalized']:.1f}, target "
                  f"{rec['medium_target_normalized']:.1f}; deterministic {m['normalized']:.1f}), "
                  + (f"expert = step {e['step']:,} (stochastic {e['stochastic_normalized']:.1f}; deterministic "
                     f"{e['normalized']:.1f})" if e else "no expert shipped")
                  + f", medium-replay = {sum(s['steps'] for s in rec['replay']):,} steps in "
                  f"{len(rec['replay'])} segments", highlight=False, soft_wrap=True)


@data_app.command("export-behaviour")
def data_export_behaviour(
    env: str = typer.Argument(..., help="halfcheetah | hopper | walker2d."),
    dest: Path = typer.Option(None, help="Root folder (default: the package's ocean_bench/behaviour)."),
    fraction: float = typer.Option(1 / 3, help="medium = first snapshot whose stochastic policy reaches this "
                                               "fraction of the expert's stochastic score."),
    replay_snapshots: int = typer.Option(5, help="Snapshots medium-replay is rolled out with (medium included)."),
    medium_target: float = typer.Option(None, help="Normalized score medium's stochastic policy must reach, instead "
                                                   "of the fraction (e.g. 33.3 = 1/3 of D4RL's expert)."),
    expert: bool = typer.Option(True, help="Ship the best snapshot as expert (--no-expert while it is not one yet)."),
) -> None:
    """Select medium / expert / replay snapshots of the cached run and write the small shipped files."""
    _export(env, dest, fraction, replay_snapshots, medium_target, expert)
