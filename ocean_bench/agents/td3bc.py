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

A population of P seeds at once (P = 1: one run), as :class:`~ocean_bench.agents.sac.SAC`: every seed
has its own actor, twin critics and targets (P- and 2P-member ensembles), the loss is the sum of the
seeds' losses and the smoothing noise comes from each seed's own generator.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from ocean_bench.agents.sac import TwinCritic, seeded
from ocean_bench.config import AgentConfig, resolve_agent
from ocean_bench.nn import EnsembleMLP
from ocean_bench.rng import AGENT_STREAM, SeedGenerators

#: added to the dataset's state std before dividing (TD3+BC's normalisation)
STATE_STD_EPS = 1e-3


class DeterministicActor(nn.Module):
    """TD3's policies of P seeds: one P-member ReLU MLP with a tanh output,
    (P, B, obs_dim) -> (P, B, A) in [-1, 1]."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = EnsembleMLP(members, obs_dim, act_dim, hidden, nn.ReLU)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class TD3BC:
    """TD3+BC for a population of P seeds (``seeds``; P = 1 is a single run) on batches of dicts
    (observations, actions, rewards, next_observations, terminals) of (P, B, ...) tensors in the
    dataset's units (the agent normalises states itself)."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, device: str = "cpu",
                 seeds: list[int] | tuple[int, ...] = (0,)) -> None:
        cfg = resolve_agent(cfg)
        self.cfg = cfg
        self.device = device
        self.seeds = list(seeds)

        def build():  # seed p's networks, in the order a single run makes them
            return nn.ModuleDict({"actor": DeterministicActor(1, obs_dim, act_dim, cfg.hidden),
                                  "critic": TwinCritic(obs_dim, act_dim, cfg.hidden)})

        nets = seeded(self.seeds, build).to(device)
        self.actor, self.critic = nets["actor"], nets["critic"]
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.rng = SeedGenerators(self.seeds, device, offset=AGENT_STREAM)
        self._actor_params = list(self.actor.parameters())
        self.actor_opt = torch.optim.Adam(self._actor_params, lr=cfg.td3bc_actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, foreach=True)
        # the dataset's statistics, the same for every seed: set by fit_dataset (fresh or resumed),
        # so not part of the checkpoint
        self.obs_mean = torch.zeros(obs_dim, device=device)
        self.obs_std = torch.ones(obs_dim, device=device)
        self.step = 1
        self.last_actor_loss = torch.zeros(len(self.seeds), device=device)

    @property
    def population(self) -> int:
        return len(self.seeds)

    # -- the loop's hooks ----------------------------------------------------------------------
    def fit_dataset(self, ds) -> dict:
        """Before training (fresh or resumed, the result is the same): the state normalisation from the
        dataset ``ds`` (a :class:`~ocean_bench.data.dataset.Dataset`), shared by all seeds. Returns
        settings to record (none)."""
        if self.cfg.td3bc_normalize_states:
            obs = torch.as_tensor(ds.observations, dtype=torch.float64)
            self.obs_mean = obs.mean(0).float().to(self.device)
            self.obs_std = (obs.std(0, correction=0) + STATE_STD_EPS).float().to(self.device)
        return {}

    def set_step(self, step: int, total_steps: int) -> None:
        """Before gradient step ``step`` (1-based): the actors learn on steps 1, 1 + policy_freq, ..."""
        self.step = step

    def diagnostics(self) -> dict[str, torch.Tensor]:
        return {}

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """(P, B, obs_dim) -> (P, B, obs_dim): (s - mean) / std of the dataset (identity without
        normalisation)."""
        return (obs - self.obs_mean) / self.obs_std

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """(P, B, obs_dim) -> (P, B, A): pi(s) (the policy is deterministic; evaluation draws no random
        numbers)."""
        return self.actor(self.normalize(obs))

    # -- losses ----------------------------------------------------------------------------------
    def critic_loss(self, obs, act, rew, next_obs, done) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised states (P, B, obs_dim), actions (P, B, A), rewards and terminals (P, B) ->
        (L_Q (P,), Q (P, 2, B)); the smoothing noise from each seed's generator."""
        with torch.no_grad():
            noise = (self.rng.randn(*act.shape[1:]) * self.cfg.policy_noise).clamp(-self.cfg.noise_clip,
                                                                                     self.cfg.noise_clip)
            next_a = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
            y = rew + self.cfg.gamma * (1.0 - done) * self.critic_target(next_obs, next_a).amin(1)
        q = self.critic(obs, act)
        return (q - y.unsqueeze(1)).square().mean(dim=2).sum(dim=1), q

    def actor_loss(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised states (P, B, obs_dim), dataset actions (P, B, A) -> (L_pi (P,), lambda (P,))."""
        pi = self.actor(obs)
        q = self.critic(obs, pi)[:, 0]                                            # Q_1: (P, B)
        lam = self.cfg.td3bc_alpha / q.abs().mean(dim=1).detach()
        return -lam * q.mean(dim=1) + (pi - act).square().mean(dim=(1, 2)), lam

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One critic step of every seed; on actor steps also the actor step and the targets' Polyak
        update. Returns detached (P,) tensors (actor_loss: the latest actor step's); no host sync."""
        obs, next_obs = self.normalize(batch["observations"]), self.normalize(batch["next_observations"])
        critic_loss, q = self.critic_loss(obs, batch["actions"], batch["rewards"], next_obs, batch["terminals"])
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        self.critic_opt.step()
        if (self.step - 1) % self.cfg.policy_freq == 0:
            actor_loss, _ = self.actor_loss(obs, batch["actions"])
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.sum().backward(inputs=self._actor_params)
            self.actor_opt.step()
            self.last_actor_loss = actor_loss.detach()
            with torch.no_grad():
                for target, net in ((self.actor_target, self.actor), (self.critic_target, self.critic)):
                    torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), self.cfg.tau)
        return {"actor_loss": self.last_actor_loss, "critic_loss": critic_loss.detach(),
                "q_mean": q.detach().mean(dim=(1, 2))}

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Every tensor has the population on its first axis (see
        :func:`~ocean_bench.population.member_state`) or is a 0-dim value all seeds share; the
        dataset's normalisation is not in it (:meth:`fit_dataset` sets it on resume)."""
        return {"actor": self.actor.state_dict(), "actor_target": self.actor_target.state_dict(),
                "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "last_actor_loss": self.last_actor_loss, "rng": torch.stack(self.rng.get_state())}

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "actor_target", "critic", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.last_actor_loss = state["last_actor_loss"].to(self.device)
        self.rng.set_state(list(state["rng"]))
