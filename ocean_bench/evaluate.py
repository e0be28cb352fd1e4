"""Policy evaluation: deterministic actions, seeded episodes, batched policy inference."""

from __future__ import annotations

import numpy as np
import torch

from ocean_bench.data.tasks import TaskInfo
from ocean_bench.envs import EvalEnv


class EnvPool:
    """Copies of one evaluation env (``env``, from :func:`ocean_bench.envs.eval_env_spec`), made
    once per run and reused (reset with a seed restores an env completely, so reuse does not
    change results)."""

    def __init__(self, env: EvalEnv) -> None:
        self.env, self.envs = env, []

    def get(self, n: int) -> list:
        while len(self.envs) < n:
            self.envs.append(self.env.make())
        return self.envs[:n]

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []


def evaluate(act_fn, task: TaskInfo, episodes: int, seed: int, env: EvalEnv | EnvPool,
             device: str = "cpu") -> dict[str, float]:
    """Run ``episodes`` episodes of ``env`` (an :class:`EnvPool` to reuse, or an :class:`EvalEnv`
    to make and close) side by side (episode i reset with ``seed + i``), one batched policy call
    per time step. ``act_fn``: (B, obs_dim) tensor -> (B, act_dim) tensor.

    Returns return_mean/std, length_mean, normalized_mean/std (D4RL score x 100) and
    normalized_episodes: a tuple of the episodes' scores, in episode order."""
    own = isinstance(env, EvalEnv)
    pool = EnvPool(env) if own else env
    envs = pool.get(episodes)
    obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, dtype=int)
    alive = np.ones(episodes, dtype=bool)
    while alive.any():
        idx = np.flatnonzero(alive)
        with torch.no_grad():
            acts = act_fn(torch.as_tensor(obs[idx], dtype=torch.float32, device=device)).cpu().numpy()
        for j, i in enumerate(idx):
            o, r, terminated, truncated, _ = envs[i].step(acts[j])
            obs[i] = o
            returns[i] += r
            lengths[i] += 1
            if terminated or truncated:
                alive[i] = False
    if own:
        pool.close()
    norm = task.normalize(returns)
    return {"return_mean": float(returns.mean()), "return_std": float(returns.std()),
            "length_mean": float(lengths.mean()), "normalized_mean": float(norm.mean()),
            "normalized_std": float(norm.std()), "normalized_episodes": tuple(norm.tolist())}
