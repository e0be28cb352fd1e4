"""Reader for D4RL's "-v2" MuJoCo HDF5 files, with h5py only (no d4rl, no mujoco-py).

Files are looked up in ``$D4RL_DATASET_DIR``, else ``~/.d4rl/datasets`` (d4rl's own default), under
d4rl's file names: ``hopper-medium-replay-v2`` -> ``hopper_medium_replay-v2.hdf5``,
``maze2d-umaze-v1`` -> ``maze2d-umaze-sparse-v1.hdf5``.

A maze2d file must also hold ``infos/goal``, ``infos/qpos`` and ``infos/qvel`` (N, 2) each (D4RL's
maze files all do); its ``timeouts`` mark goal switches of one continuous run, and its rewards score
the current observation against the goal (1, 1) (see :mod:`ocean_bench.maze`).

File layout (N raw steps): ``observations`` (N, obs_dim), ``actions`` (N, act_dim), ``rewards`` (N,),
``terminals`` (N,), ``timeouts`` (N,), optional ``next_observations`` (N, obs_dim) (missing in old
files), ``infos/qpos`` (N, nq), ``infos/qvel`` (N, nv) and ``metadata/*`` (collection details).

Transitions follow d4rl's ``qlearning_dataset``: for every raw step ``i < N - 1`` whose
``timeouts[i]`` is false, one transition (observations[i], actions[i], rewards[i], s', terminals[i]).
``s'`` is ``next_observations[i]`` when the file has it, else ``observations[i + 1]``. The two agree
inside an episode; they differ at a terminal step, where ``observations[i + 1]`` is already the next
episode's reset state. d4rl's value is masked by ``done`` in Q-learning, but this project also fits a
dynamics model to (s, a) -> s', so the true successor is used (as OfflineRL-Kit does).

Episode boundaries are kept: a kept transition whose next raw step is a skipped timeout step (and that
is not itself terminal) gets ``timeouts = True``, so ``Dataset.episode_returns`` splits episodes where
the file does. Episode returns therefore leave out the reward of each skipped timeout step, exactly
like the transitions the agents see.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ocean_bench import OceanBenchError
from ocean_bench.data.dataset import Dataset, action_bounds_problem
from ocean_bench.data.summary import DataSummary
from ocean_bench.data.tasks import TaskInfo, get_task, is_maze

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")
#: Per-step keys that are checked for row count when present.
OPTIONAL_KEYS = ("next_observations", "infos/qpos", "infos/qvel", "infos/goal")
#: the keys a maze2d file must have besides :data:`REQUIRED_KEYS`, each (N, 2)
MAZE_INFOS = ("infos/goal", "infos/qpos", "infos/qvel")
#: HDF5 / numpy errors that mean "this file cannot be read as it is".
_READ_ERRORS = (OSError, ValueError, KeyError, TypeError, RuntimeError)


def d4rl_dir() -> Path:
    """``$D4RL_DATASET_DIR``, else ``~/.d4rl/datasets``."""
    env = os.environ.get("D4RL_DATASET_DIR")
    return Path(env).expanduser() if env else Path.home() / ".d4rl" / "datasets"


def d4rl_filename(task: str) -> str:
    """d4rl's file name: env and kind joined by underscores, e.g. ``hopper_medium_replay-v2.hdf5``."""
    info = get_task(task)
    if is_maze(task):
        return f"{info.env}-{info.kind}-sparse-v1.hdf5"
    return f"{info.env}_{info.kind.replace('-', '_')}-v2.hdf5"


def d4rl_path(task: str) -> Path:
    return d4rl_dir() / d4rl_filename(task)


def one_line(text: object) -> str:
    """Collapse whitespace so an error message stays on one line."""
    return re.sub(r"\s+", " ", str(text)).strip()


def _bad(path: Path, problem: object) -> OceanBenchError:
    return OceanBenchError(f"{path}: {one_line(problem)}")


def qlearning_index(terminals: np.ndarray, timeouts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d4rl's ``qlearning_dataset`` selection over N raw steps: the kept raw indices (M,) (every
    ``i < N - 1`` with ``timeouts[i]`` false) and the kept transitions' timeouts (M,) (true where the
    next raw step is a skipped timeout step of the same episode)."""
    terminals = np.asarray(terminals, bool)
    timeouts = np.asarray(timeouts, bool)
    n = len(terminals)
    idx = np.arange(max(n - 1, 0))
    keep = idx[~timeouts[: len(idx)]]
    return keep, timeouts[keep + 1] & ~terminals[keep]


def _h5():
    import h5py

    return h5py


def _open(path: Path, task: str):
    if not path.exists():
        raise OceanBenchError(f"{path}: D4RL file not found; run `ocean-bench data fetch {task}`, "
                              f"or set D4RL_DATASET_DIR to the folder that holds it")
    try:
        return _h5().File(path, "r")
    except _READ_ERRORS as exc:
        raise _bad(path, f"not a readable HDF5 file (truncated or corrupt: {exc})") from None


def check_layout(f, path: Path, info: TaskInfo) -> int:
    """Check keys, kinds and shapes of an open D4RL file without reading the data; return N."""
    h5py = _h5()
    missing = [k for k in REQUIRED_KEYS if k not in f]
    if missing:
        raise _bad(path, f"missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
                         f"(a D4RL -v2 file has {', '.join(REQUIRED_KEYS)})")
    if is_maze(info.name):
        absent = [k for k in MAZE_INFOS if k not in f]
        if absent:
            raise _bad(path, f"missing key{'s' if len(absent) > 1 else ''} {', '.join(absent)} (a D4RL maze2d "
                             f"file has {', '.join(REQUIRED_KEYS + MAZE_INFOS)})")
    present = [k for k in REQUIRED_KEYS + OPTIONAL_KEYS if k in f]
    for key in present:
        if not isinstance(f[key], h5py.Dataset):
            raise _bad(path, f"{key} is an HDF5 group, expected an array")
    n = f["observations"].shape[0] if f["observations"].ndim else 0
    for key in present:
        shape = f[key].shape
        rows = shape[0] if len(shape) else 0
        if rows != n:
            raise _bad(path, f"shape mismatch: {key} has {rows} rows, observations has {n}")
    want = {"observations": (n, info.obs_dim), "next_observations": (n, info.obs_dim),
            "actions": (n, info.act_dim)}
    if is_maze(info.name):
        want.update({k: (n, 2) for k in MAZE_INFOS})
    for key, shape in want.items():
        if key in f and f[key].shape != shape:
            raise _bad(path, f"shape mismatch: {key} has shape {f[key].shape}, expected {shape} for {info.env}")
    for key in ("rewards", "terminals", "timeouts"):
        if f[key].shape not in ((n,), (n, 1)):
            raise _bad(path, f"shape mismatch: {key} has shape {f[key].shape}, expected ({n},)")
    for key in present:
        kinds = "f" if key in ("observations", "next_observations", "actions", "rewards") else "biuf"
        if f[key].dtype.kind not in kinds:
            want = "a float" if kinds == "f" else "a bool"
            raise _bad(path, f"{key} has dtype {f[key].dtype}, expected {want} array")
    if n < 2:
        raise _bad(path, f"only {n} steps; need at least 2 to form a transition")
    return n


def _flat(a: np.ndarray) -> np.ndarray:
    return a.reshape(len(a))


def _metadata(f) -> dict:
    """Scalar entries of ``metadata/*`` (policy weights and other arrays are left out)."""
    out: dict = {}
    if "metadata" not in f:
        return out
    h5py = _h5()

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and obj.size <= 1:
            value = obj[()]
            if isinstance(value, bytes):
                value = value.decode("utf-8", "replace")
            elif isinstance(value, np.ndarray):
                value = value.reshape(-1)[0].item() if value.size else None
            elif isinstance(value, np.generic):
                value = value.item()
            out[f"metadata/{name}"] = value

    f["metadata"].visititems(visit)
    return out


def _check_finite(path: Path, arrays: dict[str, np.ndarray]) -> None:
    bad_rows = np.zeros(len(next(iter(arrays.values()))), bool)
    first_key = None
    for key, arr in arrays.items():
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        if bad.any() and first_key is None:
            first_key = (key, int(np.flatnonzero(bad)[0]))
        bad_rows |= bad
    if first_key is not None:
        raise _bad(path, f"NaN/inf in {int(bad_rows.sum())} of {len(bad_rows)} rows "
                         f"(first: {first_key[0]} row {first_key[1]})")


def check_actions(path: Path, actions: np.ndarray) -> None:
    """One-line error naming ``path`` unless ``actions`` (N, act_dim) lie in the tasks' bounds."""
    problem = action_bounds_problem(actions)
    if problem:
        raise _bad(path, problem)


def read_d4rl(path: Path, task: str) -> Dataset:
    """Read one D4RL file as ``task``'s transitions (see the module docstring for the rule)."""
    info = get_task(task)
    path = Path(path)
    with _open(path, task) as f:
        try:
            n = check_layout(f, path, info)
            raw = {k: f[k][()] for k in REQUIRED_KEYS}
            has_next = "next_observations" in f
            if has_next:
                raw["next_observations"] = f["next_observations"][()]
            meta = _metadata(f)
        except OceanBenchError:
            raise
        except _READ_ERRORS as exc:
            raise _bad(path, f"unreadable data (truncated or corrupt HDF5: {exc})") from None
    _check_finite(path, {k: raw[k] for k in ("observations", "actions", "rewards", "next_observations") if k in raw})
    terminals = _flat(raw["terminals"]).astype(bool)
    timeouts = _flat(raw["timeouts"]).astype(bool)
    keep, out_timeouts = qlearning_index(terminals, timeouts)
    if not len(keep):
        raise _bad(path, f"no transitions: all {len(terminals)} steps are timeouts or the file's last step")
    check_actions(path, raw["actions"][keep])
    obs = raw["observations"].astype(np.float32)
    nxt = raw["next_observations"][keep] if has_next else raw["observations"][keep + 1]
    meta.update({"file": str(path), "raw_steps": n, "skipped_timeout_steps": int(timeouts[: n - 1].sum()),
                 "next_observations_from": "next_observations" if has_next else "observations[i+1]"})
    return Dataset(
        task=task, source="d4rl",
        observations=obs[keep],
        actions=raw["actions"][keep].astype(np.float32),
        rewards=_flat(raw["rewards"])[keep].astype(np.float32),
        next_observations=nxt.astype(np.float32),
        terminals=terminals[keep],
        timeouts=out_timeouts,
        meta=meta,
    )


def load_d4rl(task: str) -> Dataset:
    """``task``'s D4RL file from :func:`d4rl_dir`."""
    return read_d4rl(d4rl_path(task), task)


def check_d4rl_file(path: Path, task: str) -> int:
    """Open ``path`` and check its layout only (no data read); return its raw step count."""
    path = Path(path)
    with _open(path, task) as f:
        try:
            return check_layout(f, path, get_task(task))
        except OceanBenchError:
            raise
        except _READ_ERRORS as exc:
            raise _bad(path, f"unreadable data (truncated or corrupt HDF5: {exc})") from None


def summarize_d4rl(task: str, path: Path | None = None) -> DataSummary:
    """Transitions and episode returns of ``task``'s D4RL file, reading only rewards/terminals/timeouts
    and the actions (refused by the rule runs apply: :func:`~ocean_bench.data.dataset.action_bounds_problem`)."""
    from ocean_bench.data.summary import episode_returns

    info = get_task(task)
    path = Path(path) if path is not None else d4rl_path(task)
    with _open(path, task) as f:
        try:
            check_layout(f, path, info)
            rewards = _flat(f["rewards"][()]).astype(np.float64)
            terminals = _flat(f["terminals"][()]).astype(bool)
            timeouts = _flat(f["timeouts"][()]).astype(bool)
            actions = f["actions"][()]
        except OceanBenchError:
            raise
        except _READ_ERRORS as exc:
            raise _bad(path, f"unreadable data (truncated or corrupt HDF5: {exc})") from None
    keep, out_timeouts = qlearning_index(terminals, timeouts)
    if not len(keep):
        raise _bad(path, f"no transitions: all {len(terminals)} steps are timeouts or the file's last step")
    check_actions(path, actions[keep])
    return DataSummary("d4rl", str(path), len(keep), episode_returns(rewards[keep], terminals[keep], out_timeouts))
