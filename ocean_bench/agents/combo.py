"""COMBO (Yu et al. 2021): conservative offline model-based policy optimisation.

SAC on batches of real and model transitions whose critics are, in addition to the Bellman error,
made conservative with the CQL(H) regulariser (Kumar et al. 2020): Q is pushed down on actions at
states drawn from rho (the model rollouts, or real and model rows together) and pushed up on the
dataset's own (s, a):

    L_Q = E_batch[(Q(s, a) - y)^2]
          + beta * ( E_{s ~ rho}[ T * log sum_a exp(Q(s, a) / T) ]  -  E_{(s, a) ~ D}[ Q(s, a) ] )

with y = r + gamma * (1 - done) * min_j Q'_j(s', a'), a' ~ pi(.|s') (no entropy term: OfflineRL-Kit's
deterministic backup). The soft maximum over actions is CQL(H)'s importance-sampled estimate: for
every state s of rho, R actions from each of three proposals, each Q corrected by the log-density
of the action under its proposal,

    pi(.|s):   Q(s, a) - log pi(a|s)
    pi(.|s'):  Q(s, a) - log pi(a|s')        (actions of the next state, valued at s)
    U[-1, 1]:  Q(s, a) - log 2^-A

and T * logsumexp over the corrected values: by default (``cql_logsumexp`` "per_repeat", as
OfflineRL-Kit's code) over the 3 proposals of each (state, repeat) pair, then the mean over the R
repeats; "all": over all 3R samples of a state, as CQL's reference code. The policy and temperature
updates are SAC's (actor first, then alpha, then the critics, alpha unclamped, as OfflineRL-Kit's).
With ``cql_lagrange`` the weight becomes alpha' * beta with alpha' >= 0 tuned by dual gradient
ascent so that beta * gap approaches ``cql_target_gap`` (CQL-Lagrange).

Settings are OfflineRL-Kit's run_combo.py defaults: R = 10, T = 1, real ratio 0.5, actor and critics
of [256, 256, 256] (``combo_actor_hidden``, ``combo_critic_hidden``), beta and the rollout length per
task (``offlinerl_kit_hparams.csv``).
"""

from __future__ import annotations

import math

import torch

from ocean_bench import OceanBenchError
from ocean_bench.agents.sac import SAC
from ocean_bench.config import AgentConfig


class COMBO(SAC):
    """COMBO for a population of P seeds (``seeds``; P = 1: one run) on batches of dicts of (P, B, ...)
    tensors laid out by the training loop: in each seed's batch the ``n_real(B)`` real rows come first,
    then the model rows.

    ``cql_weight``: beta. ``real_ratio``: the run's real ratio, used only to find the real rows
    (:meth:`n_real`). Actions are assumed to lie in [-1, 1]^A (the tanh actor's range).
    ``critic_hidden``/``actor_hidden``: None: ``cfg.combo_critic_hidden``/``cfg.combo_actor_hidden``.
    Every seed has its own multiplier alpha' (``cql_log_alpha`` (P,)); every draw of the
    conservative term (proposal actions) comes from the seed's own generator (``self.rng``)."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, cql_weight: float, real_ratio: float,
                 device: str = "cpu", critic_hidden: tuple[int, ...] | None = None,
                 actor_hidden: tuple[int, ...] | None = None, seeds: list[int] | tuple[int, ...] = (0,)) -> None:
        super().__init__(cfg, obs_dim, act_dim, device, critic_hidden=critic_hidden or cfg.combo_critic_hidden,
                         actor_hidden=actor_hidden or cfg.combo_actor_hidden, seeds=seeds)
        if not 0.0 < real_ratio <= 1.0:
            raise OceanBenchError(f"COMBO needs real rows in its batch: real_ratio must be in (0, 1], got {real_ratio}")
        if cfg.cql_rho == "model" and real_ratio == 1.0:
            raise OceanBenchError("cql_rho 'model' needs model rows in the batch: real_ratio must be < 1")
        self.act_dim = act_dim
        self.cql_weight = cql_weight
        self.real_ratio = real_ratio
        self.cql_log_alpha = torch.zeros(self.population, device=device, requires_grad=True)
        self.cql_alpha_opt = torch.optim.Adam([self.cql_log_alpha], lr=cfg.cql_alpha_lr)

    def n_real(self, batch_size: int) -> int:
        """How many leading rows of each seed's batch are real: the training loop (``ocean_bench.train``)
        builds each batch as ``int(batch_size * real_ratio)`` real rows followed by the model rows."""
        return int(batch_size * self.real_ratio)

    # -- the conservative term ---------------------------------------------------------------
    def soft_max_q(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """(P, N, obs_dim), (P, N, obs_dim) -> (P, 2, N): T * log sum_a exp(Q_j(s, a) / T) for both
        critics of every seed, estimated from R actions of each proposal with CQL(H)'s importance
        correction (grouped as ``cfg.cql_logsumexp`` says); the draws from each seed's generator."""
        R, T = self.cfg.num_repeat_actions, self.cfg.cql_temperature
        P, N = obs.shape[:2]
        s = obs.repeat_interleave(R, dim=1)  # (P, N * R, obs_dim), row n * R + k is state n
        with torch.no_grad():
            a_pi, logp_pi, _ = self.actor(s, self.rng)
            a_next, logp_next, _ = self.actor(next_obs.repeat_interleave(R, dim=1), self.rng)
            a_unif = 2.0 * self.rng.rand(*a_pi.shape[1:], dtype=a_pi.dtype) - 1.0
            log_unif = torch.full_like(logp_pi, -self.act_dim * math.log(2.0))
            log_density = torch.stack([logp_pi, logp_next, log_unif], dim=1).view(P, 1, 3, N, R)
        q = self.critic(s.repeat(1, 3, 1), torch.cat([a_pi, a_next, a_unif], dim=1)).view(P, 2, 3, N, R)
        if self.cfg.cql_logsumexp == "per_repeat":
            return (T * torch.logsumexp((q - log_density) / T, dim=2)).mean(dim=3)
        return T * torch.logsumexp((q - log_density) / T, dim=(2, 4))

    def cql_multiplier(self) -> torch.Tensor:
        """alpha' (P,): 1 without the Lagrange variant; else exp(log alpha') clamped to [0, 1e6]."""
        if not self.cfg.cql_lagrange:
            return torch.ones(self.population, device=self.cql_log_alpha.device)
        return self.cql_log_alpha.detach().exp().clamp(0.0, 1e6)

    def critic_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """TD error of both critics + the conservative term. Batch tensors (P, B, ...); returns the (P,)
        per-seed losses and detached (P,) q_mean, cql_gap (mean over critics of the estimated
        E_rho[soft max Q] - E_D[Q]) and cql_alpha (alpha')."""
        obs, act, next_obs = batch["observations"], batch["actions"], batch["next_observations"]
        B = obs.shape[1]
        n_real = self.n_real(B)
        if n_real == 0:
            raise OceanBenchError(f"a batch of {B} rows at real ratio {self.real_ratio} has no real rows")

        # Bellman error on every row (real and model)
        with torch.no_grad():
            next_a, next_logp, _ = self.actor(next_obs, self.rng)
            q_next = self.critic_target(next_obs, next_a).amin(1)                  # (P, B)
            if not self.cfg.cql_deterministic_backup:
                q_next = q_next - self.alpha().unsqueeze(1) * next_logp
            target = batch["rewards"] + self.cfg.gamma * (1.0 - batch["terminals"]) * q_next
        q = self.critic(obs, act)                                                     # (P, 2, B)
        td = (q - target.unsqueeze(1)).square().mean(dim=2).sum(dim=1)               # (P,)

        # push down at the states of rho, push up on the dataset's (s, a): gap (P, 2), one per critic
        rho = slice(0, None) if self.cfg.cql_rho == "mix" else slice(n_real, None)
        gap = self.soft_max_q(obs[:, rho], next_obs[:, rho]).mean(dim=2) - q[:, :, :n_real].mean(dim=2)
        cql_alpha = self.cql_multiplier()
        if self.cfg.cql_lagrange:
            conservative = cql_alpha.unsqueeze(1) * (self.cql_weight * gap - self.cfg.cql_target_gap)
        else:
            conservative = self.cql_weight * gap
        loss = td + conservative.sum(dim=1)
        return loss, {"q_mean": q.detach().mean(dim=(1, 2)), "cql_gap": gap.detach().mean(dim=1),
                      "cql_alpha": cql_alpha}

    def lagrange_step(self, gap: torch.Tensor) -> None:
        """One dual ascent step on every seed's log alpha': alpha' grows while beta * gap > target,
        shrinks below. ``gap``: the detached (P,) ``cql_gap`` of the step's critic loss."""
        alpha = self.cql_log_alpha.exp().clamp(0.0, 1e6)
        loss = -alpha * (self.cql_weight * gap - self.cfg.cql_target_gap)           # (P,)
        self.cql_alpha_opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        self.cql_alpha_opt.step()

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """SAC's step (actor, temperature, critics with the loss above), then the multipliers' step.
        The critic loss uses alpha' from before this step, as OfflineRL-Kit's does. Returns detached
        (P,) tensors (SAC's and cql_gap, cql_alpha)."""
        info = super().update(batch)
        if self.cfg.cql_lagrange:
            self.lagrange_step(info["cql_gap"])
        return info

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """SAC's, and alpha' (P,) with its Adam's state (population first, as every tensor)."""
        return {**super().state_dict(), "cql_log_alpha": self.cql_log_alpha.detach(),
                "cql_alpha_opt": self.cql_alpha_opt.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        with torch.no_grad():
            self.cql_log_alpha.copy_(state["cql_log_alpha"])
        self.cql_alpha_opt.load_state_dict(state["cql_alpha_opt"])
