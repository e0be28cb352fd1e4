"""OCEAN's rollout step (Algorithm 1 of the paper), batched over a population of P seeds.

For the B states s_j of each seed at a rollout step (those whose trajectory goes on are "live"),
with n exploration actions each (every draw from the seed's own generator):

1. a_j ~ pi(.|s_j); a^e_ij = clip(c_ij + eps_i, -1, 1), eps_i ~ N(0, delta^2) (Eq. 4). The centre
   c_ij (``noise_centre``) is by default a fresh sample of pi(.|s_j) per exploration action: the
   paper's exploration policy pi^e is "obtained by adding Gaussian noise ... to the original
   policy pi", which "is also modeled using a Gaussian distribution" whose variance "is
   significantly smaller than that of the added Gaussian noise" -- a comparison that only matters
   if pi's own sampling is part of a^e. ``noise_centre = "mean"``: c_ij = the deterministic action.
   With delta = "random", a^e_ij ~ U[-1, 1].
2. One random elite per state serves its policy row and its n exploration rows; all P * B * (n + 1)
   rows go through one (chunked) ensemble forward. U = u(s, a) under ``cfg.estimator``.
3. Truncation: U(s_j, a_j) > lambda * u_max -> the trajectory stops, nothing is stored.
4. State evaluation: s_j is explorable when mean_i U(s_j, a^e_ij) <= u_T; u_T = "mean" uses the mean
   of that statistic over the seed's live states of this step (the paper's "average uncertainty of a
   batch").
5. Exploration range: an explorable state stores the exploration transition with the min / median
   (lower median for even n) / a uniformly random U; the others store the policy transition.
6. The trajectory continues from the stored transition's next state.
"""

from __future__ import annotations

import torch

from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout.base import RolloutStrategy, StepResult


class OceanRollout(RolloutStrategy):
    name = "ocean"
    needs_u_max = True

    @classmethod
    def rows_per_state(cls, cfg) -> int:
        """The policy action and n exploration actions: n + 1 model rows per state."""
        return cfg.n + 1

    def select(self, u_explore: torch.Tensor, rng: SeedGenerators) -> torch.Tensor:
        """(P, B, n) uncertainties of the exploration rows -> (P, B) index of the one to store."""
        if self.cfg.selection == "min":
            return u_explore.argmin(dim=-1)
        if self.cfg.selection == "median":
            return u_explore.median(dim=-1).indices
        return rng.randint(u_explore.shape[-1], u_explore.shape[1])

    def threshold(self, state_u: torch.Tensor, alive: torch.Tensor) -> torch.Tensor | float:
        """u_T, broadcastable to state_u (P, B): a number, or "mean": each seed's mean of ``state_u`` over
        its live rows (``alive`` (P, B)); summed in float64 so the result does not depend on the order."""
        if self.cfg.u_T != "mean":
            return float(self.cfg.u_T)
        total = torch.where(alive, state_u, 0.0).double().sum(dim=1)
        return (total / alive.sum(dim=1).clamp_min(1)).to(state_u.dtype).unsqueeze(1)

    def step(self, obs, alive, policy, model, rng) -> StepResult:
        P, B, _ = obs.shape
        n = self.cfg.n
        a_pi, a_mean = policy(obs, rng)
        a_explore = self.perturb(self.noise_centres(obs, policy, rng, n, a_pi, a_mean), rng)   # (P, B, n, A)
        actions = torch.cat([a_pi.unsqueeze(2), a_explore], dim=2)                           # (P, B, n+1, A)
        member = model.random_members(rng, B).repeat_interleave(n + 1, dim=1)  # same model per state
        st = self.model_step(model, obs.repeat_interleave(n + 1, dim=1), actions.flatten(1, 2), member, rng)
        u = st.uncertainty[self.cfg.estimator].view(P, B, n + 1)

        keep = u[..., 0] <= self.truncation_bound(u[..., 0])                                  # truncation
        state_u = u[..., 1:].mean(dim=-1)
        explored = state_u <= self.threshold(state_u, alive)                                  # state evaluation
        choice = torch.where(explored, 1 + self.select(u[..., 1:], rng), 0)                   # exploration range
        p_idx = torch.arange(P, device=obs.device).unsqueeze(1)
        b_idx = torch.arange(B, device=obs.device).unsqueeze(0)

        def pick(x: torch.Tensor) -> torch.Tensor:
            """(P, B * (n + 1), ...) -> (P, B, ...) the chosen row of each state."""
            return x.view(P, B, n + 1, *x.shape[2:])[p_idx, b_idx, choice]

        return StepResult(actions[p_idx, b_idx, choice], pick(st.next_obs), pick(st.rewards), pick(st.terminals),
                          pick(st.uncertainty[self.penalty_estimator]), u_policy=u[..., 0],
                          u_stored=u[p_idx, b_idx, choice], keep=keep, explored=explored)
