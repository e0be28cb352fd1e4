"""The recipe as OfflineRL-Kit and the paper have it (issue 17): each choice tested against its definition."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from ocean_bench.agents.combo import COMBO
from ocean_bench.agents.mopo import MOPO
from ocean_bench.agents.rambo import RAMBO
from ocean_bench.agents.sac import SAC, cosine_lr
from ocean_bench.config import AgentConfig, DynamicsConfig, RolloutConfig, RunSpec, resolve_dynamics
from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
from ocean_bench.dynamics.train import dynamics_cache_key, member_indices
from ocean_bench.envs import termination_fn
from ocean_bench.profiles import apply_profile
from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout import make_rollout
from ocean_bench.train import in_tail, resolved_settings

OBS, ACT = 4, 2


# -- 1. the actor's learning-rate schedule -----------------------------------------------------------
def test_cosine_lr_follows_offlinerl_kits_epoch_schedule():
    base, total = 1e-4, 2_000_000
    # CosineAnnealingLR(T_max=2000 epochs), stepped after every 1000 steps: epoch e uses (1 + cos(pi e/T)) / 2
    assert cosine_lr(base, 1, total) == base
    assert cosine_lr(base, 1000, total) == base                      # still epoch 0
    assert cosine_lr(base, 1_000_001, total) == pytest.approx(base / 2, rel=1e-12)   # 50%: epoch 1000
    assert cosine_lr(base, 1_900_001, total) == pytest.approx(base * (1 + math.cos(0.95 * math.pi)) / 2)
    assert cosine_lr(base, 1_900_001, total) == pytest.approx(6.156e-7, rel=1e-3)     # 95%
    assert cosine_lr(base, total, total) > 0.0                        # the last epoch is e = T - 1
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=base), T_max=20)
    for epoch in range(20):  # the closed form equals torch's scheduler epoch by epoch
        assert cosine_lr(base, epoch * 1000 + 1, 20_000) == pytest.approx(sched.get_last_lr()[0], rel=1e-9)
        sched.optimizer.step()
        sched.step()


@pytest.mark.parametrize("algo, schedule", [("mopo", "cosine"), ("combo", "cosine"), ("rambo", "constant")])
def test_actor_lr_schedule_per_algorithm(algo, schedule):
    cfg = AgentConfig(algo=algo, hidden=(8,))
    agent = SAC(cfg, OBS, ACT)
    assert agent.cfg.actor_lr_schedule == schedule
    agent.set_step(1_000_001, 2_000_000)
    lr = agent.actor_opt.param_groups[0]["lr"]
    assert lr == pytest.approx(cfg.actor_lr / 2 if schedule == "cosine" else cfg.actor_lr)
    assert agent.critic_opt.param_groups[0]["lr"] == cfg.critic_lr  # only the actor's is annealed


@pytest.mark.slow
def test_lr_schedule_resumes_exactly(tmp_path):
    """A run long enough for the cosine schedule to move (3 epochs of 1000 steps), cut after its
    checkpoint at 1500 steps, resumes to the uninterrupted run's numbers."""
    from test_end_to_end import assert_resumes_identically, tiny_spec

    spec = dataclasses.replace(tiny_spec("mbpo"), total_steps=2500, eval_every=500,
                               agent=AgentConfig(rollout_batch_size=200, rollout_freq=500, hidden=(32, 32)))
    assert cosine_lr(1e-4, 2001, 2500) < cosine_lr(1e-4, 1001, 2500) < 1e-4
    assert_resumes_identically(spec, tmp_path, kill_at=1700, resumed_from=1500)


# -- 5. SAC details ----------------------------------------------------------------------------------
@pytest.mark.parametrize("algo, clamped", [("mopo", True), ("rambo", True), ("combo", False)])
def test_alpha_is_clamped_to_one_for_mopo_and_rambo_only(algo, clamped):
    agent = SAC(AgentConfig(algo=algo, hidden=(8,)), OBS, ACT)
    with torch.no_grad():
        agent.log_alpha.fill_(1.0)
    assert float(agent.alpha()) == pytest.approx(1.0 if clamped else math.e)


def _batch(n=32, seed=0):
    """A population-1 batch: (1, n, ...) tensors."""
    g = torch.Generator().manual_seed(seed)
    return {"observations": torch.randn(1, n, OBS, generator=g),
            "actions": torch.rand(1, n, ACT, generator=g) * 2 - 1, "rewards": torch.randn(1, n, generator=g),
            "next_observations": torch.randn(1, n, OBS, generator=g), "terminals": torch.zeros(1, n)}


@pytest.mark.parametrize("algo, order", [("mopo", "critic_first"), ("rambo", "critic_first"),
                                         ("combo", "actor_first")])
def test_update_order_is_offlinerl_kits(algo, order):
    """critic_first: the actor's loss is taken with the critics of after this step's critic update;
    actor_first: with the critics of before it."""
    agent = SAC(AgentConfig(algo=algo, hidden=(16,)), OBS, ACT)
    assert agent.cfg.update_order == order
    batch = _batch()
    before = SAC(AgentConfig(algo=algo, hidden=(16,)), OBS, ACT)
    before.load_state_dict(agent.state_dict())  # the same weights and the same agent stream
    info = agent.update(batch)
    if order == "critic_first":
        before._critic_step(batch)
    expected, _ = before.actor_loss(batch["observations"])
    assert float(info["actor_loss"]) == pytest.approx(float(expected.detach()), rel=1e-6)


def test_rambo_target_entropy_and_alpha_lr():
    rambo = SAC(AgentConfig(algo="rambo", hidden=(8,)), OBS, 6)
    mopo = SAC(AgentConfig(algo="mopo", hidden=(8,)), OBS, 6)
    assert rambo.target_entropy == -3.0 and mopo.target_entropy == -6.0
    assert rambo.alpha_opt.param_groups[0]["lr"] == 3e-4 and mopo.alpha_opt.param_groups[0]["lr"] == 1e-4


# -- 2. the uncertainty estimators' members and dimensions --------------------------------------------
def _closed_form_model(scope: str) -> DynamicsModel:
    """7 members whose output ignores the input: member i has std exp(0.5 * logvar_i) per dimension,
    logvar of member i = -8 + 0.1 * i on the next-state dims and +0.4 on the reward; mean_i = i."""
    cfg = DynamicsConfig(num_members=7, num_elites=3, hidden=(4,), weight_decay=(0.0, 0.0))
    ens = EnsembleDynamics(OBS, ACT, cfg)
    with torch.no_grad():
        for layer in ens.net.layers:
            layer.weight.zero_()
            layer.bias.zero_()
        out = ens.net.out.bias  # (7, 1, 2 * (OBS + 1)): [mean | logvar]
        for i in range(7):
            out[i, 0, :OBS + 1] = float(i)
            out[i, 0, OBS + 1:] = -8.0 + 0.1 * i
            out[i, 0, -1] = 0.4
        ens.max_logvar.fill_(5.0)
        ens.min_logvar.fill_(-20.0)
        ens.elites.copy_(torch.tensor([0, 2, 4]))
    return DynamicsModel(ens, termination_fn("halfcheetah"), uncertainty_scope=scope)


def _expected_std(logvar: torch.Tensor) -> torch.Tensor:
    # the model's soft clamp is applied to logvar before exp, as the forward does
    lv = 5.0 - torch.nn.functional.softplus(5.0 - logvar)
    lv = -20.0 + torch.nn.functional.softplus(lv + 20.0)
    return (0.5 * lv).exp()


def test_max_aleatoric_uses_all_members_and_the_whole_output():
    obs, act = torch.randn(5, OBS), torch.rand(5, ACT)
    state_std = [_expected_std(torch.tensor(-8.0 + 0.1 * i)) for i in range(7)]
    reward_std = _expected_std(torch.tensor(0.4))
    norms_all = [math.sqrt(OBS * float(s) ** 2 + float(reward_std) ** 2) for s in state_std]
    u_all = _closed_form_model("all").uncertainty(obs, act, "max_aleatoric")
    assert torch.allclose(u_all, torch.full((5,), max(norms_all)), rtol=1e-5)    # member 6, with the reward
    u_elites = _closed_form_model("elites").uncertainty(obs, act, "max_aleatoric")
    assert torch.allclose(u_elites, torch.full((5,), math.sqrt(OBS) * float(state_std[4])), rtol=1e-5)


def test_pairwise_diff_and_ensemble_std_over_next_state_dims_of_the_scope():
    obs, act = torch.randn(3, OBS), torch.rand(3, ACT)
    # means i per dimension: max pairwise distance sqrt(OBS) * (max i - min i)
    assert torch.allclose(_closed_form_model("all").uncertainty(obs, act, "max_pairwise_diff"),
                          torch.full((3,), math.sqrt(OBS) * 6.0), rtol=1e-5)
    assert torch.allclose(_closed_form_model("elites").uncertainty(obs, act, "max_pairwise_diff"),
                          torch.full((3,), math.sqrt(OBS) * 4.0), rtol=1e-5)
    members = torch.arange(7.0)
    var = torch.stack([_expected_std(torch.tensor(-8.0 + 0.1 * i)) ** 2 for i in range(7)])
    mixture = (var + members ** 2).mean() - members.mean() ** 2  # per next-state dim
    assert torch.allclose(_closed_form_model("all").uncertainty(obs, act, "ensemble_std"),
                          torch.full((3,), math.sqrt(OBS * float(mixture))), rtol=1e-5)


def test_samples_come_from_the_elites_whatever_the_scope():
    model = _closed_form_model("all")
    obs, act = torch.zeros(600, OBS), torch.zeros(600, ACT)
    rng = SeedGenerators([0])
    member = model.random_members(rng, 600)[0]
    st = model.step(obs, act, member, ("max_aleatoric",), rng.randn(600, OBS + 1)[0])
    # member i's mean next-state delta is i: the sampled next states sit near the elites' 0, 2, 4
    nearest = st.next_obs.mean(dim=1).round()
    assert set(nearest.unique().tolist()) <= {0.0, 2.0, 4.0}
    assert torch.equal(nearest, model.ensemble.elites[member].float())


# -- 6. bootstrap resamples --------------------------------------------------------------------------
def test_each_member_gets_its_own_bootstrap_resample():
    train_idx = torch.arange(100, 1100)
    idx = member_indices(train_idx, 7, True, torch.Generator().manual_seed(0))
    assert idx.shape == (7, 1000)
    assert bool(((idx >= 100) & (idx < 1100)).all())
    distinct = [len(row.unique()) for row in idx]
    assert all(580 < d < 680 for d in distinct)  # with replacement: ~63.2% of the rows are distinct
    assert len({tuple(row.tolist()) for row in idx}) == 7
    whole = member_indices(train_idx, 7, False, torch.Generator().manual_seed(0))
    assert all(torch.equal(row, train_idx) for row in whole)


# -- 4. RAMBO's recipe -------------------------------------------------------------------------------
def test_rambo_has_its_own_dynamics_settings_and_cached_model():
    rambo, mopo, combo = (resolve_dynamics(DynamicsConfig(), a) for a in ("rambo", "mopo", "combo"))
    assert (rambo.lr, rambo.holdout_ratio, rambo.logvar_loss_coef, rambo.patience) == (3e-4, 0.1, 0.001, 10)
    assert (mopo.lr, mopo.holdout_ratio, mopo.logvar_loss_coef, mopo.patience) == (1e-3, 0.2, 0.01, 5)
    key = dynamics_cache_key
    assert key("f", DynamicsConfig(), 0) == key("f", mopo, 0) == key("f", combo, 0)  # MOPO and COMBO share
    assert key("f", rambo, 0) != key("f", mopo, 0)
    # a user's explicit setting wins over the algorithm's default
    assert resolve_dynamics(DynamicsConfig(lr=1e-3), "rambo").lr == 1e-3


def test_model_buffer_keeps_five_epochs_of_refills():
    spec = RunSpec(agent=AgentConfig(algo="rambo"))
    assert resolved_settings(spec)["model_retain_rollouts"] == 20  # 4 refills per 1000 steps x 5
    assert resolved_settings(RunSpec())["model_retain_rollouts"] == 5


def test_rambo_bc_regresses_a_sampled_action():
    agent = RAMBO(AgentConfig(algo="rambo", hidden=(8,)), OBS, ACT, adv_weight=0.0, rollout_length=1)
    obs, act = torch.randn(1, 16, OBS), torch.rand(1, 16, ACT) * 2 - 1
    before = agent.rng.get_state()
    loss = agent.bc_loss(obs, act)  # (P,) = (1,), the action's noise from the agent stream
    agent.rng.set_state(before)
    sampled, _, _ = agent.actor(obs, agent.rng)
    assert float(loss.detach()) == pytest.approx(float((sampled - act).square().mean().detach()))
    nll = RAMBO(AgentConfig(algo="rambo", hidden=(8,), bc_objective="nll"), OBS, ACT, 0.0, 1)
    nll.actor.load_state_dict(agent.actor.state_dict())
    assert float(nll.bc_loss(obs, act).detach()) != pytest.approx(float(loss.detach()))


def test_rambo_bc_shrinks_the_policy_std_as_offlinerl_kits():
    """The MSE of a sampled action is minimised by a narrow policy; the NLL of noisy targets is not."""
    torch.manual_seed(0)
    obs = torch.randn(2048, OBS)
    act = (torch.tanh(obs[:, :ACT]) * 0.8 + 0.05 * torch.randn(2048, ACT)).clamp(-0.99, 0.99)

    def std_after(objective):
        torch.manual_seed(0)
        agent = RAMBO(AgentConfig(algo="rambo", hidden=(64, 64), bc_objective=objective, bc_epochs=15,
                                  bc_lr=1e-3), OBS, ACT, 0.0, 1)
        agent.obs_norm.fit(obs)
        agent.behaviour_clone(obs, act, SeedGenerators([0]))
        _, log_std = agent.actor.net.gaussian(agent.obs_norm(obs[None]))
        return float(log_std.exp().mean())

    assert std_after("mse") < 0.5 * std_after("nll")


# -- 7. one noise centre for OCEAN and the noise ablation --------------------------------------------
def _fixed_policy(sample_value: float, mean_value: float):
    def policy(obs, rng=None):
        P, N, _ = obs.shape
        return torch.full((P, N, ACT), sample_value), torch.full((P, N, ACT), mean_value)
    return policy


@pytest.mark.parametrize("strategy", ["ocean", "noise"])
@pytest.mark.parametrize("centre, expected", [("sample", -0.6), ("mean", 0.6)])
def test_exploration_noise_is_centred_where_the_config_says(strategy, centre, expected):
    model = _closed_form_model("all")
    cfg = RolloutConfig(strategy=strategy, delta=1e-4, u_T=1e9, noise_centre=centre)
    assert RolloutConfig(strategy=strategy).noise_centre == "sample"  # the default
    roll = make_rollout(cfg, rollout_length=1)
    roll.u_max = 1e9
    r = roll.step(torch.zeros(1, 50, OBS), torch.ones(1, 50, dtype=torch.bool), _fixed_policy(-0.6, 0.6), model,
                  SeedGenerators([0]))
    if strategy == "ocean":
        assert bool(r.explored.all())
    assert torch.allclose(r.actions, torch.full_like(r.actions, expected), atol=1e-3)


def test_ocean_sample_centre_draws_a_fresh_policy_sample_per_exploration_action():
    from ocean_bench.rollout.ocean import OceanRollout

    roll = OceanRollout(RolloutConfig(strategy="ocean", n=4), 1)
    calls = []

    def policy(obs, rng):
        P, N, _ = obs.shape
        calls.append(N)
        return rng.randn(N, ACT), torch.zeros(P, N, ACT)

    centres = roll.noise_centres(torch.zeros(1, 3, OBS), policy, SeedGenerators([0]), 4,
                                 torch.zeros(1, 3, ACT), torch.zeros(1, 3, ACT))
    assert centres.shape == (1, 3, 4, ACT) and calls == [12]
    assert len(centres.reshape(12, ACT).unique(dim=0)) == 12


@pytest.mark.parametrize("strategy", ["ocean", "noise", "mbpo", "truncation"])
def test_stored_penalty_u_belongs_to_the_stored_row(strategy):
    """The u that reaches MOPO's penalty is u(s, stored action), for exploration rows too."""
    torch.manual_seed(0)
    ens = EnsembleDynamics(OBS, ACT, DynamicsConfig(num_members=5, num_elites=3, hidden=(16,),
                                                    weight_decay=(0.0, 0.0)))
    model = DynamicsModel(ens, termination_fn("halfcheetah"))
    roll = make_rollout(RolloutConfig(strategy=strategy, n=6), rollout_length=1)
    roll.u_max = 1e9
    obs = torch.randn(40, OBS)

    def policy(o, rng):
        return torch.tanh(rng.randn(o.shape[1], ACT)), torch.tanh(o[..., :ACT])

    r = roll.step(obs[None], torch.ones(1, 40, dtype=torch.bool), policy, model, SeedGenerators([0]))
    if strategy == "ocean":
        assert 0 < int(r.explored.sum()) < 40
    assert torch.allclose(r.penalty_u[0], model.uncertainty(obs, r.actions[0], "max_aleatoric"), rtol=1e-5)


# -- 8. Tables 3-4: the last 10 evaluations, every 1000 steps ----------------------------------------
def test_tail_evaluations_of_the_paper_profile():
    spec = apply_profile(RunSpec(), "paper")
    tail = [s for s in range(1_980_000, 2_000_001) if in_tail(spec, s)]
    assert tail == list(range(1_991_000, 2_000_001, 1000))
    combo = apply_profile(RunSpec(agent=AgentConfig(algo="combo")), "paper")
    assert [s for s in range(990_000, 1_000_001) if in_tail(combo, s)] == list(range(991_000, 1_000_001, 1000))
    # other profiles: the last 10 evaluations at eval_every
    ci = apply_profile(RunSpec(), "ci")
    assert [s for s in range(1, ci.total_steps + 1) if in_tail(ci, s)] == [5000, 10000, 15000, 20000]


def test_the_train_loop_flags_tail_rows(tmp_path):
    from test_end_to_end import tiny_spec

    from ocean_bench.train import run

    spec = dataclasses.replace(tiny_spec("mbpo"), total_steps=300, eval_every=200, eval_episodes=2,
                               final_eval_episodes=4, tail_evals=2, tail_eval_every=50)
    df = run(spec, tmp_path)
    assert df["step"].tolist() == [200, 250, 300]
    assert df["tail"].tolist() == [False, True, True]
    assert math.isnan(df["tail_score"].iloc[0])
    assert df["eval_episodes"].tolist() == [2, 2, 4]
    final = df.iloc[-1]
    # the final row's tail score is its first eval_episodes episodes, not its 4-episode mean
    assert final["tail_score"] != final["normalized_score_mean"] or final["normalized_score_std"] == 0


def test_agents_are_made_with_their_resolved_defaults():
    mopo = MOPO(AgentConfig(hidden=(8,)), OBS, ACT, penalty_coef=1.0)
    combo = COMBO(AgentConfig(algo="combo", hidden=(8,), combo_critic_hidden=(8,)), OBS, ACT, 1.0, 0.5)
    assert (mopo.cfg.actor_lr_schedule, mopo.cfg.alpha_clamp) == ("cosine", True)
    assert (combo.cfg.actor_lr_schedule, combo.cfg.alpha_clamp) == ("cosine", False)


def test_rambo_model_learns_in_units_of_the_observations_std():
    """target_scale "obs_std" (RAMBO's default): the same training as on normalised observations --
    gradients equal those of an unscaled twin fitted to targets / scale -- and u in those units."""
    from ocean_bench.dynamics.train import ensemble_loss, holdout_mse

    assert resolve_dynamics(DynamicsConfig(), "rambo").target_scale == "obs_std"
    assert resolve_dynamics(DynamicsConfig(), "mopo").target_scale == "none"
    cfg = DynamicsConfig(num_members=3, num_elites=2, hidden=(8,), weight_decay=(1e-4, 1e-4))
    torch.manual_seed(0)
    scaled = EnsembleDynamics(OBS, ACT, dataclasses.replace(cfg, target_scale="obs_std"))
    plain = EnsembleDynamics(OBS, ACT, dataclasses.replace(cfg, target_scale="none"))
    plain.load_state_dict(scaled.state_dict())
    obs = torch.randn(64, OBS) * torch.tensor([0.1, 1.0, 5.0, 20.0])
    scaled.set_target_scale(obs)
    scale = torch.cat([obs.std(0, unbiased=False) + 1e-3, torch.ones(1)])
    assert torch.allclose(scaled.target_scale, scale)
    inputs, targets = torch.randn(3, 32, OBS + ACT), torch.randn(3, 32, OBS + 1) * scale
    mean_s, logvar_s = scaled(inputs)
    mean_p, logvar_p = plain(inputs)
    assert torch.allclose(mean_s, mean_p * scale) and torch.allclose(logvar_s, logvar_p + 2 * scale.log())
    ensemble_loss(scaled, inputs, targets).backward()
    ensemble_loss(plain, inputs, targets / scale).backward()
    for a, b in zip(scaled.parameters(), plain.parameters()):
        assert torch.allclose(a.grad, b.grad, rtol=1e-4, atol=1e-6)
    assert torch.allclose(holdout_mse(scaled, inputs, targets), holdout_mse(plain, inputs, targets / scale))
    o, a = torch.randn(5, OBS), torch.rand(5, ACT)
    u_scaled = DynamicsModel(scaled, termination_fn("halfcheetah")).uncertainty(o, a, "max_aleatoric")
    u_plain = DynamicsModel(plain, termination_fn("halfcheetah")).uncertainty(o, a, "max_aleatoric")
    assert torch.allclose(u_scaled, u_plain, rtol=1e-5)


def test_combo_actor_has_offlinerl_kits_three_layers():
    combo = COMBO(AgentConfig(algo="combo", combo_critic_hidden=(8,)), OBS, ACT, 1.0, 0.5)
    assert [m.weight.shape[-1] for m in combo.actor.net.hidden] == [256, 256, 256]
    mopo = MOPO(AgentConfig(), OBS, ACT, penalty_coef=1.0)
    assert [m.weight.shape[-1] for m in mopo.actor.net.hidden] == [256, 256]


def test_model_termination_is_offlinerl_kits_by_default():
    from ocean_bench.envs import termination_fn

    assert RolloutConfig().model_termination == "offlinerl_kit"
    ok = {"hopper": [1.2, 0.0] + [0.0] * 9, "walker2d": [1.2, 0.0] + [0.0] * 15, "halfcheetah": [0.0] * 17}
    for env, row in ok.items():
        kit, gym_rule = termination_fn(env, "offlinerl_kit"), termination_fn(env, "env")
        healthy = torch.tensor([row])
        assert not kit(healthy).item() and not gym_rule(healthy).item()
        far = healthy.clone()
        far[0, -1] = 150.0                                   # a diverged model state
        assert kit(far).item() and gym_rule(far).item() == (env == "hopper")
        low = healthy.clone()
        low[0, -1] = -150.0
        # OfflineRL-Kit's hopper check bounds obs[1:] from above only; walker2d and halfcheetah both ways
        assert kit(low).item() == (env != "hopper") and gym_rule(low).item() == (env == "hopper")
        nan = healthy.clone()
        nan[0, -1] = float("nan")
        assert kit(nan).item()


def test_dynamics_init_is_offlinerl_kits_truncated_normal():
    torch.manual_seed(0)
    ens = EnsembleDynamics(OBS, ACT, DynamicsConfig())
    first = ens.net.layers[0]
    assert float(first.bias.abs().max()) == 0.0
    assert float(first.weight.std()) == pytest.approx(1 / (2 * math.sqrt(OBS + ACT)), rel=0.05)
    uniform = EnsembleDynamics(OBS, ACT, DynamicsConfig(init="uniform"))
    assert float(uniform.net.layers[0].bias.abs().max()) > 0.0


def test_deterministic_action_draws_no_random_numbers():
    """Neither the global stream nor the seeds' own agent streams move when evaluating."""
    agent = SAC(AgentConfig(hidden=(8,)), OBS, ACT, seeds=[0, 1])
    before = [s.clone() for s in agent.rng.get_state()]
    torch.manual_seed(5)
    agent.act(torch.randn(2, 3, OBS), deterministic=True)
    after_act = torch.rand(1)
    torch.manual_seed(5)
    torch.randn(2, 3, OBS)
    assert torch.equal(torch.rand(1), after_act)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.rng.get_state()))


def test_squash_correction_is_offlinerl_kits():
    from ocean_bench.nn import TanhGaussianActor

    torch.manual_seed(0)
    exact = TanhGaussianActor(OBS, ACT, (8,))
    kit = TanhGaussianActor(OBS, ACT, (8,), squash_eps=1e-6)
    kit.load_state_dict(exact.state_dict())
    obs = torch.randn(64, OBS)
    a1, lp_exact, _ = exact(obs, torch.Generator().manual_seed(1))
    a2, lp_kit, _ = kit(obs, torch.Generator().manual_seed(1))
    mu, log_std = exact.gaussian(obs)
    pre = torch.atanh(a2.clamp(-1 + 1e-7, 1 - 1e-7))
    gauss = torch.distributions.Normal(mu, log_std.exp()).log_prob(pre).sum(-1)
    assert torch.equal(a1, a2)
    assert torch.allclose(lp_kit, gauss - torch.log(1 - a2.square() + 1e-6).sum(-1), atol=1e-3)
    assert SAC(AgentConfig(), OBS, ACT).actor.squash_eps == 1e-6
