"""The rollout interface and the k-step loop every strategy shares.

``strategy.rollout(start_obs, policy, model, generator) -> (transitions, stats)``

- ``start_obs`` (B, obs_dim): states sampled from the dataset.
- ``policy(obs, generator) -> (sampled action, deterministic action)``, both (B, act_dim).
- ``model``: a :class:`~ocean_bench.dynamics.ensemble.DynamicsModel`.
- ``transitions``: dict of (M, ...) tensors: observations, actions, rewards (the model's, not yet
  penalised), next_observations, terminals (float), uncertainty (u of the stored action under
  ``penalty_estimator``, for the base algorithm's reward penalty).
- ``stats``: floats describing this refill (see :meth:`RolloutStrategy.rollout`).

A strategy implements :meth:`step`: given the live states of one rollout step, which transition
each row stores and whether its trajectory stops. The loop does the bookkeeping.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ocean_bench.config import RolloutConfig

Transitions = dict[str, torch.Tensor]
Policy = Callable[..., tuple[torch.Tensor, torch.Tensor]]
QUANTILES = (0.1, 0.5, 0.9)


@dataclass
class StepResult:
    """What each of the B live rows stores at one rollout step.

    actions/next_obs (B, .), rewards/terminals/penalty_u/u_policy/u_stored (B,), keep/explored (B,) bool.
    Rows with ``keep`` False store nothing and their trajectory stops (truncation)."""

    actions: torch.Tensor
    next_obs: torch.Tensor
    rewards: torch.Tensor
    terminals: torch.Tensor
    penalty_u: torch.Tensor
    u_policy: torch.Tensor
    u_stored: torch.Tensor
    keep: torch.Tensor
    explored: torch.Tensor


class RolloutStrategy:
    name = "base"
    #: whether the strategy needs u_max (the max uncertainty over the dataset's (s, a))
    needs_u_max = False

    def __init__(self, cfg: RolloutConfig, rollout_length: int, penalty_estimator: str = "max_aleatoric"):
        self.cfg = cfg
        self.rollout_length = rollout_length
        self.penalty_estimator = penalty_estimator
        self.estimators = tuple(dict.fromkeys((cfg.estimator, penalty_estimator)))
        self.u_max: float | None = None

    def prepare(self, model, dataset_obs: torch.Tensor, dataset_act: torch.Tensor) -> None:
        """Called after the model is trained (and again whenever the model changes, e.g. RAMBO's
        adversarial updates): u_max = max over the dataset's own (s, a) of u under ``cfg.estimator``."""
        if self.needs_u_max:
            self.u_max = float(model.uncertainty(dataset_obs, dataset_act, self.cfg.estimator).max())

    def step(self, obs: torch.Tensor, policy: Policy, model, generator) -> StepResult:
        raise NotImplementedError

    def noise_centres(self, obs: torch.Tensor, policy: Policy, generator, n: int, sample: torch.Tensor,
                      mean: torch.Tensor) -> torch.Tensor:
        """(B, n, A) actions the exploration noise is added to (``cfg.noise_centre``): "mean": the
        deterministic action ``mean`` (B, A) repeated; "sample": n fresh draws of pi(.|s) per state
        (n = 1: the given ``sample`` (B, A) itself), so a^e ~ pi^e = pi + N(0, delta^2)."""
        B, A = mean.shape
        if self.cfg.noise_centre == "mean" or self.cfg.delta == "random":  # uniform actions need no centre
            return mean.unsqueeze(1).expand(B, n, A)
        if n == 1:
            return sample.unsqueeze(1)
        return policy(obs.repeat_interleave(n, dim=0), generator)[0].view(B, n, A)

    def perturb(self, base_action: torch.Tensor, generator) -> torch.Tensor:
        """base (..., A) -> clip(base + N(0, delta^2), -1, 1), or U[-1, 1] when delta = "random"."""
        if self.cfg.delta == "random":
            u = torch.rand(base_action.shape, generator=generator, device=base_action.device)
            return 2.0 * u.to(base_action.dtype) - 1.0
        noise = torch.randn(base_action.shape, generator=generator, device=base_action.device,
                            dtype=base_action.dtype)
        return (base_action + float(self.cfg.delta) * noise).clamp(-1.0, 1.0)

    @torch.no_grad()
    def rollout(self, start_obs: torch.Tensor, policy: Policy, model,
                generator: torch.Generator | None = None) -> tuple[Transitions, dict[str, float]]:
        """Roll every start state for up to ``rollout_length`` steps.

        stats: transitions (added), frac_explored (of stored transitions), frac_truncated (of
        trajectories, stopped by the lambda * u_max rule), mean_length (stored steps per
        trajectory), u_policy_q{10,50,90} and u_stored_q{10,50,90} (under ``cfg.estimator``), u_max."""
        B = len(start_obs)
        obs = start_obs
        alive = torch.arange(B, device=start_obs.device)
        lengths = torch.zeros(B, device=start_obs.device)
        truncated = torch.zeros((), device=start_obs.device)
        parts: dict[str, list[torch.Tensor]] = {k: [] for k in
                                                 ("observations", "actions", "rewards", "next_observations",
                                                  "terminals", "uncertainty", "explored", "u_policy",
                                                  "u_stored")}
        for _ in range(self.rollout_length):
            r = self.step(obs, policy, model, generator)
            k = r.keep
            parts["observations"].append(obs[k])
            parts["actions"].append(r.actions[k])
            parts["rewards"].append(r.rewards[k])
            parts["next_observations"].append(r.next_obs[k])
            parts["terminals"].append(r.terminals[k].float())
            parts["uncertainty"].append(r.penalty_u[k])
            parts["explored"].append(r.explored[k])
            parts["u_policy"].append(r.u_policy)
            parts["u_stored"].append(r.u_stored[k])
            lengths[alive[k]] += 1
            truncated = truncated + (~k).sum()
            cont = k & ~r.terminals
            obs, alive = r.next_obs[cont], alive[cont]
            if len(alive) == 0:
                break
        cat = {key: torch.cat(v) for key, v in parts.items()}
        trans = {key: cat[key] for key in ("observations", "actions", "rewards", "next_observations",
                                           "terminals", "uncertainty")}
        stats = {"transitions": float(len(cat["rewards"])),
                 "frac_explored": float(cat["explored"].float().mean()) if len(cat["explored"]) else 0.0,
                 "frac_truncated": float(truncated) / B,
                 "mean_length": float(lengths.mean()),
                 "u_max": float("nan") if self.u_max is None else self.u_max}
        for name in ("u_policy", "u_stored"):
            qs = _quantiles(cat[name])
            for q, v in zip(QUANTILES, qs):
                stats[f"{name}_q{int(q * 100)}"] = v
        return trans, stats


def _quantiles(x: torch.Tensor) -> list[float]:
    if len(x) == 0:
        return [float("nan")] * len(QUANTILES)
    return torch.quantile(x.float(), torch.tensor(QUANTILES, device=x.device)).tolist()
