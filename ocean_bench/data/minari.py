"""Reader for local Minari datasets, from Minari's on-disk HDF5 layout with h5py (no minari import,
no network).

Root: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets`` (Minari's own rule). A dataset id
``mujoco/hopper/medium-v0`` lives in ``<root>/mujoco/hopper/medium-v0/data/`` with

* ``metadata.json``: ``total_episodes``, ``total_steps``, ``data_format`` ("hdf5"), spaces, and
  ``env_spec`` (Gymnasium's ``EnvSpec.to_json()`` of the env that made the data; its ``id`` and
  ``kwargs`` pick the evaluation env, see :func:`ocean_bench.envs.eval_env_spec`);
* ``main_data.hdf5``: one group ``episode_<k>`` per episode (k = 0, 1, ...) holding ``observations``
  (T+1, obs_dim) (first reset state to last successor), ``actions`` (T, act_dim), ``rewards`` (T,),
  ``terminations`` (T,), ``truncations`` (T,) and ``infos``.

A Minari id is a task of its own (``mujoco/hopper/simple-v0``, see :mod:`ocean_bench.data.tasks`);
D4RL task names map to Minari ids as ``<env>-<kind>-v2`` -> ``mujoco/<env>/<kind>-v0``, e.g.
``hopper-medium-replay-v2`` -> ``mujoco/hopper/medium-replay-v0``. Minari's published ``mujoco``
namespace holds ``medium``, ``expert`` and ``simple`` datasets collected on Gymnasium v5 envs with its
own policies (not D4RL's data); the other kinds are found only if someone made them locally under
those ids (e.g. converted from D4RL).

Scores: a dataset whose metadata has ``ref_min_score`` and ``ref_max_score`` is normalized against them
(``Dataset.meta["score_reference"]``, see :func:`ocean_bench.data.tasks.score_reference`), else against
D4RL's constants of the env.

Transitions: every step of every episode, s' = observations[t + 1] (Minari stores the true successor,
so unlike D4RL no step is dropped). ``terminals = terminations``; ``timeouts`` is ``truncations`` (and
not terminated), and is also set on the last step of an episode that ends with neither flag, so that
episode boundaries stay known in the flat :class:`~ocean_bench.data.dataset.Dataset` (except the very
last step of a ``data export`` whose metadata says ``ocean_bench.final_step_unflagged``: the source data
ended there inside an episode, and the export keeps them exactly).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from pathlib import Path

import numpy as np

from ocean_bench import OceanBenchError, inside
from ocean_bench.data.d4rl import _READ_ERRORS, check_actions, one_line
from ocean_bench.data.dataset import Dataset
from ocean_bench.data.summary import DataSummary, episode_returns
from ocean_bench.data.tasks import (
    MAZE_MINARI,
    MINARI_PUBLISHED,
    TaskInfo,
    check_task_id,
    get_task,
    is_minari_id,
    minari_root,
    read_minari_metadata,
    recorded_env_spec,
    score_reference,
)

#: the folder under a Minari root where ``data export`` writes before moving the dataset to its id
STAGING_PREFIX = ".ocean-bench-export-"
MAIN_FILE = "main_data.hdf5"
METADATA_FILE = "metadata.json"
EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
_EPISODE_RE = re.compile(r"^episode_(\d+)$")


@contextlib.contextmanager
def minari_root_set(root: Path):
    """While the block runs, ``$MINARI_DATASETS_PATH`` is ``root`` (Minari's client downloads and writes
    under it); restored afterwards."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def minari_id(task: str) -> str:
    """``hopper-medium-replay-v2`` -> ``mujoco/hopper/medium-replay-v0``, ``maze2d-umaze-v1`` ->
    ``D4RL/pointmaze/umaze-v2``; a Minari id is itself."""
    if is_minari_id(task):
        return task
    if task in MAZE_MINARI:
        return MAZE_MINARI[task]
    info = get_task(task)
    return f"mujoco/{info.env}/{info.kind}-v0"


def minari_data_dir(task: str) -> Path:
    return inside(minari_root(), check_task_id(minari_id(task)), "data")


def minari_present(task: str) -> bool:
    d = minari_data_dir(task)
    return (d / MAIN_FILE).exists() or (d / METADATA_FILE).exists()


def _bad(path: Path, problem: object) -> OceanBenchError:
    return OceanBenchError(f"{path}: {one_line(problem)}")


def read_metadata(data_dir: Path) -> dict:
    """``metadata.json`` of a Minari dataset; checks that its data is stored as HDF5."""
    path = data_dir / METADATA_FILE
    if not data_dir.exists():
        did = str(data_dir.parent.relative_to(minari_root())) if data_dir.is_relative_to(minari_root()) else None
        if did not in MINARI_PUBLISHED:
            raise OceanBenchError(f"{data_dir}: Minari dataset not found, and Minari publishes no dataset {did} (it "
                                  f"publishes {', '.join(MINARI_PUBLISHED)}); write one there with `ocean-bench data "
                                  "export`, or set MINARI_DATASETS_PATH to the folder that holds it")
        raise OceanBenchError(f"{data_dir}: Minari dataset not found; fetch it with `ocean-bench data fetch {did}` or "
                              f"set MINARI_DATASETS_PATH to the folder that holds it")
    meta = read_minari_metadata(data_dir)
    fmt = meta.get("data_format", "hdf5")
    if fmt != "hdf5":
        raise _bad(path, f"data_format is {fmt!r}; only Minari's 'hdf5' storage is read")
    score_reference(meta, str(path))  # partial, non-finite or inverted reference scores are refused
    return meta


def env_spec_problem(meta: dict) -> str | None:
    """Why the ``env_spec`` of ``metadata.json`` cannot be used, or None (also when it has none)."""
    if meta.get("env_spec") is not None and recorded_env_spec(meta) is None:
        return f"env_spec {str(meta['env_spec'])[:60]!r} does not parse as a Gymnasium env spec with an id"
    return None


def local_minari_ids() -> list[str]:
    """Ids of every Minari dataset under :func:`minari_root` (folders holding ``data/metadata.json``), sorted."""
    root = minari_root()
    if not root.is_dir():
        return []
    ids = (str(p.parent.parent.relative_to(root)) for p in root.rglob(f"data/{METADATA_FILE}"))
    return sorted(i for i in ids if not i.startswith(STAGING_PREFIX))  # an export being written is no dataset


def _episode_groups(f, path: Path, meta: dict) -> list:
    h5py = _h5()
    ids = sorted(int(m.group(1)) for m in map(_EPISODE_RE.match, f.keys()) if m)
    expected = meta.get("total_episodes")
    count = int(expected) if isinstance(expected, int) else len(ids)
    if len(ids) < count:
        raise _bad(path, f"holds {len(ids)} episodes, metadata.json says total_episodes = {count}")
    if count == 0:
        raise _bad(path, "holds no episodes")
    groups = []
    for k in range(count):
        name = f"episode_{k}"
        if name not in f or not isinstance(f[name], h5py.Group):
            raise _bad(path, f"missing group {name}")
        groups.append(f[name])
    return groups


def _h5():
    import h5py

    return h5py


#: the parts of a PointMaze episode's dict observation (Gymnasium-Robotics' goal env)
MAZE_OBS_KEYS = ("observation", "achieved_goal", "desired_goal")


def _maze_episode(g, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """One PointMaze episode's (observations (T+1, 4), actions (T, 2)) in D4RL's convention
    (:func:`ocean_bench.maze.from_gymnasium_robotics`), after checking its dict observation."""
    from ocean_bench.maze import from_gymnasium_robotics

    h5py = _h5()
    name = g.name.lstrip("/")
    obs = g.get("observations")
    if not isinstance(obs, h5py.Group) or any(k not in obs for k in MAZE_OBS_KEYS):
        raise _bad(path, f"{name}: observations is not PointMaze's dict ({', '.join(MAZE_OBS_KEYS)})")
    t = g["actions"].shape[0] if "actions" in g and g["actions"].ndim else 0
    if obs["observation"].shape != (t + 1, 4) or g["actions"].shape != (t, 2):
        raise _bad(path, f"{name}: shape mismatch: observations/observation has shape {obs['observation'].shape} "
                         f"and actions {g['actions'].shape}, expected ({t + 1}, 4) and ({t}, 2) for the point maze")
    return from_gymnasium_robotics(obs["observation"][()], g["actions"][()])


def _check_episode(g, path: Path, info: TaskInfo) -> int:
    """Check one episode group's keys and shapes; return its step count T."""
    h5py = _h5()
    name = g.name.lstrip("/")
    if info.env == "maze2d":
        missing = [k for k in EPISODE_KEYS if k not in g]
        if missing:
            raise _bad(path, f"{name}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
        return len(_maze_episode(g, path)[1])
    missing = [k for k in EPISODE_KEYS if k not in g]
    if missing:
        raise _bad(path, f"{name}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    for key in EPISODE_KEYS:
        if not isinstance(g[key], h5py.Dataset):
            raise _bad(path, f"{name}: {key} is a group (dict/tuple space); only Box spaces are read")
    t = g["actions"].shape[0] if g["actions"].ndim else 0
    if t < 1:
        raise _bad(path, f"{name}: no steps")
    want = {"observations": (t + 1, info.obs_dim), "actions": (t, info.act_dim),
            "rewards": (t,), "terminations": (t,), "truncations": (t,)}
    for key, shape in want.items():
        if g[key].shape != shape:
            raise _bad(path, f"{name}: shape mismatch: {key} has shape {g[key].shape}, expected {shape} "
                             f"for {info.env} with {t} steps")
    return t


def _open_main(data_dir: Path):
    path = data_dir / MAIN_FILE
    if not path.exists():
        raise _bad(path, "missing (every Minari dataset has data/main_data.hdf5)")
    try:
        return path, _h5().File(path, "r")
    except _READ_ERRORS as exc:
        raise _bad(path, f"not a readable HDF5 file (truncated or corrupt: {exc})") from None


def _flags(terminations: np.ndarray, truncations: np.ndarray,
           keep_last: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(terminals, timeouts) of one episode; ``keep_last``: the flags of its last step as stored (the last
    episode of a ``data export`` whose source data end inside an episode)."""
    term = terminations.astype(bool)
    tout = truncations.astype(bool) & ~term
    if not keep_last:
        tout[-1] = not term[-1]
    return term, tout


def _open_end(meta: dict) -> bool:
    """Whether ``ocean-bench data export`` wrote these data from a dataset whose last step ends no episode."""
    origin = meta.get("ocean_bench")
    return isinstance(origin, dict) and origin.get("final_step_unflagged") is True


def _check_maze_spec(info: TaskInfo, data_dir: Path, meta: dict) -> None:
    """One-line error unless a maze task's Minari dataset was recorded on the PointMaze U-maze (a
    medium or large maze stored under the umaze id is refused)."""
    if info.env != "maze2d":
        return
    from ocean_bench.maze import gr_map_problem

    problem = gr_map_problem(recorded_env_spec(meta))
    if problem is None and str(meta.get("dataset_id", MAZE_MINARI[info.name])) != MAZE_MINARI[info.name]:
        problem = f"its dataset_id is {meta['dataset_id']!r}, not {MAZE_MINARI[info.name]!r}"
    if problem is not None:
        raise _bad(data_dir / METADATA_FILE, f"not the U-maze of {info.name}: {problem}")


def read_minari(task: str, data_dir: Path | None = None) -> Dataset:
    """Read ``task``'s Minari dataset (see the module docstring for the rule)."""
    info = get_task(task)
    data_dir = Path(data_dir) if data_dir is not None else minari_data_dir(task)
    meta = read_metadata(data_dir)
    _check_maze_spec(info, data_dir, meta)
    path, f = _open_main(data_dir)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "next", "act", "rew", "term", "tout")}
    with f:
        try:
            groups = _episode_groups(f, path, meta)
            for k, g in enumerate(groups):
                _check_episode(g, path, info)
                if info.env == "maze2d":
                    obs, act = _maze_episode(g, path)
                else:
                    obs, act = g["observations"][()], g["actions"][()]
                rew = g["rewards"][()]
                bad = ~(np.isfinite(obs).all(axis=1)[:-1] & np.isfinite(obs[1:]).all(axis=1)
                        & np.isfinite(act).all(axis=1) & np.isfinite(rew))
                if bad.any():
                    raise _bad(path, f"{g.name.lstrip('/')}: NaN/inf in {int(bad.sum())} of {len(bad)} steps "
                                     f"(first: step {int(np.flatnonzero(bad)[0])})")
                term, tout = _flags(g["terminations"][()], g["truncations"][()],
                                    _open_end(meta) and k == len(groups) - 1)
                parts["obs"].append(obs[:-1])
                parts["next"].append(obs[1:])
                parts["act"].append(act)
                parts["rew"].append(rew)
                parts["term"].append(term)
                parts["tout"].append(tout)
        except OceanBenchError:
            raise
        except _READ_ERRORS as exc:
            raise _bad(path, f"unreadable data (truncated or corrupt HDF5: {exc})") from None
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    check_actions(path, cat["act"])
    keep_meta = {k: meta[k] for k in ("dataset_id", "minari_version", "total_episodes", "total_steps",
                                      "algorithm_name") if k in meta}
    keep_meta["score_reference"] = score_reference(meta, str(data_dir / METADATA_FILE))
    made_mujoco = (meta.get("ocean_bench") or {}).get("mujoco")
    if made_mujoco is not None:  # an export of ocean-bench's built-in data, made under this MuJoCo
        keep_meta["mujoco"] = made_mujoco
        import mujoco

        if made_mujoco != mujoco.__version__:
            print(f"warning: Minari dataset {data_dir} holds ocean-bench built-in data generated with MuJoCo "
                  f"{made_mujoco}, this is MuJoCo {mujoco.__version__}: generated here, they would differ",
                  file=sys.stderr)
    if (problem := env_spec_problem(meta)) is not None:
        keep_meta["env_spec_problem"] = problem
    return Dataset(
        task=task, source="minari",
        observations=cat["obs"].astype(np.float32),
        actions=cat["act"].astype(np.float32),
        rewards=cat["rew"].astype(np.float32),
        next_observations=cat["next"].astype(np.float32),
        terminals=cat["term"],
        timeouts=cat["tout"],
        meta={"dir": str(data_dir), "episodes": len(parts["rew"]), "env_spec": recorded_env_spec(meta), **keep_meta},
    )


def load_minari(task: str) -> Dataset:
    return read_minari(task)


def check_layout(task: str) -> None:
    """The data file of ``task``'s local dataset is there and every episode has its keys, at least
    one step and the env's shapes (action size included), read from the HDF5 layout alone (no array
    is loaded): what ``data list`` checks of each dataset. Raises a one-line OceanBenchError."""
    info = get_task(task)
    data_dir = minari_data_dir(task)
    meta = read_metadata(data_dir)
    path, f = _open_main(data_dir)
    with f:
        try:
            for g in _episode_groups(f, path, meta):
                _check_episode(g, path, info)
        except _READ_ERRORS as exc:
            raise _bad(path, f"unreadable data (truncated or corrupt HDF5: {exc})") from None


def summarize_minari(task: str, data_dir: Path | None = None) -> DataSummary:
    """Transitions and episode returns, reading only rewards/terminations/truncations and the actions
    (refused as a run refuses them)."""
    info = get_task(task)
    data_dir = Path(data_dir) if data_dir is not None else minari_data_dir(task)
    meta = read_metadata(data_dir)
    _check_maze_spec(info, data_dir, meta)
    path, f = _open_main(data_dir)
    rews, terms, touts, acts = [], [], [], []
    with f:
        try:
            groups = _episode_groups(f, path, meta)
            for k, g in enumerate(groups):
                _check_episode(g, path, info)
                term, tout = _flags(g["terminations"][()], g["truncations"][()],
                                    _open_end(meta) and k == len(groups) - 1)
                rews.append(g["rewards"][()].astype(np.float32))
                terms.append(term)
                touts.append(tout)
                acts.append(g["actions"][()])
        except OceanBenchError:
            raise
        except _READ_ERRORS as exc:
            raise _bad(path, f"unreadable data (truncated or corrupt HDF5: {exc})") from None
    check_actions(path, np.concatenate(acts))
    r, te, to = np.concatenate(rews), np.concatenate(terms), np.concatenate(touts)
    return DataSummary("minari", str(data_dir), len(r), episode_returns(r, te, to))
