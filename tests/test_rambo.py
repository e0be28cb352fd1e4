"""RAMBO: observation normaliser, BC pretraining, the densities, the adversarial update lowering the
model's value of the policy, the update schedule, and end-to-end runs with MBPO and OCEAN rollouts."""

import dataclasses
import math

import pandas as pd
import pytest
import torch
from test_end_to_end import EXPECTED_COLUMNS, assert_resumes_identically, tiny_spec
from torch import nn

from ocean_bench import OceanBenchError
from ocean_bench.agents import make_agent
from ocean_bench.agents.rambo import RAMBO, ObsNormalizer, actor_log_prob, mixture_log_prob
from ocean_bench.buffer import ReplayBuffer
from ocean_bench.config import AgentConfig, DynamicsConfig, RunSpec
from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
from ocean_bench.rng import SeedGenerators
from ocean_bench.store import read_manifest
from ocean_bench.train import resolved_settings, run

OBS, ACT = 2, 1


def _agent(adv_weight=1.0, seed=0, **kw) -> RAMBO:
    cfg = AgentConfig(algo="rambo", hidden=(32, 32), **kw)
    return RAMBO(cfg, OBS, ACT, adv_weight=adv_weight, rollout_length=3, seeds=[seed])


def _rng(seed=0) -> SeedGenerators:
    """The data stream of the one seed."""
    return SeedGenerators([seed])


def _buffer(n=512, seed=0) -> ReplayBuffer:
    """Toy data as the loop's dataset buffer (population 1): s ~ N(3, 2^2) per dimension,
    a = tanh(s_0 - 3) + noise, s' = s, r = 0."""
    g = torch.Generator().manual_seed(seed)
    obs = 3.0 + 2.0 * torch.randn(n, OBS, generator=g)
    act = (torch.tanh(obs[:, :1] - 3.0) + 0.05 * torch.randn(n, ACT, generator=g)).clamp(-1, 1)
    buf = ReplayBuffer(n, OBS, ACT)
    buf.add({k: v.unsqueeze(0) for k, v in {"observations": obs, "actions": act, "rewards": torch.zeros(n),
                                             "next_observations": obs.clone(), "terminals": torch.zeros(n)}.items()})
    return buf


def _rows(buf: ReplayBuffer, key: str, n: int | None = None) -> torch.Tensor:
    """The first n stored rows of ``key`` as the one seed's batch (1, n, ...)."""
    return buf.data[key][:, :int(buf.size[0]) if n is None else n]


def test_more_than_one_seed_is_refused():
    with pytest.raises(OceanBenchError, match=r"^RAMBO trains one seed per process .*per seed$") as exc:
        RAMBO(AgentConfig(algo="rambo", hidden=(8,)), OBS, ACT, adv_weight=1.0, rollout_length=3, seeds=[0, 1])
    assert "\n" not in str(exc.value)
    spec = RunSpec(agent=AgentConfig(algo="rambo"), data=tiny_spec().data)
    with pytest.raises(OceanBenchError, match="one seed per process"):
        make_agent(spec.agent, OBS, ACT, resolved_settings(spec), seeds=[0, 1])


def test_obs_normalizer_uses_population_stats_plus_eps():
    x = torch.tensor([[1.0, 5.0], [3.0, 5.0], [5.0, 5.0]])
    norm = ObsNormalizer(2)
    assert norm.mean.shape == norm.std.shape == (1, 1, 2)  # population first, as the agent's state
    torch.testing.assert_close(norm(x[None]), x[None])  # identity before fit
    norm.fit(x)
    std0 = math.sqrt(8 / 3) + 1e-3  # population std of (1, 3, 5); the constant column gets 0 + 1e-3
    want = torch.stack([(x[:, 0] - 3.0) / std0, torch.zeros(3)], dim=1)
    torch.testing.assert_close(norm(x[None]), want[None])


def test_actor_and_critics_see_normalised_observations_but_take_raw_ones():
    agent = _agent()
    buf = _buffer()
    agent.pretrain(buf, _rng())
    raw = _rows(buf, "observations", 5)                                      # (1, 5, OBS)
    z = (raw - agent.obs_norm.mean) / agent.obs_norm.std
    assert z.abs().max() < 5 and agent.obs_norm.mean.sub(3.0).abs().max() < 0.3
    torch.testing.assert_close(agent.act(raw), agent.actor.net(z, deterministic=True)[2])
    a = torch.zeros(1, 5, ACT)
    torch.testing.assert_close(agent.critic(raw, a), agent.critic.net(z, a))
    assert agent.critic(raw, a).shape == (1, 2, 5)
    torch.testing.assert_close(agent.critic_target(raw, a), agent.critic_target.net(z, a))
    torch.testing.assert_close(agent.rollout_policy(raw, _rng(3))[0], agent.actor.net(z, _rng(3))[0])
    # one set of statistics: the target critic's normaliser is the actor's
    assert agent.critic_target.normalizer is agent.actor.normalizer is agent.obs_norm


def test_actor_log_prob_matches_the_sampling_density():
    torch.manual_seed(0)
    agent = _agent()
    obs = torch.randn(1, 64, OBS)
    action, logp, _ = agent.actor.net(obs, _rng())
    ok = action.abs().amax(-1) < 0.99
    lp = actor_log_prob(agent.actor.net, obs, action)
    assert lp.shape == (1, 64)
    torch.testing.assert_close(lp[ok], logp[ok], atol=2e-3, rtol=1e-3)
    assert torch.isfinite(actor_log_prob(agent.actor.net, obs, torch.ones(1, 64, ACT))).all()


def test_mixture_log_prob_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean, logvar = torch.randn(3, 5, 4, generator=g), torch.randn(3, 5, 4, generator=g)
    x = torch.randn(5, 4, generator=g)
    std = (0.5 * logvar).exp()
    comp = torch.distributions.Independent(torch.distributions.Normal(mean.transpose(0, 1), std.transpose(0, 1)), 1)
    mix = torch.distributions.MixtureSameFamily(torch.distributions.Categorical(torch.ones(5, 3)), comp)
    torch.testing.assert_close(mixture_log_prob(mean, logvar, x), mix.log_prob(x))


def test_bc_pretraining_reduces_the_bc_loss():
    agent = _agent(bc_epochs=30, bc_batch_size=64, bc_lr=1e-3)
    buf = _buffer()
    obs, act = _rows(buf, "observations"), _rows(buf, "actions")
    before = agent.bc_loss(obs, act).item()
    mse_before = (agent.act(obs) - act).square().mean().item()
    agent.pretrain(buf, _rng())
    assert agent.bc_losses.shape == (1, 30) and agent.bc_losses[0, -1] < agent.bc_losses[0, 0]
    assert agent.bc_loss(obs, act).item() < before - 1.0
    assert (agent.act(obs) - act).square().mean().item() < 0.5 * mse_before


def test_pretraining_and_adversarial_update_draw_only_from_the_seeds_streams():
    """The same seed gives the same actor, BC losses, model and diagnostics whatever the global RNG
    does after construction, and another data stream gives others: every draw is the seed's own."""
    out = []
    for glob, data in ((1, 0), (2, 0), (1, 5)):
        agent = _agent(bc_epochs=2, bc_batch_size=64, adv_update_freq=1, adv_steps=4, adv_batch_size=32)
        model = _toy_model()
        torch.manual_seed(glob)
        rng = _rng(data)
        agent.pretrain(_buffer(), rng)
        agent.update_model(1, model, _buffer(), rng)
        out.append((agent.bc_losses, agent.actor.net.net.out.weight.detach().clone(),
                    model.ensemble.net.out.weight.detach().clone(), agent.diagnostics()))
    (l1, a1, m1, d1), (l2, a2, m2, d2), (l3, a3, m3, _) = out
    assert torch.equal(l1, l2) and torch.equal(a1, a2) and torch.equal(m1, m2)
    assert all(torch.equal(d1[k], d2[k]) for k in d1)
    assert not torch.equal(l1, l3) and not torch.equal(m1, m3)


class FirstCoordCritic(nn.Module):
    """Q_j(s, a) = s_0 for both critics: (P, B, obs), (P, B, A) -> (P, 2, B)."""

    def forward(self, obs, act):
        P, B = obs.shape[:2]
        return obs[..., 0].unsqueeze(1).expand(P, 2, B)


def _toy_model(seed=0) -> DynamicsModel:
    torch.manual_seed(seed)
    ens = EnsembleDynamics(OBS, ACT, DynamicsConfig(num_members=3, num_elites=2, hidden=(32, 32),
                                                    weight_decay=(0.0, 0.0, 0.0)))
    buf = _buffer()
    ens.set_input_scaler(torch.cat([_rows(buf, "observations"), _rows(buf, "actions")], -1)[0])
    return DynamicsModel(ens, lambda next_obs: torch.zeros(len(next_obs), dtype=torch.bool))


@torch.no_grad()
def _model_value(agent: RAMBO, model: DynamicsModel, obs: torch.Tensor) -> float:
    """E over states and elites of the model's mean r + gamma * Q(s', .) with Q = s'_0, a = pi_det(s);
    obs (1, B, OBS)."""
    ens = model.ensemble
    mean, _ = ens(torch.cat([obs, agent.act(obs)], -1)[0], ens.elites)
    return float((mean[..., -1] + agent.cfg.gamma * (obs[0, :, 0] + mean[..., 0])).mean())


def test_adversarial_update_lowers_the_models_value_of_the_policy():
    """Q = s_0: transitions that raise s_0 or r have positive advantage. The adversarial term makes
    the model predict lower s'_0 and r than the NLL term alone (same data, same seeds)."""
    buf = _buffer()
    obs = _rows(buf, "observations", 256)
    values = {}
    for w in (0.0, 3.0):
        agent = _agent(adv_weight=w, adv_steps=60, adv_batch_size=128, adv_lr=1e-3, bc_epochs=5)
        agent.pretrain(buf, _rng())
        agent.critic = FirstCoordCritic()
        model = _toy_model()
        v0 = _model_value(agent, model, obs)
        info = agent.adversarial_update(model, buf, _rng(1))
        values[w] = (v0, _model_value(agent, model, obs))
        assert set(info) >= {"adv_loss", "nll_loss"} and all(v.shape == (1,) for v in info.values())
        assert all(torch.isfinite(v).all() for v in info.values())
    assert values[0.0][0] == values[3.0][0]
    assert values[3.0][1] < values[3.0][0] - 0.5
    assert values[3.0][1] < values[0.0][1] - 0.5


def test_adversarial_loss_gradient_is_the_score_weighted_by_advantage():
    """With adv_weight 1 the loss minus the NLL term is mean(A_std * log T); its value is recomputed
    here from the returned pieces, and the NLL term alone equals the dynamics' training loss."""
    from ocean_bench.dynamics.train import ensemble_loss

    buf = _buffer()
    agent = _agent(adv_weight=1.0)
    agent.critic = FirstCoordCritic()
    model = _toy_model()
    b = buf.sample(32, _rng())                                              # (1, 32, ...)
    act = agent.act(b["observations"])
    loss, next_obs, info = agent.adversarial_loss(model.ensemble, model.termination, b["observations"], act, b,
                                                  _rng(2))
    E = model.ensemble.cfg.num_members
    x = torch.cat([b["observations"], b["actions"]], -1)[0]
    y = torch.cat([b["next_observations"] - b["observations"], b["rewards"][..., None]], -1)[0]
    nll = ensemble_loss(model.ensemble, x.expand(E, *x.shape), y.expand(E, *y.shape))
    torch.testing.assert_close(info["nll_loss"], nll.detach().view(1))
    torch.testing.assert_close(loss.detach(), info["adv_loss"] + nll.detach())
    assert loss.shape == (1,) and next_obs.shape == (1, 32, OBS) and loss.requires_grad
    # the sampled next state is one elite's Gaussian draw from the seed's data stream
    rng = _rng(2)
    mean, logvar = model.ensemble(torch.cat([b["observations"], act], -1)[0], model.ensemble.elites)
    pick = rng.randint(len(model.ensemble.elites), 32)[0]
    rows = torch.arange(32)
    sample = mean[pick, rows] + (0.5 * logvar[pick, rows]).exp() * rng.randn(32, OBS + 1)[0]
    want = b["observations"][0] + sample[:, :-1]
    torch.testing.assert_close(next_obs[0], want.detach())


def test_update_model_schedule_changes_the_model_only_on_multiples():
    buf = _buffer()
    agent = _agent(adv_update_freq=3, adv_steps=4)
    agent.pretrain(buf, _rng())
    model = _toy_model()
    w0 = model.ensemble.net.layers[0].weight.clone()
    gen = _rng()
    assert [agent.update_model(s, model, buf, gen) for s in (1, 2)] == [False, False]
    assert torch.equal(model.ensemble.net.layers[0].weight, w0)
    assert agent.update_model(3, model, buf, gen) is True
    assert not torch.equal(model.ensemble.net.layers[0].weight, w0)
    assert _agent(adv_update_freq=0).update_model(1000, model, buf, gen) is False


def test_state_dict_restores_normaliser_and_adversary_optimizer():
    buf = _buffer()
    a = _agent(adv_update_freq=1, adv_steps=2)
    a.pretrain(buf, _rng())
    a.update_model(1, _toy_model(), buf, _rng())
    b = _agent()
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(b.obs_norm.mean, a.obs_norm.mean)
    assert torch.equal(torch.stack(b.rng.get_state()), torch.stack(a.rng.get_state()))  # the BC noise moved it
    assert not torch.equal(a.rng.get_state()[0], _agent().rng.get_state()[0])
    assert b.adv_opt is None and b._adv_opt_state is not None
    opt = b._adversary_optimizer(_toy_model().ensemble)
    assert opt.state_dict()["state"][0]["step"] == a.adv_opt.state_dict()["state"][0]["step"]


def test_settings_and_factory():
    spec = RunSpec(agent=AgentConfig(algo="rambo"), data=tiny_spec().data)
    s = resolved_settings(spec)
    assert (s["real_ratio"], s["rollout_freq"], s["rollout_length"], s["adv_weight"]) == (0.5, 250, 5, 3e-4)
    agent = make_agent(spec.agent, 11, 3, s)
    assert isinstance(agent, RAMBO) and agent.adv_rollout_length == 5 and agent.adv_weight == 3e-4


def _rambo_spec(strategy, agent_kw=None, **kw):
    spec = tiny_spec(strategy)
    agent = AgentConfig(**{"algo": "rambo", "rollout_batch_size": 400, "rollout_freq": 100, "bc_epochs": 1,
                           "adv_update_freq": 100, "adv_steps": 5, "adv_weight": 3e-2, **(agent_kw or {})})
    return RunSpec(**{**spec.__dict__, "agent": agent, **kw})


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["mbpo", "ocean"])
def test_rambo_runs_end_to_end(tmp_path, strategy):
    spec = _rambo_spec(strategy)
    df = run(spec, tmp_path)
    loaded = pd.read_parquet(tmp_path)
    assert set(loaded.columns) == EXPECTED_COLUMNS and len(df) == 2
    assert (loaded["algo"] == "rambo").all() and (loaded["rollout"] == strategy).all()
    for col in ("actor_loss", "critic_loss", "alpha", "q_mean", "normalized_score_mean"):
        assert loaded[col].notna().all() and loaded[col].map(math.isfinite).all(), col
    assert read_manifest(tmp_path, "test", spec.run_id)["settings"]["adv_weight"] == 3e-2
    if strategy == "ocean":
        assert loaded["rollout_u_max"].notna().all()


@pytest.mark.slow
def test_interrupted_rambo_run_resumes_to_identical_numbers(tmp_path):
    """Adversarial updates every 50 steps, rollouts at steps 1, 51, ..., 251, a checkpoint at 200: the
    update at 250 feeds the last refill, so its Adam state must survive the checkpoint."""
    spec = _rambo_spec("ocean", {"adv_update_freq": 50, "rollout_freq": 50}, total_steps=300)
    assert_resumes_identically(spec, tmp_path)


def test_bf16_agent_log_prob_and_adversarial_step():
    """agent.precision = bf16 in RAMBO: log pi(a|s) of the behaviour cloning is within bf16 rounding
    of the fp32 actor's with the same weights, and the adversarial model update runs finite."""
    torch.manual_seed(0)
    fp32, bf16 = _agent(), _agent(precision="bf16")
    bf16.load_state_dict(fp32.state_dict())
    obs, act = torch.randn(1, 64, OBS), torch.rand(1, 64, ACT) * 1.8 - 0.9
    lp32, lp16 = actor_log_prob(fp32.actor.net, obs, act), actor_log_prob(bf16.actor.net, obs, act)
    assert lp16.dtype == torch.float32 and not torch.equal(lp16, lp32)
    torch.testing.assert_close(lp16, lp32, atol=0.05, rtol=0.02)
    buf = _buffer()
    agent = _agent(adv_steps=5, adv_batch_size=64, bc_epochs=2, precision="bf16")
    agent.pretrain(buf, _rng())
    info = agent.adversarial_update(_toy_model(), buf, _rng(1))
    assert all(torch.isfinite(v).all() for v in info.values()), info


@pytest.mark.slow
@pytest.mark.parametrize("refresh", [False, True])
def test_u_max_is_computed_once_unless_asked(tmp_path, refresh):
    """Algorithm 1 computes u_max once after model training; RAMBO's adversarial updates change the
    model, and only ``refresh_u_max`` takes u_max again under the changed model."""
    spec = _rambo_spec("ocean")
    spec = RunSpec(**{**spec.__dict__, "rollout": dataclasses.replace(spec.rollout, refresh_u_max=refresh)})
    df = run(spec, tmp_path)
    assert len(df) == 2  # rows at steps 100 and 200; adversarial updates at 100 and 200
    first, second = df["rollout_u_max"]
    assert (first != second) == refresh
