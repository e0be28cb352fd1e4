"""Soft Actor-Critic (Haarnoja et al. 2018) with OfflineRL-Kit's defaults.

A population of P seeds at once (P = 1: one run): tanh-Gaussian actors
(:class:`~ocean_bench.nn.EnsembleTanhGaussianActor`, log-std clamped to [-5, 2]) as one P-member
network, twin critics as one 2P-member ensemble, Polyak-averaged targets, automatic temperature
with target entropy -|A| (or ``cfg.target_entropy``). As OfflineRL-Kit's SACPolicy, one step updates
the critics, then the actor, then the temperature (``cfg.update_order``), alpha is clamped to [0, 1]
where it is used (``cfg.alpha_clamp``: MOPO and RAMBO, not COMBO), and MOPO's and COMBO's actor lr
follows a cosine schedule over the run (``cfg.actor_lr_schedule``, see :func:`cosine_lr`). The
log-density's tanh correction is OfflineRL-Kit's log(1 - a^2 + 1e-6) (``cfg.squash_eps``; 0: exact).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from ocean_bench.config import AgentConfig, resolve_agent
from ocean_bench.nn import EnsembleMLP, EnsembleTanhGaussianActor, stack_members
from ocean_bench.rng import AGENT_STREAM, SeedGenerators

#: gradient steps per epoch of OfflineRL-Kit's trainer: its lr scheduler steps once per epoch
STEPS_PER_EPOCH = 1000


def cosine_lr(base_lr: float, step: int, total_steps: int, steps_per_epoch: int = STEPS_PER_EPOCH) -> float:
    """The lr of gradient step ``step`` (1-based) under OfflineRL-Kit's ``CosineAnnealingLR(optim,
    T_max=epochs)`` stepped after every epoch of ``steps_per_epoch`` steps: epoch e = (step - 1) //
    steps_per_epoch uses base_lr * (1 + cos(pi * e / T)) / 2, T = ceil(total_steps / steps_per_epoch)."""
    epochs = max(1, math.ceil(total_steps / steps_per_epoch))
    epoch = (step - 1) // steps_per_epoch
    return base_lr * 0.5 * (1.0 + math.cos(math.pi * epoch / epochs))


class TwinCritic(nn.Module):
    """Q_1 .. Q_k (k = ``num_q``) of P seeds as one P * k-member ensemble, seed-major:
    obs (P, B, obs_dim), act (P, B, act_dim) -> (P, k, B)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], num_q: int = 2,
                 hidden_bf16: bool = False, members: int = 1) -> None:
        super().__init__()
        self.num_q = num_q
        self.net = EnsembleMLP(members * num_q, obs_dim + act_dim, 1, hidden, nn.ReLU, hidden_bf16=hidden_bf16)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], dim=-1)
        P, B = x.shape[:2]
        x = x.unsqueeze(1).expand(P, self.num_q, B, x.shape[-1]).reshape(P * self.num_q, B, -1)
        return self.net(x).view(P, self.num_q, B)


def seeded(seeds: list[int], build) -> nn.Module:
    """The population of ``build()`` modules, member p built under ``torch.manual_seed(seeds[p])`` (as
    seed p's run alone builds it), stacked seed-major (:func:`~ocean_bench.nn.stack_members`)."""
    parts = []
    for s in seeds:
        torch.manual_seed(s)
        parts.append(build())
    return stack_members(parts)


class SAC:
    """SAC for a population of P seeds (``seeds``; P = 1 is a single run) on batches of dicts of
    (P, B, ...) tensors with keys observations, actions, rewards, next_observations, terminals.
    Every seed has its own actor, twin critics, targets and temperature; the loss is the sum of the
    seeds' losses, so each seed's gradients and Adam steps are its own. The update's noise comes
    from each seed's own generator (``self.rng``, the seeds' agent stream).

    The hooks a model-based loop calls (defaults: do nothing) are ``model_reward`` (reward stored
    for model transitions), ``pretrain`` (before the first step) and ``update_model`` (after each
    step; returns True when it changed the dynamics model)."""

    #: estimator whose u(s, a) of each model transition reaches ``model_reward``
    penalty_estimator = "max_aleatoric"

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, device: str = "cpu",
                 critic_hidden: tuple[int, ...] | None = None, actor_hidden: tuple[int, ...] | None = None,
                 seeds: list[int] | tuple[int, ...] = (0,)) -> None:
        cfg = resolve_agent(cfg)
        self.cfg = cfg
        self.device = device
        self.seeds = list(seeds)
        P = len(self.seeds)
        bf16 = cfg.precision == "bf16"
        a_hidden, c_hidden = actor_hidden or cfg.hidden, critic_hidden or cfg.hidden

        def build():  # seed p's networks, in the order a single run makes them
            return nn.ModuleDict({
                "actor": EnsembleTanhGaussianActor(1, obs_dim, act_dim, a_hidden, hidden_bf16=bf16,
                                                   squash_eps=cfg.squash_eps),
                "critic": TwinCritic(obs_dim, act_dim, c_hidden, hidden_bf16=bf16)})

        nets = seeded(self.seeds, build).to(device)
        self.actor, self.critic = nets["actor"], nets["critic"]
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.rng = SeedGenerators(self.seeds, device, offset=AGENT_STREAM)
        self.log_alpha = torch.zeros(P, device=device, requires_grad=True)
        self.target_entropy = -float(act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        self._actor_params = list(self.actor.parameters())
        self.actor_opt = torch.optim.Adam(self._actor_params, lr=cfg.actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, foreach=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)

    @property
    def population(self) -> int:
        return len(self.seeds)

    def alpha(self) -> torch.Tensor:
        """(P,) temperatures used in the losses (detached): exp(log alpha), clamped to [0, 1] when
        ``cfg.alpha_clamp``."""
        alpha = self.log_alpha.detach().exp()
        return alpha.clamp(0.0, 1.0) if self.cfg.alpha_clamp else alpha

    def set_step(self, step: int, total_steps: int) -> None:
        """Before gradient step ``step`` (1-based) of ``total_steps``: the actor's lr for it. A pure
        function of the step, so a resumed run continues the schedule exactly."""
        if self.cfg.actor_lr_schedule == "cosine":
            lr = cosine_lr(self.cfg.actor_lr, step, total_steps)
            for group in self.actor_opt.param_groups:
                group["lr"] = lr

    # -- acting --------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """(P, B, obs_dim) -> (P, B, A); the deterministic action draws no random numbers, so
        evaluations leave the training run's random streams alone."""
        if deterministic:
            return self.actor(obs, deterministic=True)[2]
        return self.actor(obs, self.rng)[0]

    @torch.no_grad()
    def rollout_policy(self, obs: torch.Tensor, rng: SeedGenerators):
        """(P, N, obs_dim) -> (sampled action, deterministic action), both (P, N, A), for model
        rollouts; the noise from ``rng`` (the seeds' data stream)."""
        sample, _, mean = self.actor(obs, rng)
        return sample, mean

    # -- hooks of the model-based loop --------------------------------------------------------
    def model_reward(self, rewards: torch.Tensor, uncertainty: torch.Tensor) -> torch.Tensor:
        """(P, M), (P, M) -> (P, M) reward stored for model transitions; plain SAC keeps the model's."""
        return rewards

    def pretrain(self, real, rng: SeedGenerators) -> None:
        """Called once before training with the real-data buffer and the seeds' data stream."""

    def update_model(self, step: int, model, real, rng: SeedGenerators) -> bool:
        """Called after every gradient step; True when the dynamics model was changed."""
        return False

    def diagnostics(self) -> dict[str, torch.Tensor]:
        """(P,) numbers about the agent's latest model update, logged at each evaluation."""
        return {}

    # -- learning ------------------------------------------------------------------------------
    def critic_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """Soft Bellman error of both critics: (P,) per seed (summed over the critics), and detached
        (P,) diagnostics."""
        alpha = self.alpha().unsqueeze(1)
        with torch.no_grad():
            next_a, next_logp, _ = self.actor(batch["next_observations"], self.rng)
            q_next = self.critic_target(batch["next_observations"], next_a).amin(1) - alpha * next_logp
            target = batch["rewards"] + self.cfg.gamma * (1.0 - batch["terminals"]) * q_next
        q = self.critic(batch["observations"], batch["actions"])                 # (P, 2, B)
        loss = (q - target.unsqueeze(1)).square().mean(dim=2).sum(dim=1)
        return loss, {"q_mean": q.detach().mean(dim=(1, 2))}

    def actor_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(P,) per-seed actor losses and the (P, B) log-probs of the sampled actions."""
        action, logp, _ = self.actor(obs, self.rng)
        q = self.critic(obs, action).amin(1)
        return (self.alpha().unsqueeze(1) * logp - q).mean(dim=1), logp

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One gradient step of every seed's critics, actor and temperature (in ``cfg.update_order``).
        Returns detached (P,) tensors (no host sync here: the caller decides when to read them)."""
        if self.cfg.update_order == "critic_first":
            critic_loss, info = self._critic_step(batch)
            actor_loss = self._actor_and_alpha_step(batch)
        else:
            actor_loss = self._actor_and_alpha_step(batch)
            critic_loss, info = self._critic_step(batch)
        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()),
                                 self.cfg.tau)
        return {"actor_loss": actor_loss.detach(), "critic_loss": critic_loss.detach(),
                "alpha": self.alpha(), **info}

    def _critic_step(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        critic_loss, info = self.critic_loss(batch)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        self.critic_opt.step()
        return critic_loss, info

    def _actor_and_alpha_step(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        actor_loss, logp = self.actor_loss(batch["observations"])
        self.actor_opt.zero_grad(set_to_none=True)
        # gradients of the actor's parameters only: the critics' would be discarded anyway
        actor_loss.sum().backward(inputs=self._actor_params)
        self.actor_opt.step()
        alpha_loss = -(self.log_alpha.unsqueeze(1) * (logp.detach() + self.target_entropy)).mean(dim=1)
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.sum().backward()
        self.alpha_opt.step()
        return actor_loss

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Every tensor has the population on its first axis (seed p's slice is its own state; see
        :func:`~ocean_bench.population.member_state`) or is a 0-dim value all seeds share."""
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "critic_target": self.critic_target.state_dict(), "log_alpha": self.log_alpha.detach(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "alpha_opt": self.alpha_opt.state_dict(), "rng": torch.stack(self.rng.get_state())}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.rng.set_state(list(state["rng"]))
