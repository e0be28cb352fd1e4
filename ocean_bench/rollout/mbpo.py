"""MBPO's k-step rollout (Janner et al. 2019) and the two ablation variants of OCEAN's Figure 3.

- ``mbpo``: a ~ pi(.|s), one random elite per row, store everything.
- ``noise``: the action OCEAN perturbs (``noise_centre``: a fresh policy sample, or the deterministic
  action) plus N(0, delta^2), or a uniform action when delta = "random"; no constraints (Figure 3a:
  "both action noise and OCEAN employ Gaussian noise with std 0.5").
- ``truncation``: MBPO with OCEAN's truncation rule only: a row whose u(s, a) > lambda * u_max
  stores nothing and its trajectory stops (Figure 3b).
"""

from __future__ import annotations

import torch

from ocean_bench.rollout.base import RolloutStrategy, StepResult


class MBPORollout(RolloutStrategy):
    name = "mbpo"

    def action(self, obs: torch.Tensor, policy, generator) -> torch.Tensor:
        sample, _ = policy(obs, generator)
        return sample

    def keep(self, u: torch.Tensor) -> torch.Tensor:
        return torch.ones_like(u, dtype=torch.bool)

    def step(self, obs, policy, model, generator) -> StepResult:
        act = self.action(obs, policy, generator)
        member = model.random_members(len(obs), generator)
        st = model.step(obs, act, member, self.estimators, generator)
        u = st.uncertainty[self.cfg.estimator]
        return StepResult(act, st.next_obs, st.rewards, st.terminals, st.uncertainty[self.penalty_estimator],
                          u_policy=u, u_stored=u, keep=self.keep(u),
                          explored=torch.zeros_like(st.terminals))


class NoiseRollout(MBPORollout):
    name = "noise"

    def action(self, obs, policy, generator):
        sample, mean = policy(obs, generator)
        return self.perturb(self.noise_centres(obs, policy, generator, 1, sample, mean)[:, 0], generator)


class TruncationRollout(MBPORollout):
    name = "truncation"
    needs_u_max = True

    def keep(self, u):
        return u <= self.cfg.lam * self.u_max
