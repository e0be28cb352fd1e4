"""OCEAN's rules and the ablation variants, each checked on its own with a closed-form model; the
population loop's bookkeeping against a step-by-step compaction; companion independence.

The model: s' = s + [a, 0...] (deterministic), r = sum(a), terminal when s'[1] > 50, and the
uncertainty u(s, a) = |s_0| + ||a||_2, the same for every estimator name."""

import math

import pytest
import torch

from ocean_bench.config import DynamicsConfig, RolloutConfig
from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics, ModelStep
from ocean_bench.envs import termination_fn
from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout import STAT_KEYS, make_rollout

A = 2
OBS = 4


class ClosedFormModel:
    """The interface of :class:`DynamicsModel` on flattened (P * rows) inputs; ignores member and noise."""

    num_elites = 3

    def __init__(self):
        self.calls = []

    @staticmethod
    def u(obs, act):
        return obs[:, 0].abs() + torch.linalg.vector_norm(act, dim=-1)

    def terminal(self, nxt):
        return nxt[:, 1] > 50

    def random_members(self, rng, n):
        return rng.randint(self.num_elites, n)

    def uncertainty(self, obs, act, estimator):
        return self.u(obs, act)

    def step(self, obs, act, member, estimators, noise):
        assert noise.shape == (len(obs), obs.shape[1] + 1) and member.shape == (len(obs),)
        self.calls.append({"obs": obs.clone(), "act": act.clone(), "member": member.clone()})
        nxt = obs.clone()
        nxt[:, 2:2 + A] += act
        u = self.u(obs, act)
        return ModelStep(nxt, act.sum(-1), self.terminal(nxt), {e: u for e in estimators})


def policy(obs, rng=None):
    """sampled action 0.1, deterministic action 0; obs (P, N, OBS)."""
    P, N, _ = obs.shape
    return torch.full((P, N, A), 0.1), torch.zeros(P, N, A)


def _states(s0):
    obs = torch.zeros(len(s0), OBS)
    obs[:, 0] = torch.as_tensor(s0, dtype=torch.float32)
    return obs


def _strategy(u_max=100.0, length=1, **kw):
    cfg = RolloutConfig(**kw)
    strat = make_rollout(cfg, length)
    strat.u_max = u_max
    return strat


def _stored(trans):
    """The stored rows of a P = 1 rollout, (M', ...) each."""
    return {k: v[0][trans["valid"][0]] for k, v in trans.items() if k != "valid"}


def _run(strat, obs, seed=0):
    """A P = 1 rollout of obs (B, OBS) -> stored rows, float stats, the model."""
    model = ClosedFormModel()
    trans, stats = strat.rollout(obs.unsqueeze(0), policy, model, SeedGenerators([seed]))
    assert all(v.shape == (1,) for v in stats.values())
    return _stored(trans), {k: float(v[0]) for k, v in stats.items()}, model


POLICY_ACTION = torch.full((A,), 0.1)


def test_states_above_numeric_u_T_keep_the_policy_transition():
    strat = _strategy(strategy="ocean", u_T=1.5, delta=0.3, n=8)
    obs = _states([0.0, 5.0])  # exploration u of state 1 is >= 5 > u_T; of state 0 about 0.3 * sqrt(2)
    trans, stats, _ = _run(strat, obs)
    assert len(trans["actions"]) == 2
    torch.testing.assert_close(trans["actions"][1], POLICY_ACTION)
    assert not torch.allclose(trans["actions"][0], POLICY_ACTION)
    assert stats["frac_explored"] == 0.5


@pytest.mark.parametrize("selection", ["min", "median", "random"])
def test_explorable_states_store_the_selected_exploration_transition(selection):
    n, B = 9, 64
    strat = _strategy(strategy="ocean", u_T=1e9, delta=0.5, n=n, selection=selection)
    trans, stats, model = _run(strat, _states(torch.zeros(B)))
    call = model.calls[0]
    acts = call["act"].view(B, n + 1, A)
    u_e = model.u(call["obs"], call["act"]).view(B, n + 1)[:, 1:]
    stored = trans["actions"]
    assert stats["frac_explored"] == 1.0
    # the stored action is one of that state's exploration actions
    match = (stored.unsqueeze(1) == acts[:, 1:]).all(-1)            # (B, n)
    assert match.any(1).all()
    k = match.float().argmax(1)
    if selection == "min":
        torch.testing.assert_close(k, u_e.argmin(1))
    elif selection == "median":
        ranks = u_e.argsort(1).argsort(1).gather(1, k.long()[:, None]).squeeze(1)
        assert (ranks == (n - 1) // 2).all()  # n odd: the exact median
    else:
        counts = torch.bincount(k.long(), minlength=n)
        assert (counts > 0).sum() >= n - 2, counts  # spread over the candidates, not always one
    # the stored transition's next state and reward are that action's
    torch.testing.assert_close(trans["next_observations"][:, 2:2 + A], stored)
    torch.testing.assert_close(trans["rewards"], stored.sum(-1))


def test_median_even_n_takes_the_lower_median():
    strat = _strategy(strategy="ocean", n=4, selection="median")
    u = torch.tensor([[[4.0, 1.0, 3.0, 2.0]]])
    assert strat.select(u, None).item() == 3  # sorted 1,2,3,4 -> lower median 2 at index 3


def test_truncation_stops_and_stores_nothing():
    # dataset whose max uncertainty is exactly 1: (s0=1, a=0)
    strat = _strategy(strategy="ocean", u_T=1e9, n=4, length=3, lam=1.0)
    strat.prepare(ClosedFormModel(), _states([0.0, 1.0, 0.5]), torch.zeros(3, A))
    assert isinstance(strat.u_max, torch.Tensor) and strat.u_max.dim() == 0
    assert float(strat.u_max) == pytest.approx(1.0)
    obs = _states([0.2, 2.0, 0.95])  # u_policy = |s0| + ||0.1, 0.1|| = s0 + 0.141
    trans, stats, model = _run(strat, obs)
    # row 1 (2.14 > 1) and row 2 (1.09 > 1) stop at step 1; row 0 runs the full 3 steps
    assert len(trans["actions"]) == 3
    assert (trans["observations"][:, 0] == 0.2).all()
    assert stats["frac_truncated"] == pytest.approx(2 / 3)
    assert stats["mean_length"] == pytest.approx(1.0)
    # fixed shapes: every row is stepped every step; a stopped row re-steps its last state
    assert [len(c["obs"]) for c in model.calls] == [3 * 5] * 3
    first = model.calls[0]["obs"]
    assert all(torch.equal(c["obs"][5:], first[5:]) for c in model.calls[1:])  # rows 1, 2 (5 rows each)
    assert not torch.equal(model.calls[1]["obs"][:5], first[:5])               # row 0 moved on


def test_mean_threshold_explores_below_average_states():
    n, B = 6, 40
    strat = _strategy(strategy="ocean", u_T="mean", delta=0.2, n=n)
    s0 = torch.linspace(0, 2, B)
    trans, stats, model = _run(strat, _states(s0))
    call = model.calls[0]
    state_u = model.u(call["obs"], call["act"]).view(B, n + 1)[:, 1:].mean(1)
    want = state_u <= state_u.mean()
    explored = ~(trans["actions"] == POLICY_ACTION).all(-1)
    assert torch.equal(explored, want)
    assert 0.3 < want.float().mean() < 0.7


def test_delta_random_draws_uniform_in_bounds():
    n, B = 10, 500
    strat = _strategy(strategy="ocean", delta="random", n=n)
    _, _, model = _run(strat, _states(torch.zeros(B)))
    a_e = model.calls[0]["act"].view(B, n + 1, A)[:, 1:]
    assert a_e.min() >= -1 and a_e.max() <= 1
    assert abs(a_e.mean().item()) < 0.05 and abs(a_e.std().item() - (1 / 3) ** 0.5) < 0.02


def test_gaussian_exploration_is_clipped_to_bounds():
    strat = _strategy(strategy="ocean", delta=3.0, n=10)
    _, _, model = _run(strat, _states(torch.zeros(200)))
    a_e = model.calls[0]["act"]
    assert a_e.min() == -1 and a_e.max() == 1


def test_one_forward_per_step_and_one_member_per_state():
    n, B, k = 5, 16, 4
    strat = _strategy(strategy="ocean", n=n, length=k)
    _, _, model = _run(strat, _states(torch.zeros(B)))
    assert len(model.calls) == k
    for call in model.calls:
        m = call["member"].view(B, n + 1)
        assert (m == m[:, :1]).all()
    assert len({tuple(c["member"].view(B, n + 1)[:, 0].tolist()) for c in model.calls}) > 1


@pytest.mark.parametrize("strategy", ["ocean", "mbpo", "noise", "truncation"])
def test_trajectories_continue_from_the_stored_next_state(strategy):
    B, k = 8, 3
    strat = _strategy(strategy=strategy, n=4, length=k, u_T=1e9)
    trans, stats, _ = _run(strat, _states(torch.zeros(B)))
    assert len(trans["actions"]) == B * k and stats["mean_length"] == k
    for j in range(1, k):
        torch.testing.assert_close(trans["observations"][j * B:(j + 1) * B],
                                   trans["next_observations"][(j - 1) * B:j * B])


def test_terminal_states_end_the_trajectory():
    strat = _strategy(strategy="mbpo", length=4)
    obs = _states([0.0, 0.0])
    obs[1, 1] = 60.0  # s'[1] > 50: terminal after the first step
    trans, stats, _ = _run(strat, obs)
    assert len(trans["actions"]) == 4 + 1
    assert trans["terminals"].sum() == 1
    assert stats["mean_length"] == 2.5


def test_noise_variant_only_adds_noise():
    strat = _strategy(strategy="noise", delta=0.3, u_max=1e-3, length=2)  # u_max tiny: would truncate all
    trans, stats, model = _run(strat, _states(torch.full((300,), 5.0)))
    assert len(trans["actions"]) == 600 and stats["frac_truncated"] == 0 and stats["frac_explored"] == 0
    assert len(model.calls[0]["act"]) == 300  # one action per state, no exploration set
    noise = trans["actions"] - POLICY_ACTION
    assert abs(noise.std().item() - 0.3) < 0.03


def test_truncation_variant_only_truncates():
    strat = _strategy(strategy="truncation", u_max=1.0, length=2, lam=2.0)  # threshold 2
    trans, stats, model = _run(strat, _states([0.0, 1.5, 3.0]))
    assert stats["frac_truncated"] == pytest.approx(1 / 3)
    assert (trans["actions"] == POLICY_ACTION).all()
    assert len(model.calls[0]["act"]) == 3 and stats["frac_explored"] == 0


def test_mbpo_needs_no_u_max_and_never_truncates():
    strat = make_rollout(RolloutConfig(strategy="mbpo"), 2)
    strat.prepare(ClosedFormModel(), _states([1.0]), torch.zeros(1, A))
    assert strat.u_max is None
    trans, stats, _ = _run(strat, _states([100.0, 0.0]))
    assert len(trans["actions"]) == 4 and stats["frac_truncated"] == 0


# -- the population loop: fixed shapes, per-seed stats, companion independence ----------------------
class EndingModel(ClosedFormModel):
    """Also ends a trajectory when s'[2] (the running sum of a_0) passes 0.6."""

    def terminal(self, nxt):
        return (nxt[:, 1] > 50) | (nxt[:, 2] > 0.6)


def noisy_policy(obs, rng):
    """sampled action 0.1 + N(0, 0.5^2) clipped, deterministic action 0."""
    P, N, _ = obs.shape
    return (0.1 + 0.5 * rng.randn(N, A)).clamp(-1.0, 1.0), torch.zeros(P, N, A)


def _compacted(records, p, B):
    """Seed p's stored rows and stats, the pre-population way: a list of live rows compacted with
    boolean indexing after every step. records: the (obs, StepResult) of each step."""
    alive = torch.arange(B)
    rows = {k: [] for k in ("observations", "actions", "rewards", "next_observations", "terminals",
                            "uncertainty")}
    u_policy, u_stored, explored = [], [], []
    lengths, truncated = torch.zeros(B), 0
    for obs, r in records:
        k = r.keep[p][alive]
        kept = alive[k]
        for key, v in zip(rows, (obs[p], r.actions[p], r.rewards[p], r.next_obs[p], r.terminals[p].float(),
                                 r.penalty_u[p])):
            rows[key].append(v[kept])
        u_policy.append(r.u_policy[p][alive])
        u_stored.append(r.u_stored[p][kept])
        explored.append(r.explored[p][kept])
        lengths[kept] += 1
        truncated += int((~k).sum())
        alive = kept[~r.terminals[p][kept]]
    cat = {key: torch.cat(v) for key, v in rows.items()}
    ex = torch.cat(explored)
    stats = {"transitions": float(len(cat["rewards"])),
             "frac_explored": float(ex.float().mean()) if len(ex) else 0.0,
             "frac_truncated": truncated / B, "mean_length": float(lengths.mean())}
    for name, x in (("u_policy", torch.cat(u_policy)), ("u_stored", torch.cat(u_stored))):
        qs = torch.quantile(x.float(), torch.tensor((0.1, 0.5, 0.9))).tolist() if len(x) else [math.nan] * 3
        for q, v in zip((10, 50, 90), qs):
            stats[f"{name}_q{q}"] = v
    return cat, stats


@pytest.mark.parametrize("strategy, kw", [("mbpo", {}), ("noise", {}), ("truncation", {}),
                                          ("ocean", {"n": 4}), ("ocean", {"n": 4, "selection": "random"})])
def test_stats_and_stored_rows_equal_a_step_by_step_compaction(strategy, kw):
    P, B, k = 2, 24, 4
    strat = _strategy(strategy=strategy, u_max=1.2, length=k, delta=0.4, **kw)
    records = []
    step = strat.step

    def recording_step(obs, alive, policy, model, rng):
        r = step(obs, alive, policy, model, rng)
        records.append((obs.clone(), r))
        return r

    strat.step = recording_step
    start = torch.stack([_states(torch.linspace(0, 1.0, B)), _states(torch.linspace(0.5, 0.0, B))])
    start[1, :3, 1] = 60.0  # terminal at the first step
    model = EndingModel()
    trans, stats = strat.rollout(start, noisy_policy, model, SeedGenerators([4, 9]))
    assert trans["valid"].shape == (P, B * k) and all(v.shape == (P, B * k) for k_, v in trans.items()
                                                      if k_ in ("rewards", "terminals", "uncertainty"))
    assert set(stats) == set(STAT_KEYS) and all(v.shape == (P,) for v in stats.values())
    for p in range(P):
        rows, want = _compacted(records, p, B)
        for key, v in rows.items():  # the same rows, in the same order
            assert torch.equal(trans[key][p][trans["valid"][p]], v), key
        for key, v in want.items():
            got = float(stats[key][p])
            assert (math.isnan(got) and math.isnan(v)) or got == pytest.approx(v, rel=1e-6, abs=0), key
            if key != "frac_truncated":  # a float32 ratio there; the rest exactly
                assert math.isnan(v) or got == v, key
        assert float(stats["u_max"][p]) == pytest.approx(1.2)
        assert want["transitions"] < B * k and (want["frac_truncated"] > 0) == strat.needs_u_max
    if strategy == "ocean":
        # u_T = "mean": each seed's mean over its LIVE states of that step
        alive = torch.ones(P, B, dtype=torch.bool)
        for (_, r), call in zip(records, model.calls):
            state_u = model.u(call["obs"], call["act"]).view(P, B, 5)[..., 1:].mean(-1)
            for p in range(P):
                a = alive[p]
                assert torch.equal(r.explored[p][a], state_u[p][a] <= state_u[p][a].mean())
            alive = alive & r.keep & ~r.terminals
        assert (~alive).any() and alive.any()


def test_the_early_truncation_rows_are_not_stored_later():
    strat = _strategy(strategy="truncation", u_max=1.0, length=3)
    trans, _ = strat.rollout(_states([0.0, 2.0]).unsqueeze(0), policy, ClosedFormModel(), SeedGenerators([0]))
    assert trans["valid"][0].tolist() == [True, False] * 3
    assert trans["rewards"].shape == (1, 6)


def _real_setup(strategy, kw):
    torch.manual_seed(0)
    obs_dim, act_dim = 11, 3
    ens = EnsembleDynamics(obs_dim, act_dim, DynamicsConfig(num_members=5, num_elites=3, hidden=(16, 16),
                                                            weight_decay=(0.0, 0.0, 0.0)))
    with torch.no_grad():
        ens.max_logvar.fill_(-4.0)  # some trajectories reach a terminal state, not all at once
    ens.elites.copy_(torch.tensor([2, 3, 4]))  # the last member: its rows end the forward's blocks
    model = DynamicsModel(ens, termination_fn("hopper"), chunk_size=100)  # chunks straddle seeds
    W = 0.5 * torch.randn(obs_dim, act_dim)

    def linear_policy(obs, rng):
        """each seed's linear actor (one matmul per seed, as an EnsembleMLP) + N(0, 0.3^2) from rng."""
        mean = torch.tanh(torch.bmm(obs, W.expand(len(obs), -1, -1)))
        return (mean + 0.3 * rng.randn(obs.shape[1], act_dim)).clamp(-1.0, 1.0), mean

    start = 0.1 * torch.randn(8, 30, obs_dim)
    start[..., 0] += 1.2
    # u (truncation, u_T) under max_pairwise_diff: it varies with (s, a); the penalty's under max_aleatoric
    strat = make_rollout(RolloutConfig(strategy=strategy, estimator="max_pairwise_diff", **kw), rollout_length=4)
    data_obs = start.flatten(0, 1)
    strat.prepare(model, data_obs, torch.tanh(data_obs @ W))
    return strat, model, linear_policy, start


@pytest.mark.parametrize("strategy, kw", [
    ("mbpo", {}), ("noise", {}), ("truncation", {}),
    ("ocean", {"n": 3, "selection": "min", "noise_centre": "sample"}),
    ("ocean", {"n": 3, "selection": "random", "noise_centre": "mean"}),
    ("ocean", {"n": 3, "selection": "median", "noise_centre": "sample"})])
def test_seed_in_a_population_rolls_as_it_would_alone(strategy, kw):
    strat, model, policy_fn, start = _real_setup(strategy, kw)
    pop, pop_stats = strat.rollout(start, policy_fn, model, SeedGenerators(list(range(8))))
    alone, alone_stats = strat.rollout(start[3:4], policy_fn, model, SeedGenerators([3]))
    for key, v in alone.items():
        assert torch.equal(pop[key][3:4], v), key
    for key, v in alone_stats.items():
        torch.testing.assert_close(pop_stats[key][3:4], v, rtol=0, atol=0, equal_nan=True)
    assert not torch.equal(pop["actions"][2], pop["actions"][3])  # the seeds do differ
    # trajectories end at different steps (terminal, and truncated where the strategy truncates)
    valid = pop["valid"].view(8, 4, -1).float().mean((0, 2))
    assert valid[0] > 0.9 and 0.1 < valid[-1] < 0.5, valid
    assert pop["terminals"][pop["valid"]].sum() > 0
    assert (pop_stats["frac_truncated"].sum() > 0) == strat.needs_u_max


@pytest.mark.parametrize("strategy, kw", [("mbpo", {}), ("noise", {}), ("truncation", {}),
                                          ("ocean", {"n": 3, "selection": "random"}),
                                          ("ocean", {"n": 3, "u_T": 0.1, "selection": "median"})])
def test_a_rollout_reads_no_tensor_value_on_the_host(strategy, kw, monkeypatch):
    """No .item() / float() / int() / tolist() / .cpu() / numpy() / `if tensor` and no boolean-mask
    indexing (a data-dependent shape) anywhere in a rollout: on a GPU each would be a host sync."""
    strat, model, policy_fn, start = _real_setup(strategy, kw)

    def refuse(*args, **kwargs):
        raise AssertionError("host read of a tensor value inside a rollout")

    getitem = torch.Tensor.__getitem__

    def no_mask_getitem(self, idx):
        for i in idx if isinstance(idx, tuple) else (idx,):
            if isinstance(i, torch.Tensor) and i.dtype == torch.bool:
                refuse()
        return getitem(self, idx)

    for name in ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__", "__index__", "nonzero"):
        monkeypatch.setattr(torch.Tensor, name, refuse)
    monkeypatch.setattr(torch.Tensor, "__getitem__", no_mask_getitem)
    trans, stats = strat.rollout(start, policy_fn, model, SeedGenerators(list(range(8))))
    monkeypatch.undo()
    assert trans["valid"].shape == (8, 4 * 30) and stats["transitions"].shape == (8,)
