"""The rollout interface and the k-step loop every strategy shares, for a population of P seeds.

``strategy.rollout(start_obs, policy, model, rng) -> (transitions, stats)``

- ``start_obs`` (P, B, obs_dim): each seed's states sampled from the dataset.
- ``policy(obs (P, N, obs_dim), rng) -> (sampled action, deterministic action)``, both (P, N, act_dim):
  seed p's actor acts on row p and draws its noise from ``rng``.
- ``model``: a :class:`~ocean_bench.dynamics.ensemble.DynamicsModel`, shared by the population: all
  P * rows of a step go through one (chunked) ensemble forward.
- ``rng``: :class:`~ocean_bench.rng.SeedGenerators`; every draw (the policy's noise, exploration noise,
  elite choice, the model's sampling noise) is seed p's own, so seed p's rows are those it gets alone.
- ``transitions``: dict of (P, M, ...) tensors, M = B * rollout_length, step-major then start state:
  observations, actions, rewards (the model's, not yet penalised), next_observations, terminals
  (float), uncertainty (u of the stored action under ``penalty_estimator``, for the reward penalty),
  and ``valid`` (P, M) bool: the rows to store (trajectory alive and the row kept), in the order a
  step-by-step compaction gives; the loop stores them with ``buffer.add(trans, trans["valid"])``.
- ``stats``: name -> (P,) tensor, one value per seed (:data:`STAT_KEYS`, see :meth:`RolloutStrategy.rollout`).

Fixed shapes, no host sync: every row steps through all ``rollout_length`` steps under an ``alive``
(P, B) mask; a row whose trajectory ended (terminal or truncated) re-steps its last state and stores
nothing. A strategy implements :meth:`RolloutStrategy.step`: given the states of one rollout step,
which transition each row stores and whether its trajectory stops. The loop does the bookkeeping.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ocean_bench.config import RolloutConfig
from ocean_bench.dynamics.ensemble import ModelStep
from ocean_bench.rng import SeedGenerators

Transitions = dict[str, torch.Tensor]
Policy = Callable[[torch.Tensor, SeedGenerators], tuple[torch.Tensor, torch.Tensor]]
QUANTILES = (0.1, 0.5, 0.9)
TRANSITION_KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "uncertainty")
STAT_KEYS = ("transitions", "frac_explored", "frac_truncated", "mean_length", "u_policy_q10", "u_policy_q50",
             "u_policy_q90", "u_stored_q10", "u_stored_q50", "u_stored_q90", "u_max")


@dataclass
class StepResult:
    """What each of the (P, B) rows stores at one rollout step.

    actions/next_obs (P, B, .), rewards/terminals/penalty_u/u_policy/u_stored (P, B), keep/explored
    (P, B) bool. Rows with ``keep`` False store nothing and their trajectory stops (truncation)."""

    actions: torch.Tensor
    next_obs: torch.Tensor
    rewards: torch.Tensor
    terminals: torch.Tensor
    penalty_u: torch.Tensor
    u_policy: torch.Tensor
    u_stored: torch.Tensor
    keep: torch.Tensor
    explored: torch.Tensor


class RolloutStrategy:
    name = "base"
    #: whether the strategy needs u_max (the max uncertainty over the dataset's (s, a))
    needs_u_max = False
    #: a plugin's own parameters: a dataclass (every field with a default); ``self.params`` is its
    #: instance for the run (``cfg.params``), None for a strategy without one
    Params: type | None = None

    def __init__(self, cfg: RolloutConfig, rollout_length: int, penalty_estimator: str = "max_aleatoric"):
        self.cfg = cfg
        self.rollout_length = rollout_length
        self.penalty_estimator = penalty_estimator
        self.estimators = tuple(dict.fromkeys((cfg.estimator, penalty_estimator)))
        #: 0-dim (or (P,)) tensor, or a float (a resumed run's); None until :meth:`prepare`
        self.u_max: torch.Tensor | float | None = None
        self.params = None if self.Params is None else self.Params(**dict(cfg.params))

    @classmethod
    def rows_per_state(cls, cfg: RolloutConfig) -> int:
        """Model rows one state costs per rollout step (for ``--dry-run``'s estimate): 1."""
        return 1

    def prepare(self, model, dataset_obs: torch.Tensor, dataset_act: torch.Tensor) -> None:
        """Called after the model is trained (and again whenever the model changes, e.g. RAMBO's
        adversarial updates): u_max = max over the dataset's own (s, a) of u under ``cfg.estimator``,
        a 0-dim device tensor (no host sync)."""
        if self.needs_u_max:
            self.u_max = model.uncertainty(dataset_obs, dataset_act, self.cfg.estimator).max()

    def truncation_bound(self, u: torch.Tensor) -> torch.Tensor:
        """lambda * u_max, broadcastable to ``u`` (P, B)."""
        u_max = torch.as_tensor(self.u_max, dtype=u.dtype, device=u.device)
        return self.cfg.lam * (u_max.unsqueeze(-1) if u_max.dim() == 1 else u_max)

    def step(self, obs: torch.Tensor, alive: torch.Tensor, policy: Policy, model,
             rng: SeedGenerators) -> StepResult:
        """obs (P, B, obs_dim), alive (P, B) bool (the rows whose trajectory goes on) -> StepResult."""
        raise NotImplementedError

    def model_step(self, model, obs: torch.Tensor, act: torch.Tensor, member: torch.Tensor,
                   rng: SeedGenerators) -> ModelStep:
        """obs (P, N, D), act (P, N, A), member (P, N) -> ModelStep of (P, N, ...) tensors: the P * N
        rows in one model step, with each seed's sampling noise (P, N, D + 1) from its generator."""
        P, N, D = obs.shape
        noise = rng.randn(N, D + 1)
        st = model.step(obs.reshape(P * N, D), act.reshape(P * N, -1), member.reshape(P * N), self.estimators,
                        noise.reshape(P * N, D + 1))
        return ModelStep(st.next_obs.view(P, N, D), st.rewards.view(P, N), st.terminals.view(P, N),
                         {k: v.view(P, N) for k, v in st.uncertainty.items()})

    def noise_centres(self, obs: torch.Tensor, policy: Policy, rng: SeedGenerators, n: int, sample: torch.Tensor,
                      mean: torch.Tensor) -> torch.Tensor:
        """(P, B, n, A) actions the exploration noise is added to (``cfg.noise_centre``): "mean": the
        deterministic action ``mean`` (P, B, A) repeated; "sample": n fresh draws of pi(.|s) per state
        (n = 1: the given ``sample`` (P, B, A) itself), so a^e ~ pi^e = pi + N(0, delta^2)."""
        P, B, A = mean.shape
        if self.cfg.noise_centre == "mean" or self.cfg.delta == "random":  # uniform actions need no centre
            return mean.unsqueeze(2).expand(P, B, n, A)
        if n == 1:
            return sample.unsqueeze(2)
        return policy(obs.repeat_interleave(n, dim=1), rng)[0].view(P, B, n, A)

    def perturb(self, base_action: torch.Tensor, rng: SeedGenerators) -> torch.Tensor:
        """base (P, ..., A) -> clip(base + N(0, delta^2), -1, 1), or U[-1, 1] when delta = "random"."""
        shape = base_action.shape[1:]
        if self.cfg.delta == "random":
            return 2.0 * rng.rand(*shape).to(base_action.dtype) - 1.0
        noise = rng.randn(*shape, dtype=base_action.dtype)
        return (base_action + float(self.cfg.delta) * noise).clamp(-1.0, 1.0)

    @torch.no_grad()
    def rollout(self, start_obs: torch.Tensor, policy: Policy, model,
                rng: SeedGenerators) -> tuple[Transitions, dict[str, torch.Tensor]]:
        """Roll every start state (P, B, obs_dim) for ``rollout_length`` steps.

        stats, (P,) each: transitions (stored), frac_explored (of stored transitions; 0 when none),
        frac_truncated (of trajectories, stopped by the lambda * u_max rule), mean_length (stored steps
        per trajectory), u_policy_q{10,50,90} (over the live rows of every step) and
        u_stored_q{10,50,90} (over the stored rows; NaN when none), under ``cfg.estimator``, and u_max
        (NaN when the strategy has none)."""
        P, B, _ = start_obs.shape
        dev = start_obs.device
        obs = start_obs
        alive = torch.ones(P, B, dtype=torch.bool, device=dev)
        truncated = torch.zeros(P, dtype=torch.long, device=dev)
        nan = torch.tensor(float("nan"), device=dev)
        parts: dict[str, list[torch.Tensor]] = {k: [] for k in (*TRANSITION_KEYS, "valid", "explored", "u_policy",
                                                                 "u_stored")}
        for _ in range(self.rollout_length):
            r = self.step(obs, alive, policy, model, rng)
            valid = alive & r.keep
            for key, v in zip(TRANSITION_KEYS, (obs, r.actions, r.rewards, r.next_obs, r.terminals.float(),
                                                r.penalty_u)):
                parts[key].append(v)
            parts["valid"].append(valid)
            parts["explored"].append(r.explored & valid)
            parts["u_policy"].append(torch.where(alive, r.u_policy.float(), nan))
            parts["u_stored"].append(torch.where(valid, r.u_stored.float(), nan))
            truncated = truncated + (alive & ~r.keep).sum(1)
            alive = valid & ~r.terminals
            obs = torch.where(alive.unsqueeze(-1), r.next_obs, obs)  # an ended row re-steps its last state
        cat = {key: torch.cat(v, dim=1) for key, v in parts.items()}   # (P, M, ...), step-major
        trans = {key: cat[key] for key in (*TRANSITION_KEYS, "valid")}
        stored = cat["valid"].sum(1).float()
        stats = {"transitions": stored,
                 "frac_explored": torch.where(stored > 0, cat["explored"].sum(1).float() / stored.clamp_min(1.0),
                                              0.0),
                 "frac_truncated": truncated.float() / B,
                 "mean_length": stored / B,
                 "u_max": (nan if self.u_max is None else
                           torch.as_tensor(self.u_max, dtype=torch.float32, device=dev)).expand(P).clone()}
        q = torch.tensor(QUANTILES, device=dev)
        for name in ("u_policy", "u_stored"):
            qs = torch.nanquantile(cat[name], q, dim=1)                 # (len(QUANTILES), P)
            for level, v in zip(QUANTILES, qs):
                stats[f"{name}_q{int(level * 100)}"] = v
        return trans, {k: stats[k] for k in STAT_KEYS}
