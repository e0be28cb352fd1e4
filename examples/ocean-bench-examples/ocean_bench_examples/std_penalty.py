"""``mopo_std``: MOPO whose reward penalty is the ensemble std (the norm of the std of the ensemble's
Gaussian mixture, ``ocean_bench.dynamics.uncertainty.ensemble_std``) instead of the max aleatoric
std: r~ = r - coef * u_std(s, a). Everything else is MOPO's (``like = "mopo"``: its loop defaults,
dynamics model and per-task rollout length)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ocean_bench.agents.mopo import MOPO


@dataclass(frozen=True)
class StdPenaltyParams:
    #: the penalty coefficient; None: MOPO's per-task coefficient (OfflineRL-Kit's table)
    coef: float | None = field(default=None, metadata={"range": ">= 0"})


class StdPenaltyMOPO(MOPO):
    like = "mopo"
    Params = StdPenaltyParams
    penalty_estimator = "ensemble_std"

    def __init__(self, cfg, obs_dim: int, act_dim: int, settings: dict, params: StdPenaltyParams,
                 device: str = "cpu", seeds=(0,)) -> None:
        coef = settings["penalty_coef"] if params.coef is None else params.coef
        super().__init__(cfg, obs_dim, act_dim, coef, device, seeds=seeds)
