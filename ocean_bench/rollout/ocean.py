"""OCEAN's rollout step (Algorithm 1 of the paper), batched.

For the B live states s_j of a rollout step, with n exploration actions each:

1. a_j ~ pi(.|s_j); a^e_ij = clip(c_ij + eps_i, -1, 1), eps_i ~ N(0, delta^2) (Eq. 4). The centre
   c_ij (``noise_centre``) is by default a fresh sample of pi(.|s_j) per exploration action: the
   paper's exploration policy pi^e is "obtained by adding Gaussian noise ... to the original
   policy pi", which "is also modeled using a Gaussian distribution" whose variance "is
   significantly smaller than that of the added Gaussian noise" -- a comparison that only matters
   if pi's own sampling is part of a^e. ``noise_centre = "mean"``: c_ij = the deterministic action.
   With delta = "random", a^e_ij ~ U[-1, 1].
2. One random elite per state serves its policy row and its n exploration rows; all B * (n + 1)
   rows go through one ensemble forward. U = u(s, a) under ``cfg.estimator``.
3. Truncation: U(s_j, a_j) > lambda * u_max -> the trajectory stops, nothing is stored.
4. State evaluation: s_j is explorable when mean_i U(s_j, a^e_ij) <= u_T; u_T = "mean" uses the mean
   of that statistic over the B states of this step (the paper's "average uncertainty of a batch").
5. Exploration range: an explorable state stores the exploration transition with the min / median
   (lower median for even n) / a uniformly random U; the others store the policy transition.
6. The trajectory continues from the stored transition's next state.
"""

from __future__ import annotations

import torch

from ocean_bench.rollout.base import RolloutStrategy, StepResult


class OceanRollout(RolloutStrategy):
    name = "ocean"
    needs_u_max = True

    def select(self, u_explore: torch.Tensor, generator) -> torch.Tensor:
        """(B, n) uncertainties of the exploration rows -> (B,) index of the one to store."""
        if self.cfg.selection == "min":
            return u_explore.argmin(dim=1)
        if self.cfg.selection == "median":
            return u_explore.median(dim=1).indices
        return torch.randint(u_explore.shape[1], (u_explore.shape[0],), generator=generator,
                             device=u_explore.device)

    def threshold(self, state_u: torch.Tensor) -> torch.Tensor | float:
        return state_u.mean() if self.cfg.u_T == "mean" else float(self.cfg.u_T)

    def step(self, obs, policy, model, generator) -> StepResult:
        B, n = len(obs), self.cfg.n
        a_pi, a_mean = policy(obs, generator)
        a_explore = self.perturb(self.noise_centres(obs, policy, generator, n, a_pi, a_mean), generator)
        actions = torch.cat([a_pi.unsqueeze(1), a_explore], dim=1)            # (B, n+1, A)
        member = model.random_members(B, generator).repeat_interleave(n + 1)  # same model per state
        obs_rep = obs.repeat_interleave(n + 1, dim=0)
        st = model.step(obs_rep, actions.flatten(0, 1), member, self.estimators, generator)
        u = st.uncertainty[self.cfg.estimator].view(B, n + 1)

        keep = u[:, 0] <= self.cfg.lam * self.u_max                            # truncation
        state_u = u[:, 1:].mean(dim=1)
        explored = state_u <= self.threshold(state_u)                          # state evaluation
        choice = torch.where(explored, 1 + self.select(u[:, 1:], generator), 0)  # exploration range
        rows = torch.arange(B, device=obs.device)
        flat = rows * (n + 1) + choice

        def pick(x: torch.Tensor) -> torch.Tensor:
            return x[flat]

        return StepResult(actions[rows, choice], pick(st.next_obs), pick(st.rewards), pick(st.terminals),
                          pick(st.uncertainty[self.penalty_estimator]), u_policy=u[:, 0],
                          u_stored=u[rows, choice], keep=keep, explored=explored)
