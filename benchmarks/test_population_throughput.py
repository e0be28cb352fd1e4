"""Population training throughput (issue 18; walker2d sizes: obs 17, act 6; batch 256 per seed).
Run: ``pytest benchmarks/test_population_throughput.py --benchmark-only``.

Each records ``seed_steps_per_s`` = population steps/s x P in ``extra_info``; no assertions on speed.
``OCEAN_BENCH_DEVICE=cuda`` runs them on the GPU (``scripts/gpu_check.sh``)."""

import os

import pytest
import torch

from ocean_bench.agents.sac import SAC
from ocean_bench.config import AgentConfig

OBS, ACT, B = 17, 6, 256
DEVICE = os.environ.get("OCEAN_BENCH_DEVICE", "cpu")


def _sync():
    if DEVICE.startswith("cuda"):
        torch.cuda.synchronize()


def _batch(P, device="cpu"):
    return {"observations": torch.randn(P, B, OBS, device=device),
            "actions": torch.rand(P, B, ACT, device=device) * 2 - 1, "rewards": torch.randn(P, B, device=device),
            "next_observations": torch.randn(P, B, OBS, device=device), "terminals": torch.zeros(P, B, device=device)}


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("population", [1, 4, 8, 16])
def test_sac_update_population(benchmark, population, precision):
    """One gradient step of P seeds' SAC (critics, actor, temperature, targets) as one batched update."""
    sac = SAC(AgentConfig(precision=precision), OBS, ACT, DEVICE, seeds=list(range(population)))
    batch = _batch(population, DEVICE)
    for _ in range(5):
        sac.update(batch)

    def update():
        sac.update(batch)
        _sync()

    benchmark.pedantic(update, rounds=max(20, 160 // population), iterations=1, warmup_rounds=3)
    benchmark.extra_info["population"] = population
    benchmark.extra_info["seed_steps_per_s"] = population / benchmark.stats["mean"]


ROLLOUT_BATCH, LENGTH, N_EXPLORE, STEPS = 5_000, 5, 10, 1_000


@pytest.mark.parametrize("population", [1, 8])
def test_mopo_ocean_population_step(benchmark, population):
    """One MOPO+OCEAN "population step": a refill (5,000 states per seed, h = 5, n = 10: 11 model rows
    per state and step, all seeds' rows through the one shared 7-member model) and 1,000 gradient
    steps of P seeds, on synthetic data (walker2d sizes, 50,000 dataset rows). Records the seconds
    per seed of each part."""
    import time

    from ocean_bench.agents.mopo import MOPO
    from ocean_bench.buffer import ReplayBuffer
    from ocean_bench.config import DynamicsConfig, RolloutConfig
    from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
    from ocean_bench.envs import termination_fn
    from ocean_bench.rng import SeedGenerators
    from ocean_bench.rollout import make_rollout

    P, seeds = population, list(range(population))
    torch.manual_seed(0)
    model = DynamicsModel(EnsembleDynamics(OBS, ACT, DynamicsConfig()).to(DEVICE), termination_fn("halfcheetah"))
    agent = MOPO(AgentConfig(), OBS, ACT, penalty_coef=1.0, device=DEVICE, seeds=seeds)
    n = 50_000
    real = ReplayBuffer(n, OBS, ACT, DEVICE)
    rows = {"observations": torch.randn(1, n, OBS), "actions": torch.rand(1, n, ACT) * 2 - 1,
            "rewards": torch.randn(1, n), "next_observations": torch.randn(1, n, OBS), "terminals": torch.zeros(1, n)}
    real.add({k: v.to(DEVICE) for k, v in rows.items()})
    fake = ReplayBuffer(ROLLOUT_BATCH * LENGTH * 5, OBS, ACT, DEVICE, population=P)
    strategy = make_rollout(RolloutConfig(strategy="ocean", n=N_EXPLORE), LENGTH)
    strategy.prepare(model, real.data["observations"][0, :n], real.data["actions"][0, :n])
    rng = SeedGenerators(seeds, DEVICE)
    parts = {"rollout_s": 0.0, "update_s": 0.0}

    def population_step():
        t = time.perf_counter()
        trans, _ = strategy.rollout(real.sample(ROLLOUT_BATCH, rng)["observations"], agent.rollout_policy, model, rng)
        trans["rewards"] = agent.model_reward(trans["rewards"], trans["uncertainty"])
        fake.add(trans, trans["valid"])
        _sync()
        parts["rollout_s"] += time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(STEPS):
            rb, fb = real.sample(B // 20, rng), fake.sample(B - B // 20, rng)
            agent.update({k: torch.cat([rb[k], fb[k]], dim=1) for k in rb})
        _sync()
        parts["update_s"] += time.perf_counter() - t

    benchmark.pedantic(population_step, rounds=1, iterations=1, warmup_rounds=0)
    benchmark.extra_info["population"] = P
    benchmark.extra_info["seconds_per_seed"] = benchmark.stats["mean"] / P
    benchmark.extra_info.update({f"{k}_per_seed": v / P for k, v in parts.items()})
