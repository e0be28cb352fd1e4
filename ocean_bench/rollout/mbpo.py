"""MBPO's k-step rollout (Janner et al. 2019) and the two ablation variants of OCEAN's Figure 3, for
a population of P seeds (shapes (P, B, ...), see :mod:`ocean_bench.rollout.base`).

- ``mbpo``: a ~ pi(.|s), one random elite per row, store every live row.
- ``noise``: the action OCEAN perturbs (``noise_centre``: a fresh policy sample, or the deterministic
  action) plus N(0, delta^2), or a uniform action when delta = "random"; no constraints (Figure 3a:
  "both action noise and OCEAN employ Gaussian noise with std 0.5").
- ``truncation``: MBPO with OCEAN's truncation rule only: a row whose u(s, a) > lambda * u_max
  stores nothing and its trajectory stops (Figure 3b).
"""

from __future__ import annotations

import torch

from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout.base import RolloutStrategy, StepResult


class MBPORollout(RolloutStrategy):
    name = "mbpo"

    def action(self, obs: torch.Tensor, policy, rng: SeedGenerators) -> torch.Tensor:
        """obs (P, B, obs_dim) -> (P, B, A) the action each row takes."""
        sample, _ = policy(obs, rng)
        return sample

    def keep(self, u: torch.Tensor) -> torch.Tensor:
        """(P, B) u of the taken action -> (P, B) bool, the rows stored."""
        return torch.ones_like(u, dtype=torch.bool)

    def step(self, obs, alive, policy, model, rng) -> StepResult:
        act = self.action(obs, policy, rng)
        member = model.random_members(rng, obs.shape[1])
        st = self.model_step(model, obs, act, member, rng)
        u = st.uncertainty[self.cfg.estimator]
        return StepResult(act, st.next_obs, st.rewards, st.terminals, st.uncertainty[self.penalty_estimator],
                          u_policy=u, u_stored=u, keep=self.keep(u),
                          explored=torch.zeros_like(st.terminals))


class NoiseRollout(MBPORollout):
    name = "noise"

    def action(self, obs, policy, rng):
        sample, mean = policy(obs, rng)
        return self.perturb(self.noise_centres(obs, policy, rng, 1, sample, mean)[:, :, 0], rng)


class TruncationRollout(MBPORollout):
    name = "truncation"
    needs_u_max = True

    def keep(self, u):
        return u <= self.truncation_bound(u)
