"""CUDA checks of the population hot loop (skipped without a GPU; ``scripts/gpu_check.sh`` runs them).

- No host syncs: a population SAC update and an OCEAN rollout run under
  ``torch.cuda.set_sync_debug_mode("error")``, which raises on any synchronising call.
- Companion independence on CUDA: seed 3 in a population of 8 against seed 3 alone. cuBLAS may pick
  different kernels for different batch counts, so this is checked to a tolerance (1e-4 relative
  after 20 updates) and the largest difference is printed.
"""

import pytest
import torch

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")

OBS, ACT, B = 17, 6, 256


def _batch(P):
    g = torch.Generator(device="cuda").manual_seed(0)
    return {"observations": torch.randn(P, B, OBS, device="cuda", generator=g),
            "actions": torch.rand(P, B, ACT, device="cuda", generator=g) * 2 - 1,
            "rewards": torch.randn(P, B, device="cuda", generator=g),
            "next_observations": torch.randn(P, B, OBS, device="cuda", generator=g),
            "terminals": torch.zeros(P, B, device="cuda")}


def test_population_update_makes_no_host_sync():
    from ocean_bench.agents.mopo import MOPO
    from ocean_bench.config import AgentConfig

    agent = MOPO(AgentConfig(), OBS, ACT, 1.0, device="cuda", seeds=list(range(4)))
    batch = _batch(4)
    agent.update(batch)  # first call: lazy optimizer state
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for step in range(1, 4):
            agent.set_step(step, 10)
            agent.update(batch)
    finally:
        torch.cuda.set_sync_debug_mode("default")


def test_population_rollout_makes_no_host_sync():
    from ocean_bench.agents.mopo import MOPO
    from ocean_bench.config import AgentConfig, DynamicsConfig, RolloutConfig
    from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
    from ocean_bench.envs import termination_fn
    from ocean_bench.rng import SeedGenerators
    from ocean_bench.rollout import make_rollout

    model = DynamicsModel(EnsembleDynamics(OBS, ACT, DynamicsConfig()).cuda(), termination_fn("walker2d"))
    agent = MOPO(AgentConfig(), OBS, ACT, 1.0, device="cuda", seeds=[0, 1])
    strategy = make_rollout(RolloutConfig(strategy="ocean", n=10), 5)
    obs = torch.randn(2, 1000, OBS, device="cuda")
    strategy.prepare(model, obs[0], torch.rand(1000, ACT, device="cuda") * 2 - 1)
    rng = SeedGenerators([0, 1], "cuda")
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        trans, stats = strategy.rollout(obs, agent.rollout_policy, model, rng)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert trans["valid"].shape == (2, 5000) and stats["frac_explored"].shape == (2,)


def test_a_seed_in_a_population_matches_the_seed_alone_on_cuda():
    from ocean_bench.agents.sac import SAC
    from ocean_bench.config import AgentConfig

    pop = SAC(AgentConfig(), OBS, ACT, device="cuda", seeds=list(range(8)))
    alone = SAC(AgentConfig(), OBS, ACT, device="cuda", seeds=[3])
    batch = _batch(8)
    for _ in range(20):
        lp, la = pop.update(batch), alone.update({k: v[3:4] for k, v in batch.items()})
    worst = max(float(((lp[k][3] - la[k][0]).abs() / la[k][0].abs().clamp_min(1e-6)).max()) for k in la)
    print(f"largest relative difference of seed 3's losses after 20 updates: {worst:.2e}")
    assert worst < 1e-4
