"""Throughput of the model-free baselines' gradient steps (walker2d sizes: obs 17, act 6; batch 256;
OfflineRL-Kit's default networks; one seed, P = 1). Run: ``pytest benchmarks --benchmark-only``. Rates
go to ``extra_info``; no assertions on speed."""

import pytest
import torch

from ocean_bench.agents.cql import CQL
from ocean_bench.agents.iql import IQL
from ocean_bench.agents.td3bc import TD3BC
from ocean_bench.config import AgentConfig

OBS, ACT, B = 17, 6, 256


def _batch(n=B):
    """One seed's batch (a population of one): (1, n, ...) tensors."""
    return {"observations": torch.randn(1, n, OBS), "actions": torch.rand(1, n, ACT) * 2 - 1,
            "rewards": torch.randn(1, n), "next_observations": torch.randn(1, n, OBS), "terminals": torch.zeros(1, n)}


def _steps(agent, steps: int) -> None:
    for _ in range(steps):
        agent.update(_batch())


@pytest.mark.parametrize("algo", ["cql", "iql"])
def test_model_free_update(benchmark, algo):
    """One gradient step: CQL (SAC + CQL(H), R = 10, [256, 256, 256]); IQL (V, Q, actor, [256, 256])."""
    torch.manual_seed(0)
    agent = CQL(AgentConfig(algo="cql"), OBS, ACT, cql_weight=5.0) if algo == "cql" else IQL(
        AgentConfig(algo="iql"), OBS, ACT)
    batch = _batch()
    _steps(agent, 3)
    benchmark.pedantic(agent.update, args=(batch,), rounds=10 if algo == "cql" else 50, iterations=1,
                       warmup_rounds=1)
    benchmark.extra_info["steps_per_s"] = 1.0 / benchmark.stats["mean"]


def test_td3bc_two_steps(benchmark):
    """Two TD3+BC steps (critics twice, the actor and the targets once: policy_freq 2)."""
    torch.manual_seed(0)
    agent, batch = TD3BC(AgentConfig(algo="td3bc"), OBS, ACT), _batch()
    step = iter(range(1, 1 << 30))

    def two():
        for _ in range(2):
            agent.set_step(next(step), 0)
            agent.update(batch)

    two()
    benchmark.pedantic(two, rounds=50, iterations=1, warmup_rounds=2)
    benchmark.extra_info["steps_per_s"] = 2.0 / benchmark.stats["mean"]
