"""Throughput of the COMBO and RAMBO steps (walker2d sizes: obs 17, act 6; batch 256; OfflineRL-Kit's
default networks). Run: ``pytest benchmarks --benchmark-only``. Rates go to ``extra_info``."""

import pytest
import torch

from ocean_bench.agents.combo import COMBO
from ocean_bench.agents.rambo import RAMBO
from ocean_bench.buffer import ReplayBuffer
from ocean_bench.config import AgentConfig, DynamicsConfig
from ocean_bench.dynamics.ensemble import EnsembleDynamics
from ocean_bench.envs import termination_fn
from ocean_bench.rng import SeedGenerators

OBS, ACT, B = 17, 6, 256


def _batch(n=B):
    return {"observations": torch.randn(n, OBS), "actions": torch.rand(n, ACT) * 2 - 1, "rewards": torch.randn(n),
            "next_observations": torch.randn(n, OBS), "terminals": torch.zeros(n)}


def _combo(precision="fp32"):
    torch.manual_seed(0)
    return COMBO(AgentConfig(algo="combo", precision=precision), OBS, ACT, cql_weight=5.0, real_ratio=0.5)


def test_combo_critic_step(benchmark):
    """The critic's step alone: TD + CQL(H) with R = 10 (3 * 10 * 256 extra Q rows per critic)."""
    agent, batch = _combo(), _batch()

    def step():
        loss, _ = agent.critic_loss(batch)
        agent.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        agent.critic_opt.step()

    for _ in range(3):
        step()
    benchmark.pedantic(step, rounds=50, iterations=1, warmup_rounds=2)
    benchmark.extra_info["steps_per_s"] = 1.0 / benchmark.stats["mean"]


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_combo_update(benchmark, precision):
    """A full COMBO gradient step (actor, temperature, critics with the conservative term, targets)."""
    agent, batch = _combo(precision), _batch()
    for _ in range(3):
        agent.update(batch)
    benchmark.pedantic(agent.update, args=(batch,), rounds=50, iterations=1, warmup_rounds=2)
    benchmark.extra_info["steps_per_s"] = 1.0 / benchmark.stats["mean"]


def test_rambo_adversarial_step(benchmark):
    """One adversarial model step: policy action, elite sample, advantage from the critics, mixture
    log-likelihood, NLL on a real batch of 256, backward and Adam on the 7 x 4 x 200 ensemble."""
    torch.manual_seed(0)
    agent = RAMBO(AgentConfig(algo="rambo"), OBS, ACT, adv_weight=3e-4, rollout_length=5)
    ens = EnsembleDynamics(OBS, ACT, DynamicsConfig())
    opt = agent._adversary_optimizer(ens)
    real = ReplayBuffer(10_000, OBS, ACT)  # the dataset buffer: (1, n, ...) rows every seed samples
    real.add({k: v.unsqueeze(0) for k, v in _batch(10_000).items()})
    term = termination_fn("walker2d")
    rng = SeedGenerators([0])  # the one seed's data stream
    obs = real.sample(B, rng)["observations"]  # (1, B, OBS)

    def step():
        act, _ = agent.rollout_policy(obs, rng)
        loss, _, _ = agent.adversarial_loss(ens, term, obs, act, real.sample(B, rng), rng)
        opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        opt.step()

    for _ in range(3):
        step()
    benchmark.pedantic(step, rounds=50, iterations=1, warmup_rounds=2)
    benchmark.extra_info["steps_per_s"] = 1.0 / benchmark.stats["mean"]
