"""Task names (D4RL's), their environments, reference scores and per-task settings.

Reference numbers are read from package data (see ``ocean_bench/reference/SOURCES.md``).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import cache
from importlib import resources

from ocean_bench import OceanBenchError

ENVS = ("halfcheetah", "hopper", "walker2d")
#: where a task's data can come from (``auto``: D4RL if present, else Minari, else built-in)
SOURCES = ("builtin", "d4rl", "minari", "auto")
DATASET_KINDS = ("random", "medium", "medium-replay", "medium-expert", "expert")
#: Kinds the built-in generator produces. random needs nothing; the others need the env's shipped
#: behaviour snapshots (``ocean_bench/behaviour/<env>/``, see :func:`ocean_bench.data.builtin.builtin_missing`).
BUILTIN_KINDS = DATASET_KINDS


@dataclass(frozen=True)
class TaskInfo:
    """One D4RL task: ``<env>-<kind>-v2``."""

    name: str
    env: str
    kind: str
    gym_id: str
    obs_dim: int
    act_dim: int
    ref_min: float
    ref_max: float

    def normalize(self, ret):
        """D4RL-normalized score, x100. Works on floats and arrays."""
        return 100.0 * (ret - self.ref_min) / (self.ref_max - self.ref_min)


def _read_csv(name: str) -> list[dict[str, str]]:
    text = resources.files("ocean_bench.reference").joinpath(name).read_text()
    return list(csv.DictReader(text.splitlines()))


@cache
def _env_table() -> dict[str, dict[str, str]]:
    return {row["env"]: row for row in _read_csv("d4rl_reference.csv")}


@cache
def _hparam_table() -> dict[str, dict[str, str]]:
    return {row["task"]: row for row in _read_csv("offlinerl_kit_hparams.csv")}


def all_task_names() -> list[str]:
    return [f"{env}-{kind}-v2" for env in ENVS for kind in DATASET_KINDS]


def get_task(name: str) -> TaskInfo:
    """Parse a D4RL task name such as ``hopper-medium-replay-v2``."""
    valid = all_task_names()
    if name not in valid:
        raise OceanBenchError(f"unknown task {name!r}; valid tasks: {', '.join(valid)}")
    env, rest = name.split("-", 1)
    kind = rest[: -len("-v2")]
    row = _env_table()[env]
    return TaskInfo(
        name=name,
        env=env,
        kind=kind,
        gym_id=row["gymnasium_env_id"],
        obs_dim=int(row["obs_dim"]),
        act_dim=int(row["act_dim"]),
        ref_min=float(row["d4rl_ref_min_score"]),
        ref_max=float(row["d4rl_ref_max_score"]),
    )


@dataclass(frozen=True)
class TaskHparams:
    """OfflineRL-Kit's per-task settings. Tasks OfflineRL-Kit does not list fall back to the
    medium task of the same env (e.g. ``hopper-random-v2`` uses ``hopper-medium-v2``'s)."""

    mopo_rollout_length: int
    mopo_penalty_coef: float
    combo_rollout_length: int
    combo_cql_weight: float
    rambo_rollout_length: int
    rambo_adv_weight: float
    source_task: str


def task_hparams(name: str) -> TaskHparams:
    task = get_task(name)
    table = _hparam_table()
    key = name if name in table else f"{task.env}-medium-v2"
    row = table[key]
    return TaskHparams(
        mopo_rollout_length=int(row["mopo_rollout_length"]),
        mopo_penalty_coef=float(row["mopo_penalty_coef"]),
        combo_rollout_length=int(row["combo_rollout_length"]),
        combo_cql_weight=float(row["combo_cql_weight"]),
        rambo_rollout_length=int(row["rambo_rollout_length"]),
        rambo_adv_weight=float(row["rambo_adv_weight"]),
        source_task=key,
    )

