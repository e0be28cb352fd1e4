"""RAMBO (Rigter et al. 2022): robust adversarial model-based offline RL.

The agent itself is SAC on real and model transitions, with the model's own rewards (no penalty).
Its conservatism lives in the dynamics model, which plays a zero-sum game against the policy:
every ``adv_update_freq`` policy steps the ensemble T_phi takes ``adv_steps`` gradient steps on

    L(phi) = adv_weight * E_{s ~ rollout, a ~ pi(.|s), (s', r) ~ T_phi(.|s, a)}[ A * log T_phi(s', r | s, a) ]
             + L_NLL(phi; D)

    A(s, a, s', r) = r + gamma * (1 - done(s')) * min_j Q_j(s', pi_det(s')) - min_j Q_j(s, a),
                     standardised over the batch.

E[A * grad log T_phi] is the gradient of the policy's value in the model with respect to phi (the
likelihood-ratio trick with the model as the "policy"), so descending L lowers the likelihood of
transitions that are better than the critic expects: the model's value of pi falls, while the
supervised Gaussian NLL on real transitions keeps the model consistent with the data. States
follow model rollouts of ``adv_rollout_length`` steps that restart from dataset states; each
step draws a fresh real batch for the NLL term. log T_phi is the density of the sampled [s' - s, r]
under the elites' uniform mixture.

Before training: observation statistics of the dataset and ``bc_epochs`` of behaviour cloning
(``bc_objective``: by default, as OfflineRL-Kit's RAMBO, the squared error of an action sampled
from the actor to the dataset action; "nll": -log pi(a|s) of the dataset action, which leaves the
policy's std large: ~0.37 against ~0.008 after 50 epochs). The normalisation is internal to
the agent: actor and critics see (s - mean) / std, every method takes raw observations, so the
rollout strategies and the evaluation need not know it exists.

Settings are OfflineRL-Kit's run_rambo.py defaults (rollouts every 250 steps, a model buffer of 20
refills, real ratio 0.5, adversarial updates of 1000 steps of batch 256 every 1000 steps, Adam 3e-4,
50 BC epochs of batch 256 at lr 1e-4, alpha lr 3e-4 and target entropy -3, adv_weight per task; its
own dynamics model: lr 3e-4, holdout 0.1, log-variance bound coefficient 0.001, patience 10, see
``config.ALGO_DYNAMICS_DEFAULTS``, with its next-state targets in units of the observations' std, as
OfflineRL-Kit's model on normalised observations: ``DynamicsConfig.target_scale``). The mixture
density is the joint one over the target's dimensions, as in OfflineRL-Kit's later rambo.py (its
earlier copies mix each dimension separately and sum the logs). One difference from its code, on
purpose: BC batches are shuffled every epoch (its loop draws a permutation it then does not use).

Shapes are the population's (batches (P, B, ...), losses and diagnostics (P,)), but a RAMBO run is one
seed (P = 1): the adversary trains the run's one dynamics model, so each seed needs its own model and
the constructor refuses more than one seed. Randomness: BC batches, adversarial rollouts, real batches
and the model's samples come from the seeds' data stream (the ``rng`` the loop passes); the actor's
noise in the BC loss from the agent stream (``self.rng``), as in SAC's update.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ocean_bench import OceanBenchError
from ocean_bench.agents.sac import SAC
from ocean_bench.config import AgentConfig
from ocean_bench.dynamics.ensemble import EnsembleDynamics
from ocean_bench.dynamics.train import ensemble_loss
from ocean_bench.envs import TerminationFn
from ocean_bench.nn import EnsembleTanhGaussianActor
from ocean_bench.rng import SeedGenerators


class ObsNormalizer(nn.Module):
    """(P, B, obs_dim) -> (obs - mean) / std with the dataset's mean and std (+ 1e-3, as OfflineRL-Kit);
    ``mean``, ``std`` are (P, 1, obs_dim) buffers (population first, like every tensor of the agent's
    state), the same for every seed. Identity until :meth:`fit`."""

    def __init__(self, obs_dim: int, members: int = 1, eps: float = 1e-3) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("mean", torch.zeros(members, 1, obs_dim))
        self.register_buffer("std", torch.ones(members, 1, obs_dim))

    @torch.no_grad()
    def fit(self, obs: torch.Tensor) -> None:
        """obs (N, obs_dim): population mean and std per dimension."""
        self.mean.copy_(obs.mean(0).expand_as(self.mean))
        self.std.copy_((obs.std(0, unbiased=False) + self.eps).expand_as(self.std))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.mean) / self.std


class NormalizedInput(nn.Module):
    """``net(normalizer(obs), *rest)``: the wrapped actor or critic takes raw observations."""

    def __init__(self, net: nn.Module, normalizer: ObsNormalizer) -> None:
        super().__init__()
        self.net = net
        self.normalizer = normalizer

    def forward(self, obs: torch.Tensor, *rest, **kwargs):
        return self.net(self.normalizer(obs), *rest, **kwargs)


def actor_log_prob(actor: EnsembleTanhGaussianActor, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """log pi(a|s) of given actions: obs (P, B, obs_dim) as the actor takes them, action (P, B, A) in
    [-1, 1] -> (P, B). The inverse tanh is clamped (1 +- a >= 1e-6) so dataset actions on the bounds
    stay finite."""
    mu, log_std = actor.gaussian(obs)
    pre = 0.5 * (torch.log((1 + action).clamp_min(1e-6)) - torch.log((1 - action).clamp_min(1e-6)))
    z = (pre - mu) / log_std.exp()
    log_gauss = (-0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    return log_gauss - torch.log(1 - action.square() + 1e-6).sum(-1)


def mixture_log_prob(mean: torch.Tensor, logvar: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """log( (1/K) sum_k N(x; mean_k, exp(logvar_k)) ): mean, logvar (K, B, D), x (B, D) -> (B,)."""
    log_n = -0.5 * ((x - mean).square() * torch.exp(-logvar) + logvar + math.log(2 * math.pi)).sum(-1)
    return torch.logsumexp(log_n, dim=0) - math.log(mean.shape[0])


class RAMBO(SAC):
    """``adv_weight``: weight of the adversarial term; ``rollout_length``: the run's model rollout
    length (the adversarial rollouts' length unless ``cfg.adv_rollout_length`` is set); ``seeds``: one."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, adv_weight: float, rollout_length: int,
                 device: str = "cpu", seeds: list[int] | tuple[int, ...] = (0,)) -> None:
        if len(seeds) != 1:
            raise OceanBenchError(f"RAMBO trains one seed per process (got seeds {list(seeds)}): "
                                  "its adversarial model update is per seed")
        super().__init__(cfg, obs_dim, act_dim, device, seeds=seeds)
        self.adv_weight = adv_weight
        self.adv_rollout_length = cfg.adv_rollout_length or rollout_length
        # one normaliser shared by the actor, the critics and the target critics (a module without
        # parameters: the optimisers and the Polyak update see the same parameters as before)
        self.obs_norm = ObsNormalizer(obs_dim, self.population).to(device)
        self.actor = NormalizedInput(self.actor, self.obs_norm)
        self.critic = NormalizedInput(self.critic, self.obs_norm)
        self.critic_target = NormalizedInput(self.critic_target, self.obs_norm)
        self.adv_opt: torch.optim.Optimizer | None = None
        self._adv_opt_state: dict | None = None  # restored from a checkpoint before the optimiser exists
        self.bc_losses = torch.zeros(self.population, 0, device=device)
        self.adv_info: dict[str, torch.Tensor] = {}

    # -- before training -----------------------------------------------------------------------
    def pretrain(self, real, rng: SeedGenerators) -> None:
        """Fit the observation normaliser on the dataset (``real``: the buffer of its rows every seed
        samples from), then behaviour-clone the actor; ``rng``: the seeds' data stream."""
        n = int(real.size[0])  # once, before training
        obs, act = real.data["observations"][0, :n], real.data["actions"][0, :n]
        self.obs_norm.fit(obs)
        self.bc_losses = self.behaviour_clone(obs, act, rng)

    def bc_loss(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """obs (P, B, obs_dim) raw, act (P, B, A) -> (P,): mean of (a~ - a)^2 with a~ ~ pi(.|s) (noise
        from the agent stream; ``bc_objective`` "mse"), or -E log pi(a|s) ("nll")."""
        if self.cfg.bc_objective == "mse":
            sampled, _, _ = self.actor(obs, self.rng)
            return (sampled - act).square().mean(dim=(1, 2))
        return -actor_log_prob(self.actor.net, self.obs_norm(obs), act).mean(dim=1)

    def behaviour_clone(self, obs: torch.Tensor, act: torch.Tensor, rng: SeedGenerators) -> torch.Tensor:
        """``cfg.bc_epochs`` epochs of minibatches from a fresh permutation per seed and epoch (the last
        partial batch dropped) with a fresh Adam at ``cfg.bc_lr``. obs (N, obs_dim), act (N, A): the
        dataset. Returns (P, bc_epochs): each seed's mean loss per epoch (device tensor)."""
        cfg = self.cfg
        opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.bc_lr, foreach=True)
        n = len(obs)
        bs = min(cfg.bc_batch_size, n)
        losses = []
        for _ in range(cfg.bc_epochs):
            # a uniform permutation per seed: the order of float64 uniforms (ties have probability ~0)
            perm = rng.rand(n, dtype=torch.float64).argsort(dim=1, stable=True)      # (P, n)
            total = torch.zeros(self.population, device=obs.device)
            for b in range(n // bs):
                idx = perm[:, b * bs:(b + 1) * bs]
                loss = self.bc_loss(obs[idx], act[idx])
                opt.zero_grad(set_to_none=True)
                loss.sum().backward()
                opt.step()
                total += loss.detach()
            losses.append(total / max(1, n // bs))
        return torch.stack(losses, dim=1) if losses else torch.zeros(self.population, 0, device=obs.device)

    # -- the adversarial model update ----------------------------------------------------------
    def adversarial_loss(self, ensemble: EnsembleDynamics, termination: TerminationFn, obs: torch.Tensor,
                         act: torch.Tensor, real_batch: dict[str, torch.Tensor],
                         rng: SeedGenerators) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """L(phi) for one batch of the one seed (P = 1). obs (1, B, obs_dim), act (1, B, A): the
        rollout's states and the policy's actions; real_batch: dataset transitions (1, B', ...) for the
        NLL term; ``rng``: the seed's data stream (elite choice and sampling noise). Returns the (1,)
        loss (differentiable in the ensemble only), next_obs (1, B, obs_dim) sampled from a random elite
        per row, and detached (1,) adv_loss, nll_loss, advantage_raw (mean of A before
        standardisation), log_prob (mean)."""
        elites = ensemble.elites
        B = obs.shape[1]
        x = torch.cat([obs, act], dim=-1)[0]
        mean, logvar = ensemble(x, elites)  # (K, B, obs_dim + 1)
        rows = torch.arange(B, device=obs.device)
        with torch.no_grad():
            pick = rng.randint(len(elites), B)[0]
            mu, std = mean[pick, rows], (0.5 * logvar[pick, rows]).exp()
            sample = mu + std * rng.randn(*mu.shape, dtype=mu.dtype)[0]   # (B, obs_dim + 1) = [s' - s, r]
            next_obs, reward = obs + sample[:, :-1], sample[:, -1].unsqueeze(0)  # (1, B, obs_dim), (1, B)
            done = termination(next_obs.flatten(0, 1)).view(1, B).float()
            next_q = self.critic(next_obs, self.act(next_obs, deterministic=True)).amin(1)
            advantage = reward + self.cfg.gamma * (1.0 - done) * next_q - self.critic(obs, act).amin(1)  # (1, B)
            adv_raw = advantage.mean(dim=1)
            advantage = (advantage - advantage.mean(dim=1, keepdim=True)) / \
                (advantage.std(dim=1, keepdim=True) + 1e-6)
        log_prob = mixture_log_prob(mean, logvar, sample).unsqueeze(0)  # (1, B), gradient through mean and logvar
        adv_loss = (advantage * log_prob).mean(dim=1)

        inputs = torch.cat([real_batch["observations"], real_batch["actions"]], dim=-1)[0]
        targets = torch.cat([real_batch["next_observations"] - real_batch["observations"],
                             real_batch["rewards"].unsqueeze(-1)], dim=-1)[0]
        E = ensemble.cfg.num_members
        nll = ensemble_loss(ensemble, inputs.expand(E, *inputs.shape), targets.expand(E, *targets.shape)).view(1)
        loss = self.adv_weight * adv_loss + nll
        info = {"adv_loss": adv_loss.detach(), "nll_loss": nll.detach(), "advantage_raw": adv_raw,
                "log_prob": log_prob.detach().mean(dim=1)}
        return loss, next_obs, info

    def adversarial_update(self, model, real, rng: SeedGenerators) -> dict[str, torch.Tensor]:
        """``cfg.adv_steps`` Adam steps on ``model.ensemble`` (trained in place, through the module
        itself: the DynamicsModel's own methods are no-grad); ``rng``: the seed's data stream. Returns
        the mean of each info value, (1,) device tensors (no host sync)."""
        cfg = self.cfg
        ensemble = model.ensemble
        opt = self._adversary_optimizer(ensemble)
        sums: dict[str, torch.Tensor] = {}
        steps = 0
        while steps < cfg.adv_steps:
            obs = real.sample(cfg.adv_batch_size, rng)["observations"]
            for _ in range(self.adv_rollout_length):
                act, _ = self.rollout_policy(obs, rng)
                loss, obs, info = self.adversarial_loss(ensemble, model.termination, obs, act,
                                                        real.sample(cfg.adv_batch_size, rng), rng)
                opt.zero_grad(set_to_none=True)
                loss.sum().backward()
                opt.step()
                for k, v in info.items():
                    sums[k] = sums[k] + v if k in sums else v
                steps += 1
                if steps == cfg.adv_steps:
                    break
        self.adv_info = {k: v / steps for k, v in sums.items()}
        return self.adv_info

    def _adversary_optimizer(self, ensemble: EnsembleDynamics) -> torch.optim.Optimizer:
        """Adam over the ensemble's parameters, created at the first update and kept across updates."""
        if self.adv_opt is None:
            self.adv_opt = torch.optim.Adam(ensemble.parameters(), lr=self.cfg.adv_lr, foreach=True)
            if self._adv_opt_state is not None:
                self.adv_opt.load_state_dict(self._adv_opt_state)
                self._adv_opt_state = None
        return self.adv_opt

    def diagnostics(self) -> dict[str, torch.Tensor]:
        """(P,) means over the latest adversarial update (adv_loss, nll_loss, ...)."""
        return dict(self.adv_info)

    def update_model(self, step: int, model, real, rng: SeedGenerators) -> bool:
        """After policy step ``step`` (1-based): the adversarial update every ``cfg.adv_update_freq``
        steps, with the seed's data stream ``rng``."""
        if self.cfg.adv_update_freq <= 0 or step % self.cfg.adv_update_freq:
            return False
        self.adversarial_update(model, real, rng)
        return True  # the dynamics changed (the loop recomputes OCEAN's u_max only if the run asks)

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """SAC's state (the normaliser's statistics ride in the actor's and critics' entries) and the
        adversary's Adam state. The ensemble's weights are the loop's to save (``model.ensemble``)."""
        state = super().state_dict()
        opt = self.adv_opt.state_dict() if self.adv_opt is not None else self._adv_opt_state
        if opt is not None:
            state["adv_opt"] = opt
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if "adv_opt" in state:
            if self.adv_opt is not None:
                self.adv_opt.load_state_dict(state["adv_opt"])
            else:
                self._adv_opt_state = state["adv_opt"]
