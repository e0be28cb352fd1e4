"""Figure 1's rollouts: after training, where do a run's policy, uniform random actions and OCEAN's
exploration go in the run's own dynamics model, from the same dataset states?

Each seed p of the population rolls N = ``figure_states`` states drawn from the dataset (its own
generator) for H = ``figure_horizon`` steps, three times:

- ``policy``: the trained policy (a ~ pi(.|s), MBPO's plain rollout: the paper's left panel);
- ``random``: a ~ U[-1, 1]^A (the paper's right panel);
- ``ocean``: OCEAN's rule (exploration, state evaluation, selection, truncation with lambda * u_max of
  this model) with the run's OCEAN settings, at the same H (not drawn in the paper).

Every row steps through the model as in training (one random elite per row and step, the model's
sampling noise); the maze never terminates, so only OCEAN's truncation ends a trajectory early.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import torch

from ocean_bench.config import RolloutConfig
from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout.mbpo import MBPORollout
from ocean_bench.rollout.ocean import OceanRollout

#: the rollout kinds of a figure file, besides its ``start`` states and ``dataset`` sample
KINDS = ("policy", "random", "ocean")
#: dataset states stored for the figure's grey scatter, per seed
DATASET_ROWS = 2000


def uniform_policy(act_dim: int):
    """A rollout policy (obs (P, N, D), rng) -> (a, a), a ~ U[-1, 1]^act_dim from each seed's generator."""
    def act(obs: torch.Tensor, rng: SeedGenerators):
        a = 2.0 * rng.rand(obs.shape[1], act_dim).to(obs.dtype) - 1.0
        return a, a
    return act


@torch.no_grad()
def figure_rollouts(cfg: RolloutConfig, policy, penalty_estimator: str, model, dataset_obs: torch.Tensor,
                    dataset_act: torch.Tensor, sample, rng: SeedGenerators, run_ids: list[str]) -> list[pd.DataFrame]:
    """Per seed, a DataFrame of columns run_id, kind (dataset | start | policy | random | ocean), start
    (the start state's index; -1 for dataset rows), step (0 for start and dataset rows, 1..H for
    predicted states), obs_0 .. obs_{D-1}: the predicted next states of every stored step.
    ``sample(n, rng)`` draws (P, n, D) dataset states; ``dataset_obs``/``dataset_act`` (M, D), (M, A)
    the dataset's pairs for OCEAN's u_max. ``policy``: the agent's rollout policy."""
    horizon, n = cfg.figure_horizon, cfg.figure_states
    starts = sample(n, rng)                                       # (P, N, D)
    shown = sample(DATASET_ROWS, rng)                             # (P, DATASET_ROWS, D)
    act_dim = dataset_act.shape[1]
    plain = MBPORollout(replace(cfg, strategy="mbpo", params=(), plugin=""), horizon, penalty_estimator)
    ocean = OceanRollout(replace(cfg, strategy="ocean", params=(), plugin=""), horizon, penalty_estimator)
    ocean.prepare(model, dataset_obs, dataset_act)
    runs = {"policy": (plain, policy), "random": (plain, uniform_policy(act_dim)), "ocean": (ocean, policy)}
    P, N, D = starts.shape
    step_of = np.repeat(np.arange(1, horizon + 1), N)           # step-major rows of the rollout loop
    start_of = np.tile(np.arange(N), horizon)
    parts: list[list[pd.DataFrame]] = [[] for _ in range(P)]
    cols = [f"obs_{i}" for i in range(D)]

    def frame(p: int, kind: str, obs: np.ndarray, start: np.ndarray, step: np.ndarray) -> pd.DataFrame:
        df = pd.DataFrame(obs, columns=cols)
        df.insert(0, "step", step.astype(np.int32))
        df.insert(0, "start", start.astype(np.int32))
        df.insert(0, "kind", kind)
        df.insert(0, "run_id", run_ids[p])
        return df

    host_starts, host_shown = starts.cpu().numpy(), shown.cpu().numpy()
    for p in range(P):
        parts[p].append(frame(p, "dataset", host_shown[p], np.full(DATASET_ROWS, -1), np.zeros(DATASET_ROWS)))
        parts[p].append(frame(p, "start", host_starts[p], np.arange(N), np.zeros(N)))
    for kind, (strategy, pol) in runs.items():
        trans, _ = strategy.rollout(starts, pol, model, rng)
        nxt, valid = trans["next_observations"].cpu().numpy(), trans["valid"].cpu().numpy()
        for p in range(P):
            keep = valid[p]
            parts[p].append(frame(p, kind, nxt[p][keep], start_of[keep], step_of[keep]))
    return [pd.concat(ps, ignore_index=True) for ps in parts]
