"""TD3+BC (Fujimoto & Gu 2021): TD3 with a behaviour-cloning term in the actor's objective, model-free.

Critics (twin, clipped double Q with target policy smoothing):

    y = r + gamma * (1 - done) * min_j Q'_j(s', clip(pi'(s') + clip(eps, -c, c), -1, 1)),  eps ~ N(0, sigma^2)
    L_Q = sum_j E_D[(Q_j(s, a) - y)^2]

Actor, every ``policy_freq`` critic steps (then the Polyak update of actor and critic targets):

    L_pi = -lambda * E_D[Q_1(s, pi(s))] + E_D[(pi(s) - a)^2],   lambda = alpha / E_D[|Q_1(s, pi(s))|]

(lambda held constant in the gradient). States are normalised by the dataset's mean and std + 1e-3
(``td3bc_normalize_states``), in training and when acting. Defaults (the paper's, OfflineRL-Kit's
run_td3bc.py; see reference/SOURCES.md): alpha 2.5, sigma 0.2, c 0.5, policy_freq 2, lr 3e-4 for actor
and critics, [256, 256] networks, gamma 0.99, tau 0.005, batch 256.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from ocean_bench.agents.sac import TwinCritic
from ocean_bench.config import AgentConfig, resolve_agent
from ocean_bench.nn import relu_mlp

#: added to the dataset's state std before dividing (TD3+BC's normalisation)
STATE_STD_EPS = 1e-3


class DeterministicActor(nn.Module):
    """TD3's policy: an MLP with a tanh output, (B, obs_dim) -> (B, A) in [-1, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        layers, d = relu_mlp(obs_dim, hidden)
        self.net = nn.Sequential(*layers, nn.Linear(d, act_dim), nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class TD3BC:
    """TD3+BC on batches of dicts (observations, actions, rewards, next_observations, terminals), (B, ...)
    each, in the dataset's units (the agent normalises states itself)."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, device: str = "cpu") -> None:
        cfg = resolve_agent(cfg)
        self.cfg = cfg
        self.device = device
        self.actor = DeterministicActor(obs_dim, act_dim, cfg.hidden).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic = TwinCritic(obs_dim, act_dim, cfg.hidden).to(device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self._actor_params = list(self.actor.parameters())
        self.actor_opt = torch.optim.Adam(self._actor_params, lr=cfg.td3bc_actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, foreach=True)
        self.obs_mean = torch.zeros(obs_dim, device=device)
        self.obs_std = torch.ones(obs_dim, device=device)
        self.step = 1
        self.last_actor_loss = torch.zeros((), device=device)

    # -- the loop's hooks ----------------------------------------------------------------------
    def fit_dataset(self, ds) -> dict:
        """Before training (fresh or resumed, the result is the same): the state normalisation from the
        dataset ``ds`` (a :class:`~ocean_bench.data.dataset.Dataset`). Returns settings to record (none)."""
        if self.cfg.td3bc_normalize_states:
            obs = torch.as_tensor(ds.observations, dtype=torch.float64)
            self.obs_mean = obs.mean(0).float().to(self.device)
            self.obs_std = (obs.std(0, correction=0) + STATE_STD_EPS).float().to(self.device)
        return {}

    def set_step(self, step: int, total_steps: int) -> None:
        """Before gradient step ``step`` (1-based): the actor learns on steps 1, 1 + policy_freq, ..."""
        self.step = step

    def diagnostics(self) -> dict[str, float]:
        return {}

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> (B, obs_dim): (s - mean) / std of the dataset (identity without normalisation)."""
        return (obs - self.obs_mean) / self.obs_std

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """(B, obs_dim) -> (B, A): pi(s) (the policy is deterministic; evaluation draws no random numbers)."""
        return self.actor(self.normalize(obs))

    # -- losses ----------------------------------------------------------------------------------
    def critic_loss(self, obs, act, rew, next_obs, done) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised states (B, obs_dim), actions (B, A), rewards and terminals (B,) -> (L_Q, Q (2, B))."""
        with torch.no_grad():
            noise = (torch.randn_like(act) * self.cfg.policy_noise).clamp(-self.cfg.noise_clip, self.cfg.noise_clip)
            next_a = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
            y = rew + self.cfg.gamma * (1.0 - done) * self.critic_target(next_obs, next_a).amin(0)
        q = self.critic(obs, act)
        return (q - y).square().mean(dim=1).sum(), q

    def actor_loss(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised states (B, obs_dim), dataset actions (B, A) -> (L_pi, lambda)."""
        pi = self.actor(obs)
        q = self.critic(obs, pi)[0]
        lam = self.cfg.td3bc_alpha / q.abs().mean().detach()
        return -lam * q.mean() + (pi - act).square().mean(), lam

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One critic step; on actor steps also the actor step and the targets' Polyak update. Returns
        detached scalars (actor_loss: the latest actor step's)."""
        obs, next_obs = self.normalize(batch["observations"]), self.normalize(batch["next_observations"])
        critic_loss, q = self.critic_loss(obs, batch["actions"], batch["rewards"], next_obs, batch["terminals"])
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        if (self.step - 1) % self.cfg.policy_freq == 0:
            actor_loss, _ = self.actor_loss(obs, batch["actions"])
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward(inputs=self._actor_params)
            self.actor_opt.step()
            self.last_actor_loss = actor_loss.detach()
            with torch.no_grad():
                for target, net in ((self.actor_target, self.actor), (self.critic_target, self.critic)):
                    torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), self.cfg.tau)
        return {"actor_loss": self.last_actor_loss, "critic_loss": critic_loss.detach(), "q_mean": q.mean().detach()}

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "actor_target": self.actor_target.state_dict(),
                "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "last_actor_loss": self.last_actor_loss}

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "actor_target", "critic", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.last_actor_loss = state["last_actor_loss"]
