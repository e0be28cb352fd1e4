"""CQL (Kumar et al. 2020), the CQL(H) variant on SAC, as OfflineRL-Kit's run_cql.py: model-free,
every batch drawn from the dataset D.

    L_Q = E_D[(Q(s, a) - y)^2] + beta * ( E_{s ~ D}[ T * log sum_a exp(Q(s, a) / T) ] - E_{(s, a) ~ D}[ Q(s, a) ] )

with y = r + gamma * (1 - done) * min_j Q'_j(s', a'), a' ~ pi(.|s') (deterministic backup: no entropy
term), and the soft maximum over actions estimated by importance sampling from R actions of each of
pi(.|s), pi(.|s') (valued at s) and U[-1, 1]^A, each Q corrected by its proposal's log-density,
T * logsumexp over the 3 proposals of each (state, repeat) pair, mean over the R repeats (OfflineRL-Kit's
code; ``cql_logsumexp`` "all": over all 3R samples, CQL's reference code). The actor and temperature
steps are SAC's (actor, alpha, critics; alpha unclamped). This is COMBO's critic loss with rho = D
(:class:`~ocean_bench.agents.combo.COMBO` at real ratio 1), so the two share one implementation.

Defaults (OfflineRL-Kit's run_cql.py, see reference/SOURCES.md): beta = 5 for every D4RL-Gym task
(``CQL_WEIGHT``), T = 1, R = 10, no Lagrange, actor and critics of [256, 256, 256] (``cql_hidden``),
actor lr 1e-4, critic lr 3e-4, alpha lr 1e-4 with target entropy -|A|, no lr schedule, batch 256.
"""

from __future__ import annotations

from ocean_bench.agents.combo import COMBO
from ocean_bench.config import AgentConfig


class CQL(COMBO):
    """CQL for a population of P seeds (``seeds``; P = 1: one run) on all-real batches of dicts
    (observations, actions, rewards, next_observations, terminals), (P, B, ...) each. ``cql_weight``: beta."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, act_dim: int, cql_weight: float, device: str = "cpu",
                 seeds: list[int] | tuple[int, ...] = (0,)) -> None:
        super().__init__(cfg, obs_dim, act_dim, cql_weight, real_ratio=1.0, device=device,
                         critic_hidden=cfg.cql_hidden, actor_hidden=cfg.cql_hidden, seeds=seeds)

    def fit_dataset(self, ds) -> dict:
        """CQL uses the dataset as it is: nothing to fit, for any seed (see :meth:`TD3BC.fit_dataset`)."""
        return {}
