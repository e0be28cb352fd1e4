"""What a caption says about where its numbers come from: profile, seeds, gradient steps, final
evaluation episodes, data source and fingerprint, and a warning when that is not the paper's protocol."""

from __future__ import annotations

import pandas as pd

from ocean_bench.report.results import CellKey, SuiteResults


def _runs_of(res: SuiteResults, keys: list[CellKey] | None) -> pd.DataFrame:
    if keys is None:
        return res.runs
    parts = [res.cell(k) for k in keys]
    return pd.concat(parts) if parts else res.runs.iloc[:0]


def warning(res: SuiteResults, keys: list[CellKey] | None = None) -> str:
    """"NOT the paper protocol: smoke profile; builtin data, not D4RL" or "" when both are the paper's."""
    runs = _runs_of(res, keys)
    flags = []
    if res.profile != "paper":
        flags.append(f"{res.profile} profile")
    for source in sorted(set(runs["data_source"])):
        if source != "d4rl":
            flags.append(f"{source} data, not D4RL")
    return ("NOT the paper protocol: " + "; ".join(flags) + ".") if flags else ""


def describe(res: SuiteResults, keys: list[CellKey] | None = None) -> str:
    """One paragraph: suite, profile, seeds per cell, gradient steps per algo, final-evaluation
    episodes, and each task's data source and fingerprint, for the runs of ``keys`` (None: all)."""
    runs = _runs_of(res, keys)
    cells = keys if keys is not None else res.keys()
    if runs.empty:
        return f"Suite {res.suite}, {res.profile} profile: none of these runs is in the store yet."
    expected = sorted({res.n_expected(k) for k in cells})
    counts = sorted({len(res.seeds_of(k)) for k in cells})
    seed_ids = sorted(set(runs["seed"]))
    algos = sorted({k.algo for k in runs["key"]})
    steps = "; ".join(
        f"{a} " + "/".join(f"{s:,}" for s in sorted({int(r.steps) for r in runs.itertuples() if r.key.algo == a}))
        for a in algos)
    episodes = "/".join(str(e) for e in sorted(set(runs["final_episodes"])))
    data = "; ".join(f"{task} {src} {fp} on {env}" for task, src, fp, env in sorted(
        {(r.key.task, r.data_source, r.data_fingerprint, r.eval_env) for r in runs.itertuples()}))
    text = (f"Suite {res.suite}, {res.profile} profile; seeds per cell: {_span(expected)} expected, "
            f"{_span(counts)} in the store (seed ids {', '.join(map(str, seed_ids))}); gradient steps: {steps}; "
            f"final evaluation: {episodes} episodes; data (task, source, fingerprint on evaluation env (model file)): "
            f"{data}.")
    warn = warning(res, keys)
    text = f"{text} {normalization(res, keys)}"
    return f"{warn} {text}" if warn else text


def normalization(res: SuiteResults, keys: list[CellKey] | None = None) -> str:
    """Which reference each task's scores are normalized against (100 (return - min) / (max - min)), and
    a warning when the runs of ``keys`` use more than one."""
    runs = _runs_of(res, keys)
    by_ref: dict[str, set[str]] = {}
    for r in runs.itertuples():
        by_ref.setdefault(r.reference, set()).add(r.key.task)
    text = "Normalized against: " + "; ".join(f"{ref} for {', '.join(sorted(tasks))}"
                                               for ref, tasks in sorted(by_ref.items())) + "."
    if len({ref.split(" [")[0] for ref in by_ref}) > 1:
        text += " These cells use different references: scores of different references are not comparable."
    return text


def _span(values: list[int]) -> str:
    return str(values[0]) if len(values) == 1 else f"{values[0]}-{values[-1]}"
