"""Batched ensemble layers shared by the dynamics model and the twin critics."""

from __future__ import annotations

import math

import torch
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

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleMLP(nn.Module):
    """E MLPs in parallel: (E, B, in) -> (E, B, out). ``activation`` between hidden layers;
    ``hidden_bf16``: the hidden layers' matmuls in bf16, the output layer in fp32."""

    def __init__(self, num_members: int, in_dim: int, out_dim: int, hidden: tuple[int, ...],
                 activation: type[nn.Module] = nn.ReLU, hidden_bf16: bool = False) -> None:
        super().__init__()
        self.hidden_bf16 = hidden_bf16
        dims = (in_dim, *hidden)
        self.hidden = nn.ModuleList(EnsembleLinear(num_members, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.out = EnsembleLinear(num_members, dims[-1], out_dim)
        self.act = activation()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(bf16_matmuls(self._hidden, x, self.hidden_bf16))

    def _hidden(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.hidden:
            x = self.act(layer(x))
        return x

    @property
    def layers(self) -> list[EnsembleLinear]:
        return [*self.hidden, self.out]
