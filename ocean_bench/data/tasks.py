"""Task names, their environments, reference scores and per-task settings.

A task is a D4RL name (``hopper-medium-replay-v2``) or a Minari dataset id (``mujoco/hopper/simple-v0``:
any id with a ``/``). A Minari id is a task when it is one of the ``mujoco`` namespace's published
hopper, halfcheetah and walker2d datasets (:data:`MINARI_PUBLISHED`), or a local dataset under
:func:`minari_root` whose ``metadata.json`` records one of those envs (without a readable env spec:
whose id names one, e.g. ``mujoco/hopper/<name>-v0``). Its data come from Minari only.

Reference numbers are read from package data (see ``ocean_bench/reference/SOURCES.md``).
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from dataclasses import dataclass, replace
from functools import cache
from importlib import resources
from pathlib import Path

from ocean_bench import OceanBenchError, inside

ENVS = ("halfcheetah", "hopper", "walker2d")
#: where a task's data can come from (``auto``: D4RL if present, else Minari, else built-in)
SOURCES = ("builtin", "d4rl", "minari", "auto")
DATASET_KINDS = ("random", "medium", "medium-replay", "medium-expert", "expert")
#: Kinds the built-in generator produces. random needs nothing; the others need the env's shipped
#: behaviour snapshots (``ocean_bench/behaviour/<env>/``, see :func:`ocean_bench.data.builtin.builtin_missing`).
BUILTIN_KINDS = DATASET_KINDS
#: the Minari datasets Farama publishes for the three envs (``mujoco/<env>/<kind>-v0``, Gymnasium v5)
MINARI_KINDS = ("simple", "medium", "expert")
MINARI_PUBLISHED = tuple(f"mujoco/{env}/{kind}-v0" for env in ENVS for kind in MINARI_KINDS)
#: Minari's dataset id rule (``namespace/name-vN``; the namespace may have several parts, each of word
#: characters and ``-``, as Minari's namespaces; the name starts with a word character): no part is
#: ``.`` or ``..``, so an id names a folder under the Minari root
MINARI_ID = re.compile(r"^[\w-]+(?:/[\w-]+)*/\w[\w:.-]*-v\d+$")
#: D4RL's task names (``<env>-<kind>-v2``: word characters joined by ``-``, a version)
D4RL_NAME = re.compile(r"^\w+(?:-\w+)*-v\d+$")
#: Gymnasium env names (``Hopper`` of ``Hopper-v5``) -> ocean-bench env
GYM_NAMES = {"HalfCheetah": "halfcheetah", "Hopper": "hopper", "Walker2d": "walker2d"}
#: what a score is normalized against: D4RL's constants, or a Minari dataset's own ``ref_min_score``
#: and ``ref_max_score``
REFERENCES = ("d4rl", "minari", "ocean_bench")
#: D4RL's maze2d task (its own env, ``ocean_bench/maze.py``): task name -> (env, kind, Gymnasium id of
#: ocean-bench's point-mass env, obs_dim, act_dim, D4RL's REF_MIN, REF_MAX from d4rl/infos.py)
MAZE_TASKS = {"maze2d-umaze-v1": ("maze2d", "umaze", "OceanBenchPointMazeUMaze-v0", 4, 2, 23.85, 161.86)}
#: reference scores of the maze's built-in data, measured on ocean-bench's env (``maze.reference_returns``,
#: 1000 episodes of 300 steps, seeds 0-999): a uniform random policy (min) and the noise-free waypoint
#: controller to the goal, planned afresh every episode (max)
BUILTIN_MAZE_REFERENCE = {"maze2d-umaze-v1": {"reference": "ocean_bench", "min": 29.29, "max": 221.66}}
#: the Minari dataset of each maze task (Gymnasium-Robotics' PointMaze, dict observations)
MAZE_MINARI = {"maze2d-umaze-v1": "D4RL/pointmaze/umaze-v2"}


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
    #: which reference ``ref_min``/``ref_max`` are (:data:`REFERENCES`)
    reference: str = "d4rl"

    def normalize(self, ret):
        """Normalized score, x100: 100 (ret - ref_min) / (ref_max - ref_min). Works on floats and arrays."""
        return 100.0 * (ret - self.ref_min) / (self.ref_max - self.ref_min)

    def scored_with(self, ref: dict | None) -> TaskInfo:
        """This task normalized against ``ref`` ({"reference", "min", "max"}, see
        :func:`score_reference`); None: as it is (D4RL's constants)."""
        if ref is None:
            return self
        return replace(self, ref_min=float(ref["min"]), ref_max=float(ref["max"]), reference=ref["reference"])


def _read_csv(name: str) -> list[dict[str, str]]:
    text = resources.files("ocean_bench.reference").joinpath(name).read_text()
    return list(csv.DictReader(text.splitlines()))


@cache
def _env_table() -> dict[str, dict[str, str]]:
    return {row["env"]: row for row in _read_csv("d4rl_reference.csv")}


@cache
def _hparam_table() -> dict[str, dict[str, str]]:
    """OfflineRL-Kit's rows, then the rows ocean-bench chose for tasks it does not list (the maze)."""
    rows = _read_csv("offlinerl_kit_hparams.csv") + _read_csv("ocean_bench_hparams.csv")
    return {row["task"]: row for row in rows}


def all_task_names() -> list[str]:
    return [f"{env}-{kind}-v2" for env in ENVS for kind in DATASET_KINDS] + list(MAZE_TASKS)


def maze_task_of(dataset_id: str) -> str | None:
    """The maze task whose Minari dataset is ``dataset_id`` (``D4RL/pointmaze/umaze-v2`` ->
    ``maze2d-umaze-v1``), or None."""
    return next((task for task, did in MAZE_MINARI.items() if did == dataset_id), None)


def is_maze(name: str) -> bool:
    """Whether ``name`` is one of the maze2d tasks (:data:`MAZE_TASKS`)."""
    return name in MAZE_TASKS


def minari_root() -> Path:
    """``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets`` (Minari's own rule)."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env).expanduser() if env else Path.home() / ".minari" / "datasets"


def check_task_id(name: str) -> str:
    """``name`` when it is written as a Minari dataset id (:data:`MINARI_ID`) or a D4RL name
    (:data:`D4RL_NAME`), else :class:`OceanBenchError`; checked before any path is built from it."""
    if is_minari_id(name) and not MINARI_ID.match(name):
        raise OceanBenchError(f"task {name!r} is malformed: not a Minari dataset id (namespace/name-vN, e.g. "
                              f"{MINARI_PUBLISHED[0]}; no part may be '.' or '..')")
    if not is_minari_id(name) and not D4RL_NAME.match(name):
        raise OceanBenchError(f"task {name!r} is malformed: not a D4RL name (<env>-<kind>-v2, e.g. hopper-medium-v2) "
                              f"or a Minari dataset id (namespace/name-vN, e.g. {MINARI_PUBLISHED[0]})")
    return name


def is_minari_id(name: str) -> bool:
    """Whether ``name`` is written as a Minari dataset id (has a ``/``) rather than a D4RL name."""
    return "/" in name


def _task_info(name: str, env: str, kind: str) -> TaskInfo:
    row = _env_table()[env]
    return TaskInfo(name=name, env=env, kind=kind, gym_id=row["gymnasium_env_id"], obs_dim=int(row["obs_dim"]),
                    act_dim=int(row["act_dim"]), ref_min=float(row["d4rl_ref_min_score"]),
                    ref_max=float(row["d4rl_ref_max_score"]))


def get_task(name: str) -> TaskInfo:
    """Parse a D4RL task name such as ``hopper-medium-replay-v2``, or a Minari id (module docstring)."""
    check_task_id(name)
    if is_minari_id(name):
        return _minari_task(name)
    if name in MAZE_TASKS:
        env, kind, gym_id, obs_dim, act_dim, lo, hi = MAZE_TASKS[name]
        return TaskInfo(name=name, env=env, kind=kind, gym_id=gym_id, obs_dim=obs_dim, act_dim=act_dim,
                        ref_min=lo, ref_max=hi)
    valid = all_task_names()
    if name not in valid:
        raise OceanBenchError(f"unknown task {name!r}; valid tasks: {', '.join(valid)}, or a Minari dataset id "
                              f"such as {MINARI_PUBLISHED[0]}")
    env, rest = name.split("-", 1)
    return _task_info(name, env, rest[: -len("-v2")])


def read_minari_metadata(data_dir: Path) -> dict:
    """``<data_dir>/metadata.json`` of a Minari dataset as a dict; one-line error when unreadable."""
    path = Path(data_dir) / "metadata.json"
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise OceanBenchError(f"{path}: missing (every Minari dataset has data/metadata.json)") from None
    except (OSError, ValueError) as exc:
        raise OceanBenchError(f"{path}: unreadable JSON ({' '.join(str(exc).split())})") from None
    if not isinstance(meta, dict):
        raise OceanBenchError(f"{path}: is not a JSON object")
    for key in ("total_episodes", "total_steps"):  # counts a reader sizes arrays by
        value = meta.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise OceanBenchError(f"{path}: {key} is {value!r}; it must be a whole number >= 1")
    return meta


def recorded_env_spec(meta: dict) -> dict | None:
    """{"id": str, "kwargs": dict} of the env ``metadata.json`` records (its ``env_spec``: a JSON
    string, as Minari writes it, or an object); None when absent or unreadable."""
    spec = meta.get("env_spec")
    if isinstance(spec, str):
        try:
            spec = json.loads(spec)
        except ValueError:
            return None
    if not isinstance(spec, dict) or not isinstance(spec.get("id"), str):
        return None
    kwargs = spec.get("kwargs")
    return {"id": spec["id"], "kwargs": kwargs if isinstance(kwargs, dict) else {}}


def _supported() -> str:
    return ", ".join(f"{env} ({g}-v*)" for g, env in sorted(GYM_NAMES.items(), key=lambda kv: kv[1]))


def _minari_task(dataset_id: str) -> TaskInfo:
    if not MINARI_ID.match(dataset_id):
        raise OceanBenchError(f"unknown task {dataset_id!r}: not a Minari dataset id (namespace/name-vN, e.g. "
                              f"{MINARI_PUBLISHED[0]})")
    parts = dataset_id.split("/")
    named = [p for p in parts[:-1] if p in ENVS]
    kind = parts[-1].rsplit("-v", 1)[0]
    data_dir = inside(minari_root(), dataset_id, "data")
    if (data_dir / "metadata.json").exists():
        meta = read_minari_metadata(data_dir)
        spec = recorded_env_spec(meta)
        if spec is not None:
            gym_name = re.sub(r"-v\d+$", "", spec["id"]).rsplit("/", 1)[-1].split(":")[-1]
            env = GYM_NAMES.get(gym_name)
            if env is None and (task := maze_task_of(dataset_id)) is not None:
                raise OceanBenchError(f"Minari dataset {dataset_id} is the data of task {task}: name the task, as "
                                      f"--task {task} --source minari (or task = \"{task}\", source = \"minari\")")
            if env is None:
                raise OceanBenchError(f"Minari dataset {dataset_id}: env {spec['id']} is not supported; supported "
                                      f"envs: {_supported()}")
            if named and named[0] != env:
                raise OceanBenchError(f"Minari dataset {dataset_id}: its id names {named[0]} but its metadata.json "
                                      f"records env {spec['id']}")
            return _task_info(dataset_id, env, kind)
        if named:
            return _task_info(dataset_id, named[0], kind)
        raise OceanBenchError(f"Minari dataset {dataset_id}: metadata.json records no readable env_spec and the id "
                              f"names no env; supported envs: {_supported()}")
    if dataset_id in MINARI_PUBLISHED:
        return _task_info(dataset_id, parts[1], kind)
    if data_dir.is_dir():  # the folder is there: say what it lacks
        raise OceanBenchError(f"Minari dataset {dataset_id}: {data_dir} holds no metadata.json (every Minari dataset "
                              "has data/metadata.json and data/main_data.hdf5)")
    if len(parts) == 3 and parts[0] == "mujoco" and parts[1] not in ENVS:
        raise OceanBenchError(f"Minari dataset {dataset_id}: env {parts[1]} is not supported; supported envs: "
                              f"{_supported()}")
    raise OceanBenchError(f"unknown Minari dataset id {dataset_id!r}: not under {minari_root()} and not one of "
                          f"the published {', '.join(MINARI_PUBLISHED)}")


def score_reference(meta: dict, where: str) -> dict | None:
    """A Minari dataset's own reference scores: {"reference": "minari", "min", "max"} from its
    ``metadata.json`` (``meta``) ``ref_min_score`` and ``ref_max_score``; None when it has neither (D4RL's
    constants apply). One-line error naming ``where`` when only one is there, one is not a finite
    number, or max <= min."""
    have = [k for k in ("ref_min_score", "ref_max_score") if meta.get(k) is not None]
    if not have:
        return None
    if len(have) == 1:
        other = "ref_max_score" if have[0] == "ref_min_score" else "ref_min_score"
        raise OceanBenchError(f"{where}: has {have[0]} but no {other}; give both or neither (then D4RL's "
                              f"constants are used)")
    lo, hi = meta["ref_min_score"], meta["ref_max_score"]
    for key, v in (("ref_min_score", lo), ("ref_max_score", hi)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise OceanBenchError(f"{where}: {key} must be a finite number, got {v!r}")
    if hi <= lo:
        raise OceanBenchError(f"{where}: ref_max_score ({hi}) must be > ref_min_score ({lo})")
    return {"reference": "minari", "min": float(lo), "max": float(hi)}


@dataclass(frozen=True)
class TaskHparams:
    """OfflineRL-Kit's per-task settings (for the maze, which it does not list, ocean-bench's own row of
    ``ocean_bench_hparams.csv``, see docs/differences.md). Other tasks it does not list (Minari ids included) fall
    back to the medium task of the same env (e.g. ``hopper-random-v2`` and ``mujoco/hopper/simple-v0``
    use ``hopper-medium-v2``'s); ``source_task`` names the row used."""

    mopo_rollout_length: int
    mopo_penalty_coef: float
    combo_rollout_length: int
    combo_cql_weight: float
    rambo_rollout_length: int
    rambo_adv_weight: float
    source_task: str


def _exported_from(name: str) -> str | None:
    """The task a local Minari dataset was written from by ``ocean-bench data export`` (its metadata's
    ``ocean_bench.task``), or None."""
    if not is_minari_id(name) or not MINARI_ID.match(name):
        return None
    data_dir = inside(minari_root(), name, "data")
    if not (data_dir / "metadata.json").exists():
        return None
    origin = read_minari_metadata(data_dir).get("ocean_bench")
    return origin.get("task") if isinstance(origin, dict) and isinstance(origin.get("task"), str) else None


def task_hparams(name: str) -> TaskHparams:
    """The row of ``name``, else of the task a ``data export`` was made from, else of the env's medium task."""
    task = get_task(name)
    table = _hparam_table()
    key = next((k for k in (name, _exported_from(name)) if k in table), f"{task.env}-medium-v2")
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

