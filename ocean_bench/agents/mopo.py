"""MOPO (Yu et al. 2020): SAC on a mix of real and model transitions whose rewards are
penalised by the model's uncertainty, r~ = r - coef * u(s, a)."""

from __future__ import annotations

import torch

from ocean_bench.agents.sac import SAC
from ocean_bench.config import AgentConfig


class MOPO(SAC):
    """The penalty uses ``penalty_estimator`` (SAC's default: max aleatoric, as in MOPO)."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, penalty_coef: float,
                 device: str = "cpu", seeds: list[int] | tuple[int, ...] = (0,)) -> None:
        super().__init__(cfg, obs_dim, act_dim, device, seeds=seeds)
        self.penalty_coef = penalty_coef

    def model_reward(self, rewards: torch.Tensor, uncertainty: torch.Tensor) -> torch.Tensor:
        """(P, M), (P, M) -> (P, M) penalised reward stored in the model buffer."""
        return rewards - self.penalty_coef * uncertainty
