"""A synthetic results store with known numbers, in the layout ``ocean_bench.store`` writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ocean_bench.store import write_run, write_samples

#: per-seed offsets: mean 0, std (ddof 0) sqrt(5.25) = 2.29
OFFSETS = np.array([-3.5, -2.5, -1.5, -0.5, 0.5, 1.5, 2.5, 3.5])
DEFAULT_PARAMS = {"n": 10, "delta": "0.5", "u_T": "mean", "selection": "min", "estimator": "max_aleatoric",
                  "lam": 1.0}


def write_synthetic_run(root: Path, suite: str, task: str, algo: str, rollout: str, seed: int,
                        scores: list[float], profile: str = "paper", source: str = "d4rl",
                        fingerprint: str = "f00dfeed00000000", steps: int | list[int] = 1000,
                        rollout_stats: dict | None = None, reference: tuple | None = None, **params) -> str:
    """One run whose evaluations at steps, 2*steps, ... (or at the list ``steps``) score ``scores``
    (the last one final). ``rollout_stats``: store columns (rollout_length, rollout_mean_length, ...)
    -> one value for every row or a list of one per row; None: no rollout columns (an older store).
    ``reference``: (score_reference, score_ref_min, score_ref_max) of every row; None: no such columns
    (an older store)."""
    p = {**DEFAULT_PARAMS, **params}
    run_id = (f"{task.replace('/', '-')}-{algo}-{rollout}-" + "-".join(f"{k}{v}" for k, v in params.items())
              + f"-s{seed}-{profile}")
    rows = []
    for i, score in enumerate(scores):
        final = i == len(scores) - 1
        rows.append({"run_id": run_id, "suite": suite, "task": task, "algo": algo, "rollout": rollout,
                     "n": int(p["n"]), "delta": str(p["delta"]), "u_T": str(p["u_T"]),
                     "selection": p["selection"], "estimator": p["estimator"], "lam": float(p["lam"]),
                     "seed": seed, "profile": profile, "config_hash": "0" * 12, "data_source": source,
                     "data_fingerprint": fingerprint,
                     "step": steps[i] if isinstance(steps, list) else (i + 1) * steps, "final": final,
                     "eval_episodes": 100 if final else 10, "normalized_score_mean": float(score),
                     "normalized_score_std": 1.0, "return_mean": 10.0 * score, "wall_time_s": 1.0 + i,
                     **{c: (v[i] if isinstance(v, list) else v) for c, v in (rollout_stats or {}).items()},
                     **(dict(zip(("score_reference", "score_ref_min", "score_ref_max"), reference))
                        if reference else {})})
    write_run(root, suite, run_id, pd.DataFrame(rows))
    return run_id


def write_synthetic_samples(root: Path, suite: str, run_id: str, dataset: np.ndarray, model: np.ndarray) -> None:
    """Samples file: dataset (N, D) and model (M, D) states."""
    parts = []
    for kind, x in (("dataset", dataset), ("model", model)):
        df = pd.DataFrame(x, columns=[f"obs_{i}" for i in range(x.shape[1])])
        df.insert(0, "kind", kind)
        df.insert(0, "run_id", run_id)
        parts.append(df)
    write_samples(root, suite, run_id, pd.concat(parts, ignore_index=True))


def write_suite_file(folder: Path, name: str, text: str) -> None:
    (folder / "suites").mkdir(parents=True, exist_ok=True)
    (folder / "suites" / f"{name}.toml").write_text(text)
