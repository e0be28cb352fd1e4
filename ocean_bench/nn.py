"""The networks: batched ensemble layers (the dynamics model, the critics, a population's actors) and
the tanh-Gaussian actor: :class:`EnsembleTanhGaussianActor` is SAC's policy for P seeds at once,
:class:`TanhGaussianActor` the single one the behaviour snapshots (built-in datasets) are kept as."""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn


def bf16_matmuls(fn, x: torch.Tensor, enabled: bool) -> torch.Tensor:
    """``fn(x)``; when ``enabled``, with its matmuls in bfloat16 (autocast) and the result cast back
    to fp32. Disabled, exactly ``fn(x)`` (an enclosing autocast still applies)."""
    if not enabled:
        return fn(x)
    with torch.autocast(x.device.type, dtype=torch.bfloat16):
        y = fn(x)
    return y.float()


class EnsembleLinear(nn.Module):
    """E independent linear layers applied in one batched matmul.

    x: (E, B, in) -> (E, B, out). Init as ``nn.Linear`` (uniform +-1/sqrt(in)) per member.
    """

    def __init__(self, num_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, members: slice | None = None) -> torch.Tensor:
        """``members``: those members' layers alone (x holds their rows only)."""
        if members is None:
            return torch.baddbmm(self.bias, x, self.weight)
        return torch.baddbmm(self.bias[members], x, self.weight[members])


#: rows per member at which a population's batched matmuls compute each seed's slice as the seed
#: alone does (every member's slice of an fp32 output then starts on a 64-byte boundary)
SEED_ROW_BLOCK = 16


class EnsembleMLP(nn.Module):
    """E MLPs in parallel: (E, B, in) -> (E, B, out). ``activation`` between hidden layers;
    ``hidden_bf16``: the hidden layers' matmuls in bf16, the output layer in fp32.

    ``seed_members`` (the E it was built with; :func:`stack_members` keeps it) are the members of one
    seed. A population of seeds runs seed by seed when B is not a multiple of ``SEED_ROW_BLOCK``: MKL's
    batched matmul then rounds a seed's rows by where they sit (its slice of the output off a 64-byte
    boundary; at 2 threads, the split of the work too), so with B = 5 (a 5-episode evaluation) seed
    p's actions among companions differed from its actions alone in the last bits. Seed by seed, each
    seed computes exactly what it computes alone; at B a multiple of 16 (the update batches, the
    rollout batches) the one batched matmul already does."""

    def __init__(self, num_members: int, in_dim: int, out_dim: int, hidden: tuple[int, ...],
                 activation: type[nn.Module] = nn.ReLU, hidden_bf16: bool = False) -> None:
        super().__init__()
        self.seed_members = num_members
        self.hidden_bf16 = hidden_bf16
        dims = (in_dim, *hidden)
        self.hidden = nn.ModuleList(EnsembleLinear(num_members, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.out = EnsembleLinear(num_members, dims[-1], out_dim)
        self.act = activation()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k = self.seed_members
        if x.shape[0] > k and x.shape[1] % SEED_ROW_BLOCK:
            return torch.cat([self._forward(x[i:i + k], slice(i, i + k)) for i in range(0, x.shape[0], k)])
        return self._forward(x)

    def _forward(self, x: torch.Tensor, members: slice | None = None) -> torch.Tensor:
        return self.out(bf16_matmuls(lambda h: self._hidden(h, members), x, self.hidden_bf16), members)

    def _hidden(self, x: torch.Tensor, members: slice | None = None) -> torch.Tensor:
        for layer in self.hidden:
            x = self.act(layer(x, members))
        return x

    @property
    def layers(self) -> list[EnsembleLinear]:
        return [*self.hidden, self.out]


def stack_members(parts: list[nn.Module]) -> nn.Module:
    """One module whose every parameter and buffer is the concatenation, along the first (member) axis,
    of those of ``parts`` (same class and sizes): a population of P networks of k members each becomes
    one of P * k members, part p's members at p * k .. p * k + k - 1."""
    out = copy.deepcopy(parts[0])
    with torch.no_grad():
        for name, t in [*out.named_parameters(), *out.named_buffers()]:
            t.set_(torch.cat([dict([*m.named_parameters(), *m.named_buffers()])[name] for m in parts]))
    return out


def relu_mlp(in_dim: int, hidden: tuple[int, ...]) -> tuple[list[nn.Module], int]:
    """The hidden layers of a plain MLP, [Linear, ReLU] per width, and the last width (``in_dim`` when
    there are none): the trunk the actors share."""
    layers, d = [], in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    return layers, d


LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class TanhGaussianActor(nn.Module):
    """SAC's policy: an MLP trunk and a head giving the mean and log-std of a Gaussian squashed by
    tanh. ``hidden_bf16``: the trunk's matmuls in bf16, the head in fp32. ``squash_eps``: the tanh
    correction of the log-density is log(1 - tanh(u)^2 + squash_eps) (OfflineRL-Kit: 1e-6), or with
    0 the exact 2 (log 2 - u - softplus(-2u))."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], hidden_bf16: bool = False,
                 squash_eps: float = 0.0) -> None:
        super().__init__()
        self.hidden_bf16 = hidden_bf16
        self.squash_eps = squash_eps
        layers, d = relu_mlp(obs_dim, hidden)
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Linear(d, 2 * act_dim)

    def gaussian(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, obs_dim) -> mean (B, A) and clamped log-std (B, A) of the pre-tanh Gaussian."""
        mu, log_std = self.head(bf16_matmuls(self.trunk, obs, self.hidden_bf16)).chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, obs: torch.Tensor, generator: torch.Generator | None = None, deterministic: bool = False):
        """obs (B, obs_dim) -> sampled action (B, A), its log-prob (B,), deterministic action (B, A).
        ``deterministic``: only the last is computed (no random draw); the first two are None."""
        mu, log_std = self.gaussian(obs)
        if deterministic:
            return None, None, torch.tanh(mu)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        return (*squashed_sample(mu, log_std, eps, self.squash_eps), torch.tanh(mu))


def squashed_sample(mu: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor,
                    squash_eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(mu + std * eps) (..., A) and its log-density (...,): log N(pre; mu, std) minus the tanh
    correction sum log(1 - a^2 + squash_eps), or the exact 2 (log 2 - pre - softplus(-2 pre)) with 0."""
    pre = mu + log_std.exp() * eps
    action = torch.tanh(pre)
    log_prob = (-0.5 * eps.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    if squash_eps > 0:
        return action, log_prob - torch.log(1 - action.square() + squash_eps).sum(-1)
    return action, log_prob - (2 * (math.log(2) - pre - F.softplus(-2 * pre))).sum(-1)


class EnsembleTanhGaussianActor(nn.Module):
    """P tanh-Gaussian actors (one per seed of a population) as one P-member ReLU MLP whose output is
    the mean and log-std (clamped to [-5, 2]) of the pre-tanh Gaussian; the same architecture and
    squashing as :class:`TanhGaussianActor`. ``hidden_bf16``: hidden matmuls in bf16, the head fp32."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                 hidden_bf16: bool = False, squash_eps: float = 0.0) -> None:
        super().__init__()
        self.squash_eps = squash_eps
        self.net = EnsembleMLP(members, obs_dim, 2 * act_dim, hidden, nn.ReLU, hidden_bf16=hidden_bf16)

    def gaussian(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (P, B, obs_dim) -> mean, clamped log-std (P, B, A) of the pre-tanh Gaussian."""
        mu, log_std = self.net(obs).chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, obs: torch.Tensor, rng=None, deterministic: bool = False):
        """obs (P, B, obs_dim) -> sampled action (P, B, A), its log-prob (P, B), deterministic action
        (P, B, A); the noise from ``rng`` (a :class:`~ocean_bench.rng.SeedGenerators` of the P seeds).
        ``deterministic``: only the last, no random draw (the first two are None)."""
        mu, log_std = self.gaussian(obs)
        if deterministic:
            return None, None, torch.tanh(mu)
        eps = rng.randn(*mu.shape[1:], dtype=mu.dtype)
        return (*squashed_sample(mu, log_std, eps, self.squash_eps), torch.tanh(mu))
