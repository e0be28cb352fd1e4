"""``cautious``: MBPO's k-step rollout (a ~ pi(.|s), one random elite per row) that stores a row only
where its u(s, a) is at most the ``quantile`` of u over the seed's live rows of that step (by
default the median); a row above it stores nothing and its trajectory stops. Shapes (P, B, ...) as
in :mod:`ocean_bench.rollout.base`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch

from ocean_bench.rollout.base import StepResult
from ocean_bench.rollout.mbpo import MBPORollout


@dataclass(frozen=True)
class CautiousParams:
    #: q of the per-step threshold: a row is stored where u <= the q-quantile of the live rows' u
    quantile: float = field(default=0.5, metadata={"range": "(0, 1]"})


class CautiousRollout(MBPORollout):
    name = "cautious"
    Params = CautiousParams

    def step(self, obs, alive, policy, model, rng) -> StepResult:
        r = super().step(obs, alive, policy, model, rng)
        live_u = torch.where(alive, r.u_policy.float(), float("nan"))                     # (P, B)
        bound = live_u.nanquantile(self.params.quantile, dim=1, keepdim=True)             # (P, 1)
        return dataclasses.replace(r, keep=r.u_policy <= bound)
