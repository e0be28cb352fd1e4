"""Plant a regression on purpose and check that `ocean-bench regress` catches it (issue 9).

    python scripts/planted_regression.py BREAK [--suite ci] [--baseline baselines/ci.parquet] [--only key=value]

BREAK is one of the names in BREAKS below, or ``none`` (the unchanged code: regress must pass).
The suite's runs are trained from scratch into a temporary results folder (or ``--results``) with
the break applied inside every worker process; the code on disk is never modified. Then
``ocean-bench regress`` compares them with the baseline and this script exits with its exit code:
0 when every cell is within tolerance, 1 when a cell regressed (what a planted break should give).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor


def _flip_mopo_penalty() -> None:
    """MOPO stores r + lambda * u instead of r - lambda * u (a sign slip in the penalty)."""
    from ocean_bench.agents.mopo import MOPO

    MOPO.model_reward = lambda self, rewards, uncertainty: rewards + self.penalty_coef * uncertainty


def _no_exploration() -> None:
    """OCEAN never finds a state explorable (u_T below every state's uncertainty): the exploration
    range is dead code and OCEAN stores only policy transitions (truncation still applies)."""
    from ocean_bench.rollout.ocean import OceanRollout

    OceanRollout.threshold = lambda self, state_u, alive: float("-inf")


def _no_model_penalty() -> None:
    """MOPO's penalty is dropped (the model's reward is stored as is)."""
    from ocean_bench.agents.mopo import MOPO

    MOPO.model_reward = lambda self, rewards, uncertainty: rewards


BREAKS = {"mopo-penalty-sign": _flip_mopo_penalty, "no-exploration": _no_exploration,
          "no-penalty": _no_model_penalty, "none": lambda: None}


def _run(pop, root: str, brk: str, threads: int) -> list[tuple[str, str, str | None]]:
    """The scheduler's own worker function (one population), with the break applied first in this process."""
    from ocean_bench.schedule import execute_population

    BREAKS[brk]()
    return execute_population(pop, root, threads)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("brk", metavar="BREAK", choices=sorted(BREAKS))
    ap.add_argument("--suite", default="ci")
    ap.add_argument("--baseline", default="baselines/ci.parquet")
    ap.add_argument("--results", default=None, help="results folder (default: a temporary one)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", action="append", default=[], metavar="KEY=VALUE",
                    help="train and judge only the runs matching (as `run suite --only`), e.g. rollout=mbpo")
    args = ap.parse_args()

    import multiprocessing as mp
    from pathlib import Path

    from ocean_bench.numerics import environment
    from ocean_bench.schedule import group_populations, plan_threads
    from ocean_bench.schedule.local import threads_per_worker
    from ocean_bench.suites import filter_specs, load_suite, resolve_sources

    specs = filter_specs(resolve_sources(load_suite(args.suite).specs), args.only)
    pops = group_populations(specs)  # as `run suite` groups them
    root = args.results or tempfile.mkdtemp(prefix=f"planted-{args.brk}-")
    threads, _ = plan_threads(Path(root), pops, None, threads_per_worker(args.workers))  # as `run suite` plans them
    print(f"break {args.brk!r}: {len(specs)} runs of suite {args.suite} -> {root}", flush=True)
    # the workers start on the suite's numeric path, as `run suite`'s do (one path per suite here)
    with environment(specs[0].numerics), ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
        outcomes = pool.map(_run, pops, [root] * len(pops), [args.brk] * len(pops), threads)
        for i, (run_id, status, err) in enumerate((o for outcome in outcomes for o in outcome), 1):
            print(f"  [{i}/{len(specs)}] {run_id} {status}" + (f": {err}" if err else ""), flush=True)
            if status != "done":
                sys.exit(f"error: run {run_id} failed, so regress would judge a missing run, not the break")
    cmd = ["ocean-bench", "regress", args.suite, "--baseline", args.baseline, "--results", root,
           *(f"--only={o}" for o in args.only)]
    rc = subprocess.call(cmd)
    print(f"regress exit code {rc} (break {args.brk!r})")
    return rc


if __name__ == "__main__":
    sys.exit(main())
