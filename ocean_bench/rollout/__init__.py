"""Rollout strategies: how the model buffer is filled, for a population of P seeds. One interface
(:mod:`ocean_bench.rollout.base`), four strategies."""

from __future__ import annotations

from ocean_bench.config import RolloutConfig
from ocean_bench.rollout.base import STAT_KEYS, RolloutStrategy, Transitions
from ocean_bench.rollout.mbpo import MBPORollout, NoiseRollout, TruncationRollout
from ocean_bench.rollout.ocean import OceanRollout

STRATEGIES: dict[str, type[RolloutStrategy]] = {
    "mbpo": MBPORollout,
    "noise": NoiseRollout,
    "truncation": TruncationRollout,
    "ocean": OceanRollout,
}


def make_rollout(cfg: RolloutConfig, rollout_length: int, penalty_estimator: str = "max_aleatoric"):
    return STRATEGIES[cfg.strategy](cfg, rollout_length, penalty_estimator)


__all__ = ["make_rollout", "RolloutStrategy", "Transitions", "STRATEGIES", "STAT_KEYS"]
