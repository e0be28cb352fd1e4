"""Rollout strategies: how the model buffer is filled, for a population of P seeds. One interface
(:mod:`ocean_bench.rollout.base`), four strategies built in, more from plugins
(:mod:`ocean_bench.plugins`, group ``ocean_bench.rollouts``)."""

from __future__ import annotations

from ocean_bench import plugins
from ocean_bench.config import RolloutConfig, find_plugin
from ocean_bench.rollout.base import STAT_KEYS, RolloutStrategy, Transitions
from ocean_bench.rollout.mbpo import MBPORollout, NoiseRollout, TruncationRollout
from ocean_bench.rollout.ocean import OceanRollout

STRATEGIES: dict[str, type[RolloutStrategy]] = {
    "mbpo": MBPORollout,
    "noise": NoiseRollout,
    "truncation": TruncationRollout,
    "ocean": OceanRollout,
}


def strategy_class(name: str) -> type[RolloutStrategy]:
    """The class of built-in strategy ``name`` or of the rollout plugin of that name."""
    return STRATEGIES[name] if name in STRATEGIES else plugins.load(find_plugin("rollout", name))


def make_rollout(cfg: RolloutConfig, rollout_length: int, penalty_estimator: str = "max_aleatoric"):
    return strategy_class(cfg.strategy)(cfg, rollout_length, penalty_estimator)


__all__ = ["make_rollout", "strategy_class", "RolloutStrategy", "Transitions", "STRATEGIES", "STAT_KEYS"]
