"""Throughput benchmarks (walker2d sizes: obs 17, act 6). Run: ``pytest benchmarks --benchmark-only``.

Each records its rate in ``extra_info`` (steps/s or transitions/s); no assertions on speed."""

import pytest
import torch

from ocean_bench.agents.sac import SAC
from ocean_bench.config import AgentConfig, DynamicsConfig, RolloutConfig
from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
from ocean_bench.dynamics.train import make_optimizer, train_step
from ocean_bench.envs import termination_fn
from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout import make_rollout

OBS, ACT, B = 17, 6, 256
N_STATES = 50_000


def _batch():
    return {"observations": torch.randn(B, OBS), "actions": torch.rand(B, ACT) * 2 - 1, "rewards": torch.randn(B),
            "next_observations": torch.randn(B, OBS), "terminals": torch.zeros(B)}


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_sac_update(benchmark, precision):
    torch.manual_seed(0)
    sac, batch = SAC(AgentConfig(precision=precision), OBS, ACT), _batch()
    for _ in range(5):
        sac.update(batch)
    benchmark.pedantic(sac.update, args=(batch,), rounds=200, iterations=1, warmup_rounds=5)
    benchmark.extra_info["steps_per_s"] = 1.0 / benchmark.stats["mean"]


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_dynamics_train_step(benchmark, precision):
    torch.manual_seed(0)
    cfg = DynamicsConfig(precision=precision)
    model = EnsembleDynamics(OBS, ACT, cfg)
    opt = make_optimizer(model)
    x, y = torch.randn(cfg.num_members, B, OBS + ACT), torch.randn(cfg.num_members, B, OBS + 1)

    benchmark.pedantic(train_step, args=(model, opt, x, y), rounds=100, iterations=1, warmup_rounds=3)
    benchmark.extra_info["steps_per_s"] = 1.0 / benchmark.stats["mean"]


def _model(num_elites, precision="fp32"):
    torch.manual_seed(0)
    ens = EnsembleDynamics(OBS, ACT, DynamicsConfig(num_elites=num_elites))
    return DynamicsModel(ens, termination_fn("walker2d"), precision=precision)


@pytest.mark.parametrize("num_elites,precision", [(5, "fp32"), (7, "fp32"), (5, "bf16")])
def test_model_step_with_uncertainty(benchmark, num_elites, precision):
    """One model step (sample + max aleatoric) on 50,000 states; forwards the elites only."""
    model = _model(num_elites, precision)
    obs, act = torch.randn(N_STATES, OBS), torch.rand(N_STATES, ACT) * 2 - 1
    rng = SeedGenerators([0])
    member, noise = model.random_members(rng, N_STATES)[0], rng.randn(N_STATES, OBS + 1)[0]
    benchmark.pedantic(model.step, args=(obs, act, member, ("max_aleatoric",), noise), rounds=5, iterations=1,
                       warmup_rounds=1)
    benchmark.extra_info["transitions_per_s"] = N_STATES / benchmark.stats["mean"]


def _policy():
    """SAC's actor as a P = 1 rollout policy: obs (1, N, OBS), rng -> (1, N, ACT) x 2."""
    torch.manual_seed(1)
    act = SAC(AgentConfig(), OBS, ACT).rollout_policy

    def policy(obs, rng):
        sample, mean = act(obs[0], rng.gens[0])
        return sample.unsqueeze(0), mean.unsqueeze(0)
    return policy


@pytest.mark.parametrize("strategy,precision", [("mbpo", "fp32"), ("ocean", "fp32"), ("ocean", "bf16")])
def test_rollout_one_step(benchmark, strategy, precision):
    """A one-step refill from 50,000 states: MBPO vs OCEAN (n = 10: 11 model rows per state)."""
    model, policy = _model(5, precision), _policy()
    strat = make_rollout(RolloutConfig(strategy=strategy, n=10), rollout_length=1)
    strat.u_max = 1e9
    obs = torch.randn(1, N_STATES, OBS)
    benchmark.pedantic(strat.rollout, args=(obs, policy, model, SeedGenerators([0])), rounds=3, iterations=1,
                       warmup_rounds=1)
    benchmark.extra_info["stored_transitions_per_s"] = N_STATES / benchmark.stats["mean"]
    benchmark.extra_info["model_rows_per_s"] = N_STATES * (11 if strategy == "ocean" else 1) / benchmark.stats["mean"]
