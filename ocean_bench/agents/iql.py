"""IQL (Kostrikov et al. 2022): implicit Q-learning, model-free; no action outside the dataset is ever
valued. One step, as OfflineRL-Kit's IQLPolicy (value, then critics, then actor):

    L_V  = E_D[ L_2^tau( min_j Q'_j(s, a) - V(s) ) ],        L_2^tau(u) = |tau - 1(u < 0)| * u^2
    L_Q  = sum_j E_D[ (r + gamma * (1 - done) * V(s') - Q_j(s, a))^2 ]
    L_pi = -E_D[ min(exp(beta * (min_j Q'_j(s, a) - V(s))), w_max) * log pi(a|s) ]

(Q' the Polyak-averaged target critics; V and the weights held constant where they are targets). The
policy is a Gaussian with a tanh-bounded mean and a state-independent log-std (OfflineRL-Kit's
``DiagGaussian``, unbounded=False, conditioned_sigma=False); it acts with its mean. Rewards are scaled
by 1000 / (max - min return of the dataset's episodes), as the IQL paper does for locomotion
(``iql_reward_scaling``). All linear layers start orthogonal (gain sqrt 2) with zero bias, as
run_iql.py. Defaults (run_iql.py, see reference/SOURCES.md): tau 0.7, beta 3, w_max 100, lr 3e-4 for
actor, critics and value, [256, 256] networks, gamma 0.99, Polyak 0.005, batch 256, no lr schedule.

A population of P seeds at once (P = 1: one run), as :class:`~ocean_bench.agents.sac.SAC`: every seed
has its own actor, value, twin critics and targets (P-, P- and 2P-member ensembles) and the loss is the
sum of the seeds' losses. The update draws no random numbers.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from ocean_bench import OceanBenchError
from ocean_bench.agents.sac import TwinCritic, seeded
from ocean_bench.config import AgentConfig, resolve_agent
from ocean_bench.nn import EnsembleLinear, EnsembleMLP

#: IQL's reward scale for locomotion: 1000 / (max - min episode return)
RETURN_RANGE_SCALE = 1000.0


def expectile_loss(u: torch.Tensor, tau: float) -> torch.Tensor:
    """L_2^tau(u) = |tau - 1(u < 0)| * u^2, elementwise (same shape as ``u``)."""
    return torch.where(u < 0, 1.0 - tau, tau) * u.square()


def orthogonal_init(module: nn.Module, gain: float = math.sqrt(2.0)) -> None:
    """Every linear layer of ``module`` (``nn.Linear`` and each member of an ``EnsembleLinear``):
    orthogonal weights of the given gain, zero bias."""
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, nn.Linear):
                nn.init.orthogonal_(m.weight, gain=gain)
                nn.init.zeros_(m.bias)
            elif isinstance(m, EnsembleLinear):
                for e in range(m.weight.shape[0]):  # weight (E, in, out): member e maps x -> x @ W_e
                    w = torch.empty(m.weight.shape[2], m.weight.shape[1])
                    nn.init.orthogonal_(w, gain=gain)
                    m.weight[e].copy_(w.T)
                m.bias.zero_()


class GaussianActor(nn.Module):
    """The policies of P seeds, pi_p(a|s) = N(tanh(mu_p(s)), diag(exp(log_std_p))^2): one P-member ReLU
    MLP mu and log_std a (P, A) parameter (starts at 0)."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = EnsembleMLP(members, obs_dim, act_dim, hidden, nn.ReLU)
        self.log_std = nn.Parameter(torch.zeros(members, act_dim))

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        """(P, B, obs_dim) -> (P, B, A) in [-1, 1]."""
        return torch.tanh(self.net(obs))

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(P, B, obs_dim), (P, B, A) -> (P, B): log pi(a|s), summed over action dimensions."""
        mu = self.mean(obs)
        log_std = self.log_std.unsqueeze(1)
        z = (act - mu) * torch.exp(-log_std)
        return (-0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


class IQL:
    """IQL for a population of P seeds (``seeds``; P = 1 is a single run) on batches of dicts
    (observations, actions, rewards, next_observations, terminals) of (P, B, ...) tensors, rewards in
    the dataset's units (the agent scales them by ``reward_scale``)."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, device: str = "cpu",
                 seeds: list[int] | tuple[int, ...] = (0,)) -> None:
        cfg = resolve_agent(cfg)
        self.cfg = cfg
        self.device = device
        self.seeds = list(seeds)

        def build():  # seed p's networks, made and initialised in the order of a single run
            nets = nn.ModuleDict({"actor": GaussianActor(1, obs_dim, act_dim, cfg.hidden),
                                  "critic": TwinCritic(obs_dim, act_dim, cfg.hidden),
                                  "value": EnsembleMLP(1, obs_dim, 1, cfg.hidden, nn.ReLU)})
            for net in nets.values():
                orthogonal_init(net)
            return nets

        nets = seeded(self.seeds, build).to(device)
        self.actor, self.critic, self.value = nets["actor"], nets["critic"], nets["value"]
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self._actor_params = list(self.actor.parameters())
        self.actor_opt = torch.optim.Adam(self._actor_params, lr=cfg.iql_actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, foreach=True)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=cfg.iql_value_lr, foreach=True)
        # the dataset's, the same for every seed: set by fit_dataset (fresh or resumed), not checkpointed
        self.reward_scale = 1.0

    @property
    def population(self) -> int:
        return len(self.seeds)

    # -- the loop's hooks ----------------------------------------------------------------------
    def fit_dataset(self, ds) -> dict:
        """Before training (fresh or resumed, the same): the reward scale, shared by all seeds, from the
        dataset ``ds``'s episode returns (:meth:`~ocean_bench.data.dataset.Dataset.episode_returns`).
        Returns ``{"reward_scale": ...}`` to record with the run's settings."""
        if self.cfg.iql_reward_scaling:
            returns = ds.episode_returns()
            spread = float(returns.max() - returns.min())
            if not spread > 0:
                raise OceanBenchError(f"IQL's reward scaling needs episodes of different returns; dataset "
                                      f"{ds.task} has {len(returns)} episode(s) spanning {spread}")
            self.reward_scale = RETURN_RANGE_SCALE / spread
        return {"reward_scale": self.reward_scale}

    def set_step(self, step: int, total_steps: int) -> None:
        """No schedule (run_iql.py's lr_decay is off)."""

    def diagnostics(self) -> dict[str, torch.Tensor]:
        return {}

    def v(self, obs: torch.Tensor) -> torch.Tensor:
        """(P, B, obs_dim) -> (P, B): ``self.value(obs)[..., 0]``, its one-column output layer as a dot
        product: a batched matmul with a single output column is not bit-exact between one member
        and several (on CPU one member takes a matrix-vector path), so a seed's V would depend on
        whether it has companions; the dot product is the same for any P."""
        head = self.value.out
        return (self.value._hidden(obs) * head.weight.transpose(1, 2)).sum(-1) + head.bias[:, :, 0]

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """(P, B, obs_dim) -> (P, B, A): the policies' means (evaluation draws no random numbers)."""
        return self.actor.mean(obs)

    # -- losses ----------------------------------------------------------------------------------
    def value_loss(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(P,) L_V on states (P, B, obs_dim) and dataset actions (P, B, A)."""
        with torch.no_grad():
            q = self.critic_target(obs, act).amin(1)
        return expectile_loss(q - self.v(obs), self.cfg.iql_expectile).mean(dim=1)

    def critic_loss(self, obs, act, rew, next_obs, done) -> tuple[torch.Tensor, torch.Tensor]:
        """L_Q with scaled rewards ``rew`` (P, B), terminals ``done`` (P, B) -> (loss (P,), Q (P, 2, B))."""
        with torch.no_grad():
            y = rew + self.cfg.gamma * (1.0 - done) * self.v(next_obs)
        q = self.critic(obs, act)
        return (q - y.unsqueeze(1)).square().mean(dim=2).sum(dim=1), q

    def advantage_weights(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(P, B): min(exp(beta * (min_j Q'_j(s, a) - V(s))), w_max), no gradient."""
        with torch.no_grad():
            adv = self.critic_target(obs, act).amin(1) - self.v(obs)
            return torch.exp(self.cfg.iql_beta * adv).clamp(max=self.cfg.iql_adv_max)

    def actor_loss(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(P,) L_pi: advantage-weighted behaviour cloning of the dataset actions (P, B, A)."""
        return -(self.advantage_weights(obs, act) * self.actor.log_prob(obs, act)).mean(dim=1)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Value, critic and actor steps of every seed, then the critics' Polyak update. Returns detached
        (P,) tensors; no host sync."""
        obs, act = batch["observations"], batch["actions"]
        value_loss = self.value_loss(obs, act)
        self.value_opt.zero_grad(set_to_none=True)
        value_loss.sum().backward()
        self.value_opt.step()
        critic_loss, q = self.critic_loss(obs, act, self.reward_scale * batch["rewards"], batch["next_observations"],
                                          batch["terminals"])
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        self.critic_opt.step()
        actor_loss = self.actor_loss(obs, act)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.sum().backward(inputs=self._actor_params)
        self.actor_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), self.cfg.tau)
        return {"actor_loss": actor_loss.detach(), "critic_loss": critic_loss.detach(),
                "q_mean": q.detach().mean(dim=(1, 2)), "value_loss": value_loss.detach()}

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Every tensor has the population on its first axis (see
        :func:`~ocean_bench.population.member_state`) or is a 0-dim value all seeds share; the reward
        scale is not in it (:meth:`fit_dataset` sets it on resume)."""
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "critic_target": self.critic_target.state_dict(), "value": self.value.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "value_opt": self.value_opt.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "critic_target", "value", "actor_opt", "critic_opt", "value_opt"):
            getattr(self, name).load_state_dict(state[name])
