"""Policy evaluation of P policies at once: deterministic actions, seeded episodes, one batched policy call per step."""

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


def evaluate(act_fn, task: TaskInfo, episodes: int, seeds: list[int], env: EvalEnv | EnvPool,
             device: str = "cpu") -> list[dict]:
    """Evaluate P = ``len(seeds)`` policies on ``episodes`` episodes each: all P x ``episodes``
    envs of ``env`` (an :class:`EnvPool` to reuse, or an :class:`EvalEnv` to make and close) are
    stepped side by side with one batched policy call per time step; episode i of policy p is
    reset with ``seeds[p] + i``. ``act_fn``: (P, episodes, obs_dim) tensor -> (P, episodes,
    act_dim) tensor. The batch keeps its shape until every episode ends (a finished episode feeds
    its last observation and its action is ignored), so a policy's results do not depend on the
    other policies'.

    Returns one dict per policy, in ``seeds`` order: return_mean/std, length_mean,
    normalized_mean/std (``task.normalize``: x 100 against its reference) and normalized_episodes: a
    tuple of the episodes' scores, in episode order."""
    n_pol = len(seeds)
    own = isinstance(env, EvalEnv)
    pool = EnvPool(env) if own else env
    envs = pool.get(n_pol * episodes)  # policy p's episode i runs in envs[p * episodes + i]
    obs = np.stack([envs[p * episodes + i].reset(seed=seeds[p] + i)[0]
                    for p in range(n_pol) for i in range(episodes)]).reshape(n_pol, episodes, -1)
    returns = np.zeros((n_pol, episodes))
    lengths = np.zeros((n_pol, episodes), dtype=int)
    alive = np.ones((n_pol, episodes), dtype=bool)
    while alive.any():
        with torch.no_grad():
            acts = act_fn(torch.as_tensor(obs, dtype=torch.float32, device=device)).cpu().numpy()
        if acts.shape[:2] != (n_pol, episodes):
            raise ValueError(f"act_fn returned actions of shape {acts.shape}, not ({n_pol}, {episodes}, act_dim)")
        for p, i in zip(*np.nonzero(alive)):
            o, r, terminated, truncated, _ = envs[p * episodes + i].step(acts[p, i])
            obs[p, i] = o
            returns[p, i] += r
            lengths[p, i] += 1
            if terminated or truncated:
                alive[p, i] = False
    if own:
        pool.close()
    results = []
    for ret, length in zip(returns, lengths):
        norm = task.normalize(ret)
        results.append({"return_mean": float(ret.mean()), "return_std": float(ret.std()),
                        "length_mean": float(length.mean()), "normalized_mean": float(norm.mean()),
                        "normalized_std": float(norm.std()), "normalized_episodes": tuple(norm.tolist())})
    return results
