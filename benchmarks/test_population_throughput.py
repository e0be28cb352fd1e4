"""Population training throughput (issue 18; walker2d sizes: obs 17, act 6; batch 256 per seed).
Run: ``pytest benchmarks/test_population_throughput.py --benchmark-only``.

Each records ``seed_steps_per_s`` = population steps/s x P in ``extra_info``; no assertions on speed."""

import pytest
import torch

from ocean_bench.agents.sac import SAC
from ocean_bench.config import AgentConfig

OBS, ACT, B = 17, 6, 256


def _batch(P, device="cpu"):
    return {"observations": torch.randn(P, B, OBS, device=device),
            "actions": torch.rand(P, B, ACT, device=device) * 2 - 1, "rewards": torch.randn(P, B, device=device),
            "next_observations": torch.randn(P, B, OBS, device=device), "terminals": torch.zeros(P, B, device=device)}


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("population", [1, 4, 8])
def test_sac_update_population(benchmark, population, precision):
    """One gradient step of P seeds' SAC (critics, actor, temperature, targets) as one batched update."""
    sac, batch = SAC(AgentConfig(precision=precision), OBS, ACT, seeds=list(range(population))), _batch(population)
    for _ in range(5):
        sac.update(batch)
    benchmark.pedantic(sac.update, args=(batch,), rounds=max(20, 160 // population), iterations=1, warmup_rounds=3)
    benchmark.extra_info["population"] = population
    benchmark.extra_info["seed_steps_per_s"] = population / benchmark.stats["mean"]
