import copy
import math

import pytest
import torch
from state_fixtures import assert_states_equal

from ocean_bench.agents.mopo import MOPO
from ocean_bench.agents.sac import SAC
from ocean_bench.config import AgentConfig
from ocean_bench.nn import TanhGaussianActor


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    torch.manual_seed(0)
    actor = TanhGaussianActor(4, 3, (16,))
    obs = torch.randn(50, 4)
    g = torch.Generator().manual_seed(1)
    action, logp, det = actor(obs, g)
    mu, log_std = actor.head(actor.trunk(obs)).chunk(2, -1)
    std = log_std.clamp(-5, 2).exp()
    pre = torch.atanh(action.clamp(-1 + 1e-6, 1 - 1e-6)).double()
    base = torch.distributions.Normal(mu.double(), std.double())
    want = (base.log_prob(pre) - torch.log1p(-torch.tanh(pre) ** 2)).sum(-1)
    ok = action.abs().amax(-1) < 0.999  # away from saturation, where atanh is ill-conditioned
    torch.testing.assert_close(logp.double()[ok], want[ok], atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(det, torch.tanh(mu))


def _batch(n=256, obs_dim=4, act_dim=2, P=1):
    return {"observations": torch.randn(P, n, obs_dim), "actions": torch.rand(P, n, act_dim) * 2 - 1,
            "rewards": torch.randn(P, n), "next_observations": torch.randn(P, n, obs_dim),
            "terminals": torch.zeros(P, n)}


def test_sac_update_learns_a_constant_reward():
    """With reward 1 everywhere and no terminals, Q converges towards 1 / (1 - gamma) minus the
    entropy terms; after some steps Q must have clearly grown and all losses be finite."""
    torch.manual_seed(0)
    cfg = AgentConfig(hidden=(32, 32), critic_lr=1e-3, gamma=0.9)
    sac = SAC(cfg, 4, 2)
    batch = _batch()
    batch["rewards"] = torch.ones(1, 256)
    q0 = sac.critic(batch["observations"], batch["actions"]).mean().item()
    for _ in range(300):
        info = sac.update(batch)
    q1 = sac.critic(batch["observations"], batch["actions"]).mean().item()
    assert all(math.isfinite(float(v)) for v in info.values())
    assert q1 > q0 + 3.0
    # targets move slowly towards the critic (Polyak)
    for p, pt in zip(sac.critic.parameters(), sac.critic_target.parameters()):
        assert not torch.equal(p, pt)


def test_alpha_tracks_target_entropy():
    torch.manual_seed(0)
    sac = SAC(AgentConfig(hidden=(16,), alpha_lr=1e-2), 4, 2)
    batch = _batch()
    for _ in range(100):
        sac.update(batch)
    # a fresh actor has entropy above -|A|, so alpha must have decreased from 1
    assert sac.log_alpha.exp().item() < 1.0


def test_twin_critic_members_are_independent():
    sac = SAC(AgentConfig(hidden=(16,)), 4, 2)
    q = sac.critic(torch.randn(1, 8, 4), torch.randn(1, 8, 2))
    assert q.shape == (1, 2, 8) and not torch.allclose(q[0, 0], q[0, 1])


def test_mopo_penalises_reward():
    agent = MOPO(AgentConfig(hidden=(8,)), 4, 2, penalty_coef=2.5)
    r = agent.model_reward(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.2, 1.0]]))
    torch.testing.assert_close(r, torch.tensor([[0.5, -2.5]]))


def test_state_dict_roundtrip():
    torch.manual_seed(0)
    a, b = SAC(AgentConfig(hidden=(8,)), 4, 2), SAC(AgentConfig(hidden=(8,)), 4, 2)
    a.update(_batch())
    b.load_state_dict(copy.deepcopy(a.state_dict()))  # as from a file: an optimizer aliases a live state's tensors
    obs = torch.randn(1, 3, 4)
    torch.testing.assert_close(a.act(obs), b.act(obs))
    # the update's random stream is part of the state: both continue identically
    batch = _batch()
    la, lb = a.update(batch), b.update(batch)
    assert all(torch.equal(la[k], lb[k]) for k in la)


def _twin_agents(**cfg):
    """An fp32 and a bf16 SAC with the same weights."""
    torch.manual_seed(0)
    fp32 = SAC(AgentConfig(hidden=(64, 64), **cfg), 4, 2)
    bf16 = SAC(AgentConfig(hidden=(64, 64), precision="bf16", **cfg), 4, 2)
    bf16.load_state_dict(fp32.state_dict())
    return fp32, bf16


def test_bf16_agent_rounds_only_the_hidden_matmuls():
    """agent.precision = bf16: outputs stay fp32 and within bf16 rounding of the fp32 networks',
    but differ from them (the hidden layers really run in bf16); the output layers run in fp32."""
    fp32, bf16 = _twin_agents()
    obs, act = torch.randn(1, 128, 4), torch.rand(1, 128, 2) * 2 - 1
    q32, q16 = fp32.critic(obs, act), bf16.critic(obs, act)
    assert q16.dtype == torch.float32 and not torch.equal(q16, q32)
    torch.testing.assert_close(q16, q32, atol=0.02, rtol=0.02)
    m32, s32 = fp32.actor.gaussian(obs)
    m16, s16 = bf16.actor.gaussian(obs)
    assert m16.dtype == torch.float32 and not torch.equal(m16, m32)
    torch.testing.assert_close(m16, m32, atol=0.02, rtol=0.02)
    torch.testing.assert_close(s16, s32, atol=0.02, rtol=0.02)
    # the output layer alone, fed the same fp32 features, is exactly the fp32 layer
    feats = torch.relu(torch.randn(2, 128, 64))
    torch.testing.assert_close(bf16.critic.net.out(feats), fp32.critic.net.out(feats), atol=0, rtol=0)
    torch.testing.assert_close(bf16.actor.net.out(feats[:1]), fp32.actor.net.out(feats[:1]), atol=0, rtol=0)


def test_bf16_agent_learns_like_fp32_with_fp32_state_and_is_deterministic():
    """The constant-reward problem above: bf16 reaches the fp32 agent's Q within a few percent;
    parameters, gradients and Adam's state stay fp32; the same seed gives the same numbers."""
    batch = _batch()
    batch["rewards"] = torch.ones(1, 256)
    qs = []
    for precision in ("fp32", "bf16", "bf16"):
        torch.manual_seed(0)
        sac = SAC(AgentConfig(hidden=(32, 32), critic_lr=1e-3, gamma=0.9, precision=precision), 4, 2)
        for _ in range(300):
            sac.update(batch)
        assert all(p.dtype == torch.float32 and p.grad.dtype == torch.float32 for p in sac.critic.parameters())
        assert all(s["exp_avg"].dtype == torch.float32 for s in sac.critic_opt.state.values())
        qs.append(sac.critic(batch["observations"], batch["actions"]).mean().item())
    assert qs[1] == qs[2]
    assert qs[1] != qs[0] and abs(qs[1] - qs[0]) < 0.05 * abs(qs[0]), qs


def test_agent_precision_is_validated_and_fp32_stays_out_of_the_hash():
    import dataclasses

    from ocean_bench import OceanBenchError
    from ocean_bench.config import RunSpec

    with pytest.raises(OceanBenchError, match="agent precision"):
        AgentConfig(precision="fp16")
    spec = RunSpec()
    # the default spec's hash since the fidelity defaults (issue 17: lr schedule, all-member
    # uncertainty, bootstrap, noise centre, tail evaluations, ...) changed what a default run does;
    # fp32 stays out of it (``HASHED_IF_CHANGED``), so a change here means run ids moved
    assert spec.config_hash == "0ef0569897c1"
    d = spec.to_dict()
    assert d["agent"]["precision"] == "fp32"
    bf16 = dataclasses.replace(spec, agent=AgentConfig(precision="bf16"))
    assert bf16.config_hash != spec.config_hash


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("algo", ["mopo", "sac"])
def test_a_seed_in_a_population_equals_the_seed_alone(algo, precision):
    """Seed 3 trained in a population of seeds 0..7 (one batched agent) gives bit for bit the losses
    and the state (its slice: networks, Adam moments, temperature, random stream) of seed 3 trained
    alone, update after update: batched matmuls compute each member's slice as the single one does,
    the summed loss gives each member its own gradient, and every draw is from the seed's generator."""
    from ocean_bench.population import member_state

    cfg = AgentConfig(algo=algo, hidden=(32, 32), precision=precision)
    make = (lambda seeds: MOPO(cfg, 4, 2, 1.0, seeds=seeds)) if algo == "mopo" else \
        (lambda seeds: SAC(cfg, 4, 2, seeds=seeds))
    pop, alone = make(list(range(8))), make([3])
    assert_states_equal(member_state(pop.state_dict(), 3, 8), alone.state_dict())  # initialised as alone
    for step in range(1, 21):
        batch = _batch(64, P=8)
        pop.set_step(step, 20)
        alone.set_step(step, 20)
        lp, la = pop.update(batch), alone.update({k: v[3:4] for k, v in batch.items()})
        assert all(torch.equal(lp[k][3:4], la[k]) for k in la), step
    assert_states_equal(member_state(pop.state_dict(), 3, 8), alone.state_dict())
    obs = torch.randn(8, 5, 4)
    assert torch.equal(pop.act(obs)[3:4], alone.act(obs[3:4]))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("P", [2, 8])
def test_a_seed_acts_and_values_in_a_population_as_alone_at_any_batch_size(P, precision):
    """At hopper's sizes (11 observations, 3 actions, 256 x 256) and every batch size, seed p's
    deterministic actions and Q-values in a population of P are those of seed p alone, bit for bit. The
    batch of an evaluation is its episode count: with 5 final episodes (the ``test`` and ``ci``
    profiles) MKL's batched matmul rounded seed 1's output layer differently among companions (its
    slice started off a 64-byte boundary), and the final score differed in the 8th digit."""
    cfg = AgentConfig(algo="mopo", precision=precision)
    pop, alone = MOPO(cfg, 11, 3, 1.0, seeds=list(range(P))), MOPO(cfg, 11, 3, 1.0, seeds=[P - 1])
    torch.manual_seed(0)
    for rows in [*range(1, 18), 100, 101, 255, 1001]:
        obs, act = torch.randn(P, rows, 11), torch.rand(P, rows, 3) * 2 - 1
        with torch.no_grad():
            assert torch.equal(pop.act(obs)[P - 1:], alone.act(obs[P - 1:])), rows
            assert torch.equal(pop.critic(obs, act)[P - 1:], alone.critic(obs[P - 1:], act[P - 1:])), rows


def test_a_seed_updates_in_a_population_as_alone_at_an_odd_batch_size():
    """An update batch of 37 rows (not a multiple of 16) runs the networks seed by seed: losses and
    state of seed 2 among 4 are still those of seed 2 alone, forward and backward."""
    from ocean_bench.population import member_state

    cfg = AgentConfig(algo="mopo", hidden=(64, 64))
    pop, alone = MOPO(cfg, 11, 3, 1.0, seeds=[0, 1, 2, 3]), MOPO(cfg, 11, 3, 1.0, seeds=[2])
    torch.manual_seed(0)
    for step in range(1, 6):
        batch = _batch(37, 11, 3, P=4)
        pop.set_step(step, 5)
        alone.set_step(step, 5)
        lp, la = pop.update(batch), alone.update({k: v[2:3] for k, v in batch.items()})
        assert all(torch.equal(lp[k][2:3], la[k]) for k in la), step
    assert_states_equal(member_state(pop.state_dict(), 2, 4), alone.state_dict())


def test_population_members_are_different_seeds_with_their_own_losses():
    """Members start from their own seeds' weights, and a batch that only changes seed 1's rows
    changes only seed 1's losses and parameters."""
    pop = SAC(AgentConfig(hidden=(16,)), 4, 2, seeds=[0, 1])
    w = pop.actor.net.hidden[0].weight
    assert not torch.equal(w[0], w[1])
    twin = SAC(AgentConfig(hidden=(16,)), 4, 2, seeds=[0, 1])
    batch = _batch(32, P=2)
    other = {k: v.clone() for k, v in batch.items()}
    other["rewards"][1] += 5.0
    la, lb = pop.update(batch), twin.update(other)
    assert torch.equal(la["critic_loss"][0], lb["critic_loss"][0])
    assert not torch.equal(la["critic_loss"][1], lb["critic_loss"][1])
    wa, wb = pop.critic.net.hidden[0].weight, twin.critic.net.hidden[0].weight
    assert torch.equal(wa[:2], wb[:2]) and not torch.equal(wa[2:], wb[2:])  # seed-major: seed 1 owns 2, 3
