"""Gymnasium MuJoCo environments: the env each data source is evaluated on, and termination
functions for model rollouts.

Evaluation env per data source (:func:`eval_env_spec`, the one place that decides):

- ``builtin``: the task's v5 env, the one :func:`make_env` generates the built-in data with.
- ``d4rl``: the task's v4 env. D4RL's data were made with gym's v2-era env classes; Gymnasium's v4
  envs keep their MuJoCo models (``walker2d.xml``: right foot friction 0.9, left 1.9, where
  Walker2d-v5's ``walker2d_v5.xml`` has 1.9 for both) and their reward (the alive bonus on every
  step, the terminal one included; v5 pays it only while healthy). v5 with ``xml_file`` set to
  the v2-era XML would keep v5's reward, so v4 is the closer match. Hopper v4 and v5 share
  ``hopper.xml`` (only that reward differs); halfcheetah v4 and v5 are the same MDP; d4rl uses v4
  for all three envs alike. (Gymnasium's ``walker2d.xml`` is gym's model
  rewritten without ``coordinate="global"``, which MuJoCo >= 2.3.3 no longer reads; same bodies,
  joints, geoms, frictions and actuators.)
- ``minari``: the env the dataset's ``metadata.json`` records (its ``env_spec``: id and kwargs; a
  v2/v3 id, not makeable in Gymnasium, becomes v4; arguments that change termination or the
  observation are refused), else v5 (Minari's published ``mujoco`` datasets are collected on v5).

The termination functions reproduce the ``terminated`` flag of Gymnasium's v4 and v5 envs (the
same rules in both) from the *next observation* alone (default env arguments,
``exclude_current_positions_from_observation``):

- Hopper: obs = [qpos[1:], clip(qvel, -10, 10)]; unhealthy when z = obs[0] <= 0.7,
  |angle = obs[1]| >= 0.2, or any of obs[1:] outside (-100, 100). The env checks the unclipped
  qvel against +-100; a velocity clipped to +-10 in the observation cannot be seen past 10, so the
  check is exact whenever |qvel| < 100 (always, in practice).
- Walker2d: unhealthy when z = obs[0] not in (0.8, 2.0) or angle = obs[1] not in (-1, 1).
- HalfCheetah: never terminates.
- maze2d (D4RL's point-mass maze, ``ocean_bench/maze.py``): never terminates, under either rule.
  Every data source of the maze is evaluated on ocean-bench's point-mass env (``OceanBenchPointMazeUMaze-v0``:
  D4RL's physics, goal (1, 1), sparse reward, 300 steps), in D4RL's coordinates; Minari's PointMaze data
  are mapped to them when read.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import gymnasium as gym
import torch
from gymnasium.envs.registration import parse_env_id

from ocean_bench import OceanBenchError, maze
from ocean_bench.data.tasks import get_task, is_maze

TerminationFn = Callable[[torch.Tensor], torch.Tensor]


def make_env(task_or_env: str, **kwargs) -> gym.Env:
    """The v5 env that generates built-in data, for a task name (``hopper-random-v2``) or an env
    name (``hopper``)."""
    name = task_or_env if "-" in task_or_env else f"{task_or_env}-random-v2"
    return gym.make(get_task(name).gym_id, **kwargs)


#: data sources :func:`eval_env_spec` knows (``auto`` is resolved to one of them when data load)
EVAL_SOURCES = ("builtin", "d4rl", "minari")
#: the Gymnasium version of the envs that match gym's v2-era ones, which made D4RL's data
V2_ERA_VERSION = 4
#: env arguments that change termination or the observation, which the termination functions
#: below (and the data's observation layout) assume at their defaults
FIXED_KWARGS = ("terminate_when_unhealthy", "healthy_z_range", "healthy_angle_range", "healthy_state_range",
                "exclude_current_positions_from_observation")


@dataclass(frozen=True)
class EvalEnv:
    """A Gymnasium env to evaluate policies on: ``env_id`` made with the arguments ``kwargs_json``
    (a JSON object, sorted keys); ``model_file`` is the basename of the MuJoCo XML it loads."""

    env_id: str
    kwargs_json: str
    model_file: str

    @property
    def kwargs(self) -> dict:
        return json.loads(self.kwargs_json)

    def make(self) -> gym.Env:
        return _make(self.env_id, self.kwargs_json)


def _make(env_id: str, kwargs_json: str) -> gym.Env:
    with warnings.catch_warnings():
        # gym.make says v4 "is out of date"; v4 is chosen on purpose for v2-era data (module docstring)
        warnings.filterwarnings("ignore", message=r".*is out of date", category=DeprecationWarning)
        return gym.make(env_id, **json.loads(kwargs_json))


@cache
def _model_file(env_id: str, kwargs_json: str) -> str:
    env = _make(env_id, kwargs_json)
    try:
        return os.path.basename(env.unwrapped.fullpath)
    finally:
        env.close()


def _env(env_id: str, kwargs: dict, what: str) -> EvalEnv:
    kwargs = {k: v for k, v in kwargs.items() if k != "render_mode"}
    fixed = [k for k in FIXED_KWARGS if k in kwargs]
    if fixed:
        raise OceanBenchError(f"{what}: env argument{'s' if len(fixed) > 1 else ''} {', '.join(fixed)} "
                              f"change termination or the observation; only the defaults are supported")
    kwargs_json = json.dumps(kwargs, sort_keys=True)
    try:
        return EvalEnv(env_id, kwargs_json, _model_file(env_id, kwargs_json))
    except (TypeError, ValueError, OSError, gym.error.Error) as exc:
        raise OceanBenchError(f"{what}: cannot make {env_id} with {kwargs} ({' '.join(str(exc).split())})") from None


def eval_env_spec(task: str, source: str, recorded: dict | None = None) -> EvalEnv:
    """The env that made ``source``'s data for ``task`` (rules in the module docstring).
    ``recorded``: a Minari dataset's env spec, {"id": str, "kwargs": dict} (see
    :func:`ocean_bench.data.tasks.recorded_env_spec`), None when it records none."""
    info = get_task(task)
    if is_maze(task) and source in EVAL_SOURCES:
        maze.register()
        return _env(info.gym_id, {}, f"{source} data of {task}")
    _, name, latest = parse_env_id(info.gym_id)
    if source == "builtin":
        return _env(info.gym_id, {}, f"built-in data of {task}")
    if source == "d4rl":
        return _env(f"{name}-v{V2_ERA_VERSION}", {}, f"D4RL data of {task}")
    if source == "minari":
        if recorded is None:
            return _env(info.gym_id, {}, f"Minari data of {task}")
        try:
            ns, rec_name, version = parse_env_id(recorded["id"])
        except gym.error.Error:
            ns = rec_name = version = None
        if ns is not None or rec_name != name or version not in range(2, latest + 1):
            raise OceanBenchError(f"Minari data of {task} record env {recorded['id']!r}; "
                                  f"allowed: {name}-v2 .. {name}-v{latest}")
        return _env(f"{name}-v{max(version, V2_ERA_VERSION)}", recorded.get("kwargs") or {},
                    f"Minari data of {task} (recorded env {recorded['id']})")
    raise OceanBenchError(f"unknown data source {source!r} for the evaluation env; valid: {', '.join(EVAL_SOURCES)}")


def hopper_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    """(B, 11) -> (B,) bool."""
    z, angle = next_obs[:, 0], next_obs[:, 1]
    state = next_obs[:, 1:]
    healthy = (
        ((state > -100.0) & (state < 100.0)).all(dim=1) & (z > 0.7) & (angle > -0.2) & (angle < 0.2)
    )
    return ~healthy


def walker2d_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    """(B, 17) -> (B,) bool."""
    z, angle = next_obs[:, 0], next_obs[:, 1]
    healthy = (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)
    return ~healthy


def halfcheetah_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    """(B, 17) -> (B,) bool, always False."""
    return torch.zeros(next_obs.shape[0], dtype=torch.bool, device=next_obs.device)


def maze2d_terminated(next_obs: torch.Tensor) -> torch.Tensor:
    """(B, 4) -> (B,) bool, always False: the maze never ends an episode (OfflineRL-Kit has no rule for it)."""
    return torch.zeros(next_obs.shape[0], dtype=torch.bool, device=next_obs.device)


TERMINATION_FNS: dict[str, TerminationFn] = {
    "hopper": hopper_terminated,
    "walker2d": walker2d_terminated,
    "halfcheetah": halfcheetah_terminated,
    "maze2d": maze2d_terminated,
}


def _within_100(next_obs: torch.Tensor) -> torch.Tensor:
    return ((next_obs > -100.0) & (next_obs < 100.0)).all(dim=1)


def offlinerl_kit_terminated(env: str) -> TerminationFn:
    """OfflineRL-Kit's termination functions (``utils/termination_fns.py``), which model rollouts use
    by default: the env's rules plus every dimension inside (-100, 100) for Walker2d and HalfCheetah;
    for Hopper finite values, z > 0.7, |angle| < 0.2 and obs[1:] < 100 (its check has no lower bound)."""
    def hopper(next_obs: torch.Tensor) -> torch.Tensor:
        z, angle = next_obs[:, 0], next_obs[:, 1]
        healthy = (torch.isfinite(next_obs).all(dim=1) & (next_obs[:, 1:] < 100.0).all(dim=1)
                   & (z > 0.7) & (angle.abs() < 0.2))
        return ~healthy

    def walker2d(next_obs: torch.Tensor) -> torch.Tensor:
        return walker2d_terminated(next_obs) | ~_within_100(next_obs)

    def halfcheetah(next_obs: torch.Tensor) -> torch.Tensor:
        return ~_within_100(next_obs)

    return {"hopper": hopper, "walker2d": walker2d, "halfcheetah": halfcheetah, "maze2d": maze2d_terminated}[env]


#: termination rules of model rollouts: OfflineRL-Kit's, or the Gymnasium envs' own
TERMINATION_RULES = ("offlinerl_kit", "env")


def termination_fn(env: str, rule: str = "env") -> TerminationFn:
    """The termination function of ``env`` under ``rule`` (:data:`TERMINATION_RULES`)."""
    return offlinerl_kit_terminated(env) if rule == "offlinerl_kit" else TERMINATION_FNS[env]
