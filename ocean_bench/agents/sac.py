"""Soft Actor-Critic (Haarnoja et al. 2018) with OfflineRL-Kit's defaults.

Tanh-Gaussian actor (:class:`~ocean_bench.nn.TanhGaussianActor`, log-std clamped to [-5, 2]), twin
critics evaluated as one batched 2-member ensemble, Polyak-averaged targets, automatic temperature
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
from ocean_bench.nn import EnsembleMLP, TanhGaussianActor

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
    """Q_1, Q_2 as one 2-member ensemble: (B, obs), (B, act) -> (2, B)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], num_q: int = 2,
                 hidden_bf16: bool = False) -> None:
        super().__init__()
        self.num_q = num_q
        self.net = EnsembleMLP(num_q, obs_dim + act_dim, 1, hidden, nn.ReLU, hidden_bf16=hidden_bf16)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], dim=-1)
        x = x.expand(self.num_q, *x.shape) if x.dim() == 2 else x
        return self.net(x).squeeze(-1)


class SAC:
    """SAC on batches of dicts with keys observations, actions, rewards, next_observations, terminals.

    The hooks a model-based loop calls (defaults: do nothing) are ``model_reward`` (reward stored
    for model transitions), ``pretrain`` (before the first step) and ``update_model`` (after each
    step; returns True when it changed the dynamics model)."""

    #: estimator whose u(s, a) of each model transition reaches ``model_reward``
    penalty_estimator = "max_aleatoric"

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, device: str = "cpu",
                 critic_hidden: tuple[int, ...] | None = None, actor_hidden: tuple[int, ...] | None = None) -> None:
        cfg = resolve_agent(cfg)
        self.cfg = cfg
        self.device = device
        bf16 = cfg.precision == "bf16"
        self.actor = TanhGaussianActor(obs_dim, act_dim, actor_hidden or cfg.hidden, hidden_bf16=bf16,
                                       squash_eps=cfg.squash_eps).to(device)
        self.critic = TwinCritic(obs_dim, act_dim, critic_hidden or cfg.hidden, hidden_bf16=bf16).to(device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.zeros((), device=device, requires_grad=True)
        self.target_entropy = -float(act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        self._actor_params = list(self.actor.parameters())
        self.actor_opt = torch.optim.Adam(self._actor_params, lr=cfg.actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, foreach=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)

    def alpha(self) -> torch.Tensor:
        """The temperature used in the losses (detached): exp(log alpha), clamped to [0, 1] when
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
        """(B, obs_dim) -> (B, A); the deterministic action draws no random numbers, so evaluations
        leave the training run's random stream alone."""
        if deterministic:
            return self.actor(obs, deterministic=True)[2]
        return self.actor(obs)[0]

    @torch.no_grad()
    def rollout_policy(self, obs: torch.Tensor, generator: torch.Generator | None = None):
        """(B, obs_dim) -> (sampled action (B, A), deterministic action (B, A)) for model rollouts."""
        sample, _, mean = self.actor(obs, generator)
        return sample, mean

    # -- hooks of the model-based loop --------------------------------------------------------
    def model_reward(self, rewards: torch.Tensor, uncertainty: torch.Tensor) -> torch.Tensor:
        """(M,), (M,) -> (M,) reward stored for model transitions; plain SAC keeps the model's."""
        return rewards

    def pretrain(self, real, generator: torch.Generator | None = None) -> None:
        """Called once before training with the real-data buffer."""

    def update_model(self, step: int, model, real, generator: torch.Generator | None = None) -> bool:
        """Called after every gradient step; True when the dynamics model was changed."""
        return False

    def diagnostics(self) -> dict[str, float]:
        """Numbers about the agent's latest model update, logged at each evaluation."""
        return {}

    # -- learning ------------------------------------------------------------------------------
    def critic_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """Soft Bellman error of both critics."""
        alpha = self.alpha()
        with torch.no_grad():
            next_a, next_logp, _ = self.actor(batch["next_observations"])
            q_next = self.critic_target(batch["next_observations"], next_a).amin(0) - alpha * next_logp
            target = batch["rewards"] + self.cfg.gamma * (1.0 - batch["terminals"]) * q_next
        q = self.critic(batch["observations"], batch["actions"])
        loss = (q - target).square().mean(dim=1).sum()
        return loss, {"q_mean": q.mean().detach()}

    def actor_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        action, logp, _ = self.actor(obs)
        q = self.critic(obs, action).amin(0)
        return (self.alpha() * logp - q).mean(), logp

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One gradient step of critics, actor and temperature (in ``cfg.update_order``). Returns
        detached scalar tensors (no host sync here: the caller decides when to read them)."""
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
        critic_loss.backward()
        self.critic_opt.step()
        return critic_loss, info

    def _actor_and_alpha_step(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        actor_loss, logp = self.actor_loss(batch["observations"])
        self.actor_opt.zero_grad(set_to_none=True)
        # gradients of the actor's parameters only: the critics' would be discarded anyway
        actor_loss.backward(inputs=self._actor_params)
        self.actor_opt.step()
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        return actor_loss

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "critic_target": self.critic_target.state_dict(), "log_alpha": self.log_alpha.detach(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "alpha_opt": self.alpha_opt.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
