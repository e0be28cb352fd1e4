"""COMBO: the conservative term on hand-checkable critics, its sign, the Lagrange multiplier, the
real/model split of the batch, and end-to-end runs with MBPO and OCEAN rollouts."""

import math

import pandas as pd
import pytest
import torch
from state_fixtures import assert_states_equal
from test_end_to_end import EXPECTED_COLUMNS, tiny_spec
from torch import nn

from ocean_bench.agents import make_agent
from ocean_bench.agents.combo import COMBO
from ocean_bench.config import AgentConfig, RunSpec
from ocean_bench.train import resolved_settings, run

OBS, ACT = 3, 2


class ConstLogProbActor(nn.Module):
    """Actions 0, log-density ``L`` everywhere: (P, B, obs) -> (P, B, A), (P, B), (P, B, A)."""

    def __init__(self, act_dim: int, log_prob: float) -> None:
        super().__init__()
        self.act_dim, self.log_prob = act_dim, log_prob

    def forward(self, obs, rng=None, deterministic=False):
        a = torch.zeros(*obs.shape[:2], self.act_dim)
        return a, torch.full(obs.shape[:2], self.log_prob), a


class StateSumCritic(nn.Module):
    """Q_j(s, a) = sum(s) + c_j, independent of the action: (P, B, obs), (P, B, A) -> (P, 2, B)."""

    def __init__(self, c=(1.0, 3.0)) -> None:
        super().__init__()
        self.c = torch.tensor(c)

    def forward(self, obs, act):
        return obs.sum(-1).unsqueeze(1) + self.c[:, None]


class ActionSumCritic(nn.Module):
    """Q_j(s, a) = sum(a), the same for both critics: (P, B, obs), (P, B, A) -> (P, 2, B)."""

    def forward(self, obs, act):
        s = act.sum(-1).unsqueeze(1)
        return s.expand(s.shape[0], 2, s.shape[2])


def _agent(beta=2.0, seeds=(0,), **kw) -> COMBO:
    cfg = AgentConfig(algo="combo", hidden=(16,), combo_critic_hidden=(16, 16), **kw)
    return COMBO(cfg, OBS, ACT, cql_weight=beta, real_ratio=0.5, seeds=seeds)


def _batch(n=8, P=1, seed=0):
    """(P, n, ...) tensors, a different batch per seed."""
    g = torch.Generator().manual_seed(seed)
    return {"observations": torch.randn(P, n, OBS, generator=g),
            "actions": torch.rand(P, n, ACT, generator=g) * 2 - 1, "rewards": torch.randn(P, n, generator=g),
            "next_observations": torch.randn(P, n, OBS, generator=g), "terminals": torch.zeros(P, n)}


@pytest.mark.parametrize("grouping", ["per_repeat", "all"])
@pytest.mark.parametrize("T", [1.0, 2.0])
def test_soft_max_q_is_importance_corrected_logsumexp(T, grouping):
    """With Q = sum(s) + c_j and log pi = L, the 3R corrected values of a state are R times
    Q - L (from pi(.|s)), R times Q - L (from pi(.|s')) and R times Q + A log 2 (uniform):
    over all of them ("all", CQL's code) T * logsumexp = Q + T * log(2R exp(-L/T) + R exp(A log 2 / T));
    per (state, repeat) over the 3 proposals, then the mean over repeats ("per_repeat",
    OfflineRL-Kit's code and the default): Q + T * log(2 exp(-L/T) + exp(A log 2 / T)).
    Two seeds, each on its own states: (P, 2, N)."""
    agent = _agent(cql_temperature=T, cql_logsumexp=grouping, seeds=(0, 1))
    assert AgentConfig().cql_logsumexp == "per_repeat"
    L, R = -1.0, agent.cfg.num_repeat_actions
    agent.actor, agent.critic = ConstLogProbActor(ACT, L), StateSumCritic()
    b = _batch(P=2)
    got = agent.soft_max_q(b["observations"], b["next_observations"])
    r = R if grouping == "all" else 1
    k = T * math.log(2 * r * math.exp(-L / T) + r * math.exp(ACT * math.log(2) / T))
    want = b["observations"].sum(-1).unsqueeze(1) + torch.tensor([1.0, 3.0])[:, None] + k
    assert got.shape == (2, 2, 8)
    torch.testing.assert_close(got, want)


@pytest.mark.parametrize("rho", ["mix", "model"])
def test_critic_loss_is_td_plus_weighted_gap(rho):
    """gap_j = E_rho[sum(s)] + k - E_real[sum(s)] (c_j cancels); the loss adds beta * (gap_1 + gap_2)
    to the TD error, whose target uses min_j Q'_j and no entropy term (deterministic backup). Per
    seed: two seeds on different batches get (2,) losses, each its own batch's."""
    agent = _agent(cql_rho=rho, seeds=(0, 1))
    L, beta = -1.0, agent.cql_weight
    agent.actor, agent.critic, agent.critic_target = ConstLogProbActor(ACT, L), StateSumCritic(), StateSumCritic()
    b = _batch(P=2)
    n_real = agent.n_real(8)
    assert n_real == 4
    loss, info = agent.critic_loss(b)
    s_sum = b["observations"].sum(-1)                               # (P, B)
    k = math.log(2 * math.exp(-L) + 2.0 ** ACT)  # the default per-repeat grouping
    rho_rows = s_sum if rho == "mix" else s_sum[:, n_real:]
    gap = rho_rows.mean(1) + k - s_sum[:, :n_real].mean(1)          # (P,)
    target = b["rewards"] + agent.cfg.gamma * (b["next_observations"].sum(-1) + 1.0)
    q = s_sum.unsqueeze(1) + torch.tensor([1.0, 3.0])[:, None]      # (P, 2, B)
    td = (q - target.unsqueeze(1)).square().mean(2).sum(1)
    assert loss.shape == info["cql_gap"].shape == info["q_mean"].shape == info["cql_alpha"].shape == (2,)
    torch.testing.assert_close(info["cql_gap"], gap)
    torch.testing.assert_close(info["q_mean"], q.mean(dim=(1, 2)))
    torch.testing.assert_close(loss, td + beta * 2 * gap)


def test_only_the_leading_real_rows_are_pushed_up():
    """With Q = sum(a) the push-down part does not depend on the batch's actions: changing the
    actions of model rows leaves the gap unchanged; changing real rows moves it by -mean change."""
    agent = _agent()
    agent.actor, agent.critic, agent.critic_target = ConstLogProbActor(ACT, 0.0), ActionSumCritic(), ActionSumCritic()
    b = _batch()
    state = agent.rng.get_state()

    def gap(batch):
        agent.rng.set_state(state)  # the same uniform proposals each time
        return agent.critic_loss(batch)[1]["cql_gap"]

    g0 = gap(b)
    model_rows = {**b, "actions": b["actions"].clone()}
    model_rows["actions"][:, 4:] = 0.9
    torch.testing.assert_close(gap(model_rows), g0)
    real_rows = {**b, "actions": b["actions"].clone()}
    real_rows["actions"][:, :4] += 0.1
    torch.testing.assert_close(gap(real_rows), g0 - 0.1 * ACT)


def test_conservative_term_pushes_q_down_off_data_and_up_on_data():
    """Same init, same batch: after training with beta = 5 the critic ranks the dataset's action
    (0.5 everywhere) above uniform actions by far more than without the term (beta = 0)."""
    b = _batch(64)
    b["rewards"], b["actions"] = torch.zeros(1, 64), torch.full((1, 64, ACT), 0.5)
    gaps = {}
    for beta in (0.0, 5.0):
        agent = _agent(beta=beta, critic_lr=3e-3)
        for _ in range(50):
            agent.update(b)
        with torch.no_grad():
            q_data = agent.critic(b["observations"][:, :32], b["actions"][:, :32]).mean()
            q_unif = agent.critic(b["observations"][:, :32], torch.rand(1, 32, ACT) * 2 - 1).mean()
        gaps[beta] = float(q_data - q_unif)
    assert gaps[5.0] > gaps[0.0] + 0.5


@pytest.mark.parametrize("target,direction", [(1e3, -1), (-1e3, 1)])
def test_lagrange_multiplier_moves_towards_the_target_gap(target, direction):
    """beta * gap below the target: alpha' shrinks; above it: alpha' grows. Without the flag alpha' = 1."""
    agent = _agent(cql_lagrange=True, cql_target_gap=target, seeds=(0, 1))
    before = agent.cql_multiplier()
    info = agent.update(_batch(P=2))
    after = agent.cql_multiplier()
    assert before.shape == after.shape == info["cql_alpha"].shape == (2,)
    assert torch.equal(info["cql_alpha"], before) and torch.equal(before, torch.ones(2))
    assert ((after - before) * direction > 0).all()
    assert torch.equal(_agent(seeds=(0, 1)).cql_multiplier(), torch.ones(2))


def test_lagrange_scales_the_conservative_term():
    """loss = td + alpha' * sum_j (beta * gap_j - target), with each seed's own alpha'."""
    agent = _agent(cql_lagrange=True, cql_target_gap=4.0, seeds=(0, 1))
    agent.actor, agent.critic, agent.critic_target = ConstLogProbActor(ACT, -1.0), StateSumCritic(), StateSumCritic()
    alpha = torch.tensor([0.5, 2.0])
    with torch.no_grad():
        agent.cql_log_alpha.copy_(alpha.log())
    b = _batch(P=2)
    plain = _agent(seeds=(0, 1))
    plain.actor, plain.critic, plain.critic_target = agent.actor, agent.critic, agent.critic_target
    loss_plain, info = plain.critic_loss(b)
    td = loss_plain - plain.cql_weight * 2 * info["cql_gap"]
    loss, _ = agent.critic_loss(b)
    torch.testing.assert_close(loss, td + alpha * 2 * (agent.cql_weight * info["cql_gap"] - 4.0))


def test_settings_and_factory():
    spec = RunSpec(agent=AgentConfig(algo="combo"), data=tiny_spec().data)
    s = resolved_settings(spec)
    assert s["real_ratio"] == 0.5 and s["rollout_freq"] == 1000
    assert (s["rollout_length"], s["cql_weight"]) == (5, 5.0)  # hopper -> hopper-medium-v2's row
    w = resolved_settings(RunSpec(agent=AgentConfig(algo="combo", cql_weight=0.1), data=tiny_spec(
        task="walker2d-random-v2").data))
    assert (w["rollout_length"], w["cql_weight"]) == (1, 0.1)
    agent = make_agent(spec.agent, 11, 3, s, seeds=[4, 5, 6])
    assert isinstance(agent, COMBO) and agent.critic.net.layers[0].weight.shape[-1] == 256
    assert len(agent.critic.net.layers) == 4  # three hidden layers of 256 and the output
    assert agent.seeds == [4, 5, 6] and agent.cql_log_alpha.shape == (3,)
    assert agent.critic.net.layers[0].weight.shape[0] == 6  # 2 critics per seed


def test_state_dict_roundtrip():
    a, b = _agent(cql_lagrange=True), _agent(cql_lagrange=True)
    a.update(_batch())
    b.load_state_dict(a.state_dict())
    assert torch.equal(b.cql_multiplier(), a.cql_multiplier()) and a.cql_multiplier().item() != 1.0
    batch = _batch(seed=1)
    torch.testing.assert_close(b.critic_loss(batch)[0], a.critic_loss(batch)[0], rtol=0, atol=0)


def companion_independence(make, steps: int = 10, n: int = 16) -> None:
    """Seed 2 trained in the population [0, 1, 2, 3] equals seed 2 trained alone, bit for bit: every
    step's (P,) losses and diagnostics, and afterwards its slice of the state. ``make(seeds)`` builds
    the agent; each seed gets its own batches."""
    from ocean_bench.population import member_state

    seeds = [0, 1, 2, 3]
    pop, alone = make(seeds), make([2])
    for step in range(1, steps + 1):
        per_seed = [_batch(n, seed=100 * s + step) for s in seeds]
        batch = {k: torch.cat([b[k] for b in per_seed]) for k in per_seed[0]}
        for agent in (pop, alone):
            agent.set_step(step, steps)
        info_pop, info_alone = pop.update(batch), alone.update(per_seed[2])
        assert info_pop.keys() == info_alone.keys()
        for key in info_alone:
            assert info_pop[key].shape == (4,) and info_alone[key].shape == (1,), key
            assert torch.equal(info_pop[key][2:3], info_alone[key]), (step, key)
    state = member_state(pop.state_dict(), 2, len(seeds))
    assert_states_equal(state, alone.state_dict())
    assert not torch.equal(member_state(pop.state_dict(), 1, len(seeds))["log_alpha"], state["log_alpha"])


@pytest.mark.parametrize("lagrange, rho", [(False, "mix"), (True, "model")])
def test_a_seed_trains_the_same_alone_and_among_companions(lagrange, rho):
    companion_independence(lambda seeds: _agent(seeds=seeds, num_repeat_actions=3, cql_lagrange=lagrange,
                                                cql_target_gap=1.0, cql_rho=rho))


def _combo_spec(strategy):
    spec = tiny_spec(strategy)
    agent = AgentConfig(algo="combo", rollout_batch_size=400, rollout_freq=100, num_repeat_actions=4,
                        combo_critic_hidden=(64, 64, 64))
    return RunSpec(**{**spec.__dict__, "agent": agent})


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["mbpo", "ocean"])
def test_combo_runs_end_to_end(tmp_path, strategy):
    df = run(_combo_spec(strategy), tmp_path)
    loaded = pd.read_parquet(tmp_path)
    assert set(loaded.columns) == EXPECTED_COLUMNS and len(df) == 2
    assert (loaded["algo"] == "combo").all() and (loaded["rollout"] == strategy).all()
    for col in ("actor_loss", "critic_loss", "alpha", "q_mean", "normalized_score_mean"):
        assert loaded[col].notna().all() and loaded[col].map(math.isfinite).all(), col
    assert (loaded["rollout_transitions"] > 0).all()


def test_bf16_agent_losses_are_close_to_fp32():
    """agent.precision = bf16 in COMBO: the same weights (and generator state) give the critic loss
    (TD + CQL) within bf16 rounding, and an update leaves fp32 parameters."""
    fp32 = _agent()
    bf16 = COMBO(AgentConfig(algo="combo", hidden=(16,), combo_critic_hidden=(16, 16), precision="bf16"),
                 OBS, ACT, cql_weight=2.0, real_ratio=0.5)
    bf16.load_state_dict(fp32.state_dict())
    batch = _batch(64)
    loss32, _ = fp32.critic_loss(batch)
    loss16, _ = bf16.critic_loss(batch)
    assert loss16.dtype == torch.float32 and not torch.equal(loss16, loss32)
    torch.testing.assert_close(loss16, loss32, atol=0.05, rtol=0.02)
    info = bf16.update(batch)
    assert all(torch.isfinite(v).all() for v in info.values())
    assert all(p.dtype == torch.float32 for p in bf16.critic.parameters())
