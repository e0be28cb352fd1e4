"""Uncertainty estimators over the ensemble's Gaussian heads.

All take ``mean, std`` of shape (E, B, D) -- E ensemble members, D output dimensions -- and return
(B,). Which members and dimensions they see is the rollout's ``uncertainty_scope``
(:func:`estimate`):

- ``"all"`` (default): all N members, as the paper's max_i over the N models and as OfflineRL-Kit
  and the original MOPO; ``max_aleatoric`` over the whole output (next state and reward), as they
  do; ``max_pairwise_diff`` and ``ensemble_std`` over the next-state dimensions (OfflineRL-Kit's
  pairwise-diff and ensemble_std modes use the next-state means only; the paper does not say).
- ``"elites"``: the elites only (the members that generate data), next-state dimensions only.

OfflineRL-Kit's "pairwise-diff" is the max distance of a member's mean to the ensemble mean and its
"ensemble_std" the root of the members' mean variance per dimension (epistemic only); here both follow
the paper's definitions below.

- ``max_aleatoric``: max_i ||Sigma_i(s, a)||_F with Sigma_i = diag(std_i)  (MOPO, Yu et al. 2020).
- ``max_pairwise_diff``: max_{i,j} ||mu_i(s, a) - mu_j(s, a)||_2  (MOReL, Kidambi et al. 2020).
- ``ensemble_std``: the paper's "ensemble standard variance",
  Sigma*(s, a) = 1/N sum_i (Sigma_i^2 + mu_i^2) - mu*^2 with mu* = 1/N sum_i mu_i, i.e. the
  per-dimension variance of the ensemble's Gaussian mixture (epistemic + aleatoric). The paper
  does not say how the vector becomes a number; we return ||sqrt(Sigma*)||_2, the norm of the
  mixture's standard deviation, so all three estimators are in the units of the state.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

Estimator = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def max_aleatoric(mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    return torch.linalg.vector_norm(std, dim=-1).amax(dim=0)


def max_pairwise_diff(mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    diff = mean.unsqueeze(0) - mean.unsqueeze(1)  # (E, E, B, D)
    return torch.linalg.vector_norm(diff, dim=-1).flatten(0, 1).amax(dim=0)


def ensemble_std(mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    mu_star = mean.mean(dim=0)
    var = (std.square() + mean.square()).mean(dim=0) - mu_star.square()
    return var.clamp_min(0.0).sum(dim=-1).sqrt()


ESTIMATORS: dict[str, Estimator] = {
    "max_aleatoric": max_aleatoric,
    "max_pairwise_diff": max_pairwise_diff,
    "ensemble_std": ensemble_std,
}


def estimate(name: str, mean: torch.Tensor, std: torch.Tensor, scope: str = "all") -> torch.Tensor:
    """u of estimator ``name`` under ``scope``: mean, std (E, B, obs_dim + 1) of [s' - s, r] of the
    members the scope covers -> (B,). The whole output for max_aleatoric under "all", else next state."""
    if not (scope == "all" and name == "max_aleatoric"):
        mean, std = mean[..., :-1], std[..., :-1]
    return get_estimator(name)(mean, std)


def get_estimator(name: str) -> Estimator:
    from ocean_bench import OceanBenchError

    if name not in ESTIMATORS:
        raise OceanBenchError(f"unknown uncertainty estimator {name!r}; valid: {', '.join(ESTIMATORS)}")
    return ESTIMATORS[name]
