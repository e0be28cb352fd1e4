"""Probabilistic ensemble dynamics: E Gaussian MLPs evaluated in one batched forward.

Inputs [s, a] are standardised with the training set's mean/std; each member predicts a Gaussian
over the target [s' - s, r] with a learned, soft-clamped log-variance (bounds initialised at
0.5 / -10 as in MBPO / OfflineRL-Kit).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ocean_bench.config import DynamicsConfig, resolve_dynamics
from ocean_bench.dynamics.uncertainty import estimate, get_estimator
from ocean_bench.envs import TerminationFn
from ocean_bench.nn import EnsembleMLP
from ocean_bench.rng import SeedGenerators


class EnsembleDynamics(nn.Module):
    """Gaussian ensemble over [s' - s, r]. ``elites`` is a (num_elites,) long buffer.

    With ``cfg.target_scale`` "obs_std" the network predicts [(s' - s) / scale, r] (``target_scale``
    buffer: the dataset's observation std + 1e-3, then 1 for the reward) and its log-variance bounds
    apply there; :meth:`forward` still returns raw units (mean * scale, logvar + 2 log scale), whose
    Gaussian NLL differs from the normalised one by a constant, so training is the same."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: DynamicsConfig) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.cfg = resolve_dynamics(cfg)  # None fields: MOPO's (the loop passes its algorithm's, resolved)
        out_dim = obs_dim + 1
        self.net = EnsembleMLP(cfg.num_members, obs_dim + act_dim, 2 * out_dim, cfg.hidden, nn.SiLU)
        if self.cfg.init == "trunc_normal":  # OfflineRL-Kit's EnsembleLinear: N(0, 1/(2 sqrt(in)))^2, zero bias
            with torch.no_grad():
                for layer in self.net.layers:
                    nn.init.trunc_normal_(layer.weight, std=1.0 / (2.0 * layer.weight.shape[1] ** 0.5))
                    layer.bias.zero_()
        self.max_logvar = nn.Parameter(torch.full((1, 1, out_dim), 0.5))
        self.min_logvar = nn.Parameter(torch.full((1, 1, out_dim), -10.0))
        self.register_buffer("input_mean", torch.zeros(obs_dim + act_dim))
        self.register_buffer("input_std", torch.ones(obs_dim + act_dim))
        self.register_buffer("elites", torch.arange(cfg.num_elites))
        self.register_buffer("target_scale", torch.ones(out_dim))
        self.scaled = self.cfg.target_scale == "obs_std"

    def set_input_scaler(self, inputs: torch.Tensor) -> None:
        self.input_mean.copy_(inputs.mean(0))
        self.input_std.copy_(inputs.std(0).clamp_min(1e-6))

    def set_target_scale(self, obs: torch.Tensor) -> None:
        """obs (N, obs_dim): the next-state targets' scale, std (population) + 1e-3 as OfflineRL-Kit's
        ``normalize_obs``; used only when ``cfg.target_scale`` is "obs_std"."""
        if self.scaled:
            self.target_scale[:-1].copy_(obs.std(0, unbiased=False) + 1e-3)

    def forward(self, inputs: torch.Tensor, members: torch.Tensor | None = None):
        """inputs (B, in) or (E, B, in) raw [s, a] -> mean, logvar (E, B, obs_dim + 1) of [s' - s, r].

        ``members`` restricts the forward to those members (their weights are gathered once)."""
        x = (inputs - self.input_mean) / self.input_std
        layers = self.net.layers
        if x.dim() == 2:
            x = x.expand(self.cfg.num_members if members is None else len(members), *x.shape)
        for i, layer in enumerate(layers):
            w, b = (layer.weight, layer.bias) if members is None else (layer.weight[members], layer.bias[members])
            x = torch.baddbmm(b, x, w)
            if i < len(layers) - 1:
                x = F.silu(x)
        # under bf16 autocast the matmuls ran in bf16; the log-variance bounds are applied in fp32
        mean, logvar = x.float().chunk(2, dim=-1)
        logvar = self.max_logvar - F.softplus(self.max_logvar - logvar)
        logvar = self.min_logvar + F.softplus(logvar - self.min_logvar)
        if self.scaled:
            mean, logvar = mean * self.target_scale, logvar + 2.0 * self.target_scale.log()
        return mean, logvar


#: rows per CPU thread the model's forward is padded to (a multiple of every SIMD loop's block)
ROW_BLOCK = 64


@dataclass
class ModelStep:
    """One batched model step. Shapes: next_obs (B, obs_dim), rewards/terminals (B,),
    uncertainty: estimator name -> (B,)."""

    next_obs: torch.Tensor
    rewards: torch.Tensor
    terminals: torch.Tensor
    uncertainty: dict[str, torch.Tensor]


class DynamicsModel:
    """A trained ensemble plus the env's termination function: what rollouts talk to.

    Samples come from a random elite per row; the uncertainty estimators see the members of
    ``uncertainty_scope`` ("all": every member, as OfflineRL-Kit; "elites": the elites only; see
    :mod:`ocean_bench.dynamics.uncertainty`). Rows go through the ensemble in chunks of ``chunk_size``
    (4096 measured fastest on a 2-core CPU: 128k vs 99k transitions/s at 8192), so activations stay in
    cache."""

    def __init__(self, ensemble: EnsembleDynamics, termination: TerminationFn, chunk_size: int = 4096,
                 precision: str = "fp32", uncertainty_scope: str = "all") -> None:
        self.ensemble = ensemble.eval()
        self.termination = termination
        self.chunk_size = chunk_size
        self.precision = precision
        self.uncertainty_scope = uncertainty_scope

    def _forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """mean, std (E, B, obs_dim + 1) in fp32 of the scope's members (all, or the elites); the
        matmuls in bf16 when asked.

        The rows are padded to a multiple of ``ROW_BLOCK`` per CPU thread: torch's CPU elementwise
        kernels (silu, softplus) compute a block's last elements with scalar code, an ulp apart from
        the vector code, and a thread's block ends where the row count says; with whole blocks every
        row takes the vector code, so a row's numbers do not depend on where it sits in the batch
        (a seed's rows are the same in any population)."""
        members = None if self.uncertainty_scope == "all" else self.ensemble.elites
        n = len(inputs)
        pad = -n % (ROW_BLOCK * torch.get_num_threads())
        if pad:
            inputs = torch.cat([inputs, inputs.new_zeros(pad, inputs.shape[1])])
        with torch.autocast(inputs.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            mean, logvar = self.ensemble(inputs, members)
        return mean[:, :n].float(), (0.5 * logvar[:, :n].float()).exp()

    def _estimate(self, name: str, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        """u in the model's target units (normalised ones when the ensemble scales its targets)."""
        if self.ensemble.scaled:
            mean, std = mean / self.ensemble.target_scale, std / self.ensemble.target_scale
        return estimate(name, mean, std, self.uncertainty_scope)

    def _rows_of(self, member: torch.Tensor) -> torch.Tensor:
        """Elite indices (B,) -> their index along the forward's member axis."""
        return self.ensemble.elites[member] if self.uncertainty_scope == "all" else member

    @property
    def num_elites(self) -> int:
        return len(self.ensemble.elites)

    def random_members(self, rng: SeedGenerators, n: int) -> torch.Tensor:
        """(P, n) indices into the elites, uniform; row p from seed p's generator."""
        return rng.randint(self.num_elites, n)

    @torch.no_grad()
    def uncertainty(self, obs: torch.Tensor, act: torch.Tensor, estimator: str) -> torch.Tensor:
        """(B, obs_dim), (B, act_dim) -> (B,) uncertainty under ``estimator`` and the model's scope."""
        get_estimator(estimator)
        out = []
        for s in range(0, len(obs), self.chunk_size):
            mean, std = self._forward(torch.cat([obs[s:s + self.chunk_size], act[s:s + self.chunk_size]], dim=-1))
            out.append(self._estimate(estimator, mean, std))
        return torch.cat(out)

    @torch.no_grad()
    def step(self, obs: torch.Tensor, act: torch.Tensor, member: torch.Tensor, estimators: tuple[str, ...],
             noise: torch.Tensor) -> ModelStep:
        """Sample s', r from elite ``member[b]`` for every row b, and compute the estimators.

        obs (N, obs_dim), act (N, act_dim), member (N,) long in [0, num_elites), noise (N, obs_dim + 1)
        standard normals: [s' - s, r] = mu + sigma * noise of that elite. A population's rows come
        flattened (P * rows), so they share one forward (in chunks); each row's numbers are its own."""
        for name in estimators:
            get_estimator(name)
        nxt, rew, unc = [], [], {name: [] for name in estimators}
        for s in range(0, len(obs), self.chunk_size):
            c = slice(s, s + self.chunk_size)
            o, a, m, z = obs[c], act[c], member[c], noise[c]
            mean, std = self._forward(torch.cat([o, a], dim=-1))
            rows = torch.arange(len(o), device=o.device)
            k = self._rows_of(m)
            sample = mean[k, rows] + std[k, rows] * z
            nxt.append(o + sample[:, :-1])
            rew.append(sample[:, -1])
            for name in estimators:
                unc[name].append(self._estimate(name, mean, std))
        next_obs = torch.cat(nxt)
        return ModelStep(next_obs, torch.cat(rew), self.termination(next_obs),
                         {k: torch.cat(v) for k, v in unc.items()})
