"""What the commands share: the app, the consoles, the one-line error handler, and a suite's runs
as the commands load them."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape

from ocean_bench import OceanBenchError

app = typer.Typer(help="OCEAN benchmark harness: model-based offline RL runs, reports and regression checks.",
                  no_args_is_help=True, add_completion=False)


NUMERICS_HELP = ("Numeric path: default (the libraries pick by CPU) | portable (MKL, ATen and oneDNN pinned to "
                 "AVX2 and one torch thread unless asked: the same numbers on every x86-64 CPU with AVX2).")


def _console(stderr: bool = False) -> Console:
    """Rich's console for stdout (or stderr). Into a pipe or a log (not a terminal) with no ``COLUMNS``
    set, lines are not wrapped at rich's 80 columns: tables keep their full width."""
    stream = sys.stderr if stderr else sys.stdout
    wide = not stream.isatty() and not os.environ.get("COLUMNS")
    return Console(stderr=stderr, width=100_000 if wide else None)


#: the consoles every command prints through
console = _console()
err_console = _console(stderr=True)


def fail(exc: Exception) -> None:
    """One line on stderr (the text printed as it is, never read as markup), exit code 2."""
    err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def warn(line: str) -> None:
    """One warning line on stderr; the command goes on."""
    err_console.print(f"[yellow]warning:[/] {escape(line)}", highlight=False, soft_wrap=True)


def load_specs(suite: str, profile: str | None, seeds: str | None, only: list[str] | None, reading: bool = False):
    """The suite, its runs that ``--only`` keeps and (``reading``: for a command that only reads the store)
    those of them it could not build, their plugin being unusable; a one-line error when ``--only`` keeps
    none."""
    from ocean_bench.suites import filter_specs, filter_unusable, load_suite, parse_seeds

    s = load_suite(suite, profile=profile, seeds=parse_seeds(seeds), reading=reading)
    specs = filter_specs(s.specs, only or [])
    unusable = filter_unusable(s.unusable, only or [])
    if not specs and not unusable:  # a typo in --only must not read as "nothing to do" or an empty table
        raise OceanBenchError(f"suite {s.name}: no run matches --only {' '.join(only or [])}")
    return s, specs, unusable


def cell_label(spec) -> str:
    """The variant part of a cell: rollout params that differ from the defaults."""
    from ocean_bench.config import RolloutConfig

    default = RolloutConfig()
    diffs = [f"{k}={getattr(spec.rollout, k)}" for k in ("n", "delta", "u_T", "selection", "estimator", "lam")
             if getattr(spec.rollout, k) != getattr(default, k)]
    # a plugin's parameters other than its defaults
    diffs += [part for label in (spec.algo_label, spec.rollout_label) for part in label.split(" ")[1:]]
    return " ".join(diffs)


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

