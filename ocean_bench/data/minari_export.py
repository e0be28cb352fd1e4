"""Write any dataset ocean-bench reads (built-in, a D4RL file, a Minari dataset) as a Minari dataset,
with Minari's own writer (``minari.create_dataset_from_buffers``, which stores the arrays it is given
as they are: float32 stays float32, so nothing is rounded).

Episodes: the flat :class:`~ocean_bench.data.dataset.Dataset` is cut after every step with a
``terminals`` or ``timeouts`` flag; episode k's ``observations`` (T+1, obs_dim) are its T
observations and the last step's next observation, ``terminations = terminals`` and ``truncations =
timeouts``; data that end inside an episode (built-in data are cut at their size) keep their last
step unflagged, which the metadata says (``ocean_bench.final_step_unflagged``) and the reader honours.
This is exact (reading the export gives the same arrays, so the same fingerprint) when inside every
episode each step's next observation is the next step's observation; data that break this are
refused, never written approximately.

Metadata: the env spec of the env that made the data and the same as the eval env spec (see
:func:`ocean_bench.envs.eval_env_spec`), reference scores (those the source is normalized against:
D4RL's constants for built-in and D4RL data, a Minari dataset's own), author and code fields, and
``ocean_bench`` = {task, source, fingerprint} (the source task also picks the per-task settings of
runs on the export, see :func:`ocean_bench.data.tasks.task_hparams`).
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np

from ocean_bench import OceanBenchError, __version__, inside
from ocean_bench.data.dataset import Dataset
from ocean_bench.data.minari import METADATA_FILE, STAGING_PREFIX, minari_root_set, read_minari
from ocean_bench.data.tasks import get_task, is_minari_id

#: Minari's code field: what wrote the data
CODE = f"ocean-bench {__version__}, ocean_bench/data/minari_export.py (ocean-bench data export)"


def default_export_id(task: str, source: str) -> str:
    """``hopper-medium-replay-v2`` from ``builtin`` -> ``mujoco/hopper/medium-replay-builtin-v0``; a Minari
    id -> ``<id without -vN>-copy-v0``."""
    if is_minari_id(task):
        return f"{task.rsplit('-v', 1)[0]}-copy-v0"
    info = get_task(task)
    return f"mujoco/{info.env}/{info.kind}-{source}-v0"


def episode_ends(ds: Dataset) -> np.ndarray:
    """Indices of the last step of every episode (flagged terminal or timeout, and the dataset's last step);
    one-line error unless the dataset can be written exactly (module docstring)."""
    ends = np.flatnonzero(ds.terminals | ds.timeouts)
    if len(ds) == 0:
        raise OceanBenchError(f"dataset {ds.task} ({ds.source}) is empty")
    if len(ends) == 0 or ends[-1] != len(ds) - 1:
        ends = np.append(ends, len(ds) - 1)  # the data end inside an episode: kept open (final_step_unflagged)
    inner = np.ones(len(ds) - 1, dtype=bool)
    inner[ends[:-1]] = False  # steps followed by a step of the same episode
    same = (ds.next_observations[:-1] == ds.observations[1:]).all(axis=1)
    bad = np.flatnonzero(inner & ~same)
    if len(bad):
        raise OceanBenchError(f"dataset {ds.task} ({ds.source}): at step {int(bad[0])} (and {len(bad) - 1} more) the "
                              f"next observation is not the next step's observation inside an episode, so "
                              f"Minari's layout cannot hold it exactly")
    return ends


def export_minari(ds: Dataset, dataset_id: str, root: Path, env_id: str, env_kwargs: dict,
                  reference: tuple[float, float], reference_note: str, author: str = "ocean-bench",
                  author_email: str | None = None) -> Path:
    """Write ``ds`` as Minari dataset ``dataset_id`` under ``root``; returns its ``data/`` folder.
    ``env_id``/``env_kwargs``: the env that made the data (env spec and eval env spec);
    ``reference``: (ref_min_score, ref_max_score); ``reference_note`` says where they come from (in
    the description); ``author``/``author_email``: Minari's author fields (None: left out). The
    export is read back and must have ``ds``'s fingerprint, else it is removed.

    Minari writes under ``<root>/.ocean-bench-export-<pid>/`` and the checked dataset is then moved to
    its id in one rename: an interrupted or failed export leaves nothing at ``<root>/<dataset_id>``
    (the staging folder is removed, also on Ctrl-C)."""
    try:
        import minari  # noqa: F401
    except ImportError:
        raise OceanBenchError("data export --format minari needs the minari package: pip install "
                              "'ocean-bench[minari]'") from None
    root = Path(root)
    final = inside(root, dataset_id)
    if final.exists():
        raise OceanBenchError(f"{final} already exists; remove it or choose another --id")
    staging = root / f"{STAGING_PREFIX}{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        data_dir = _write(ds, dataset_id, staging, env_id, env_kwargs, reference, reference_note, author,
                          author_email)
        final.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(staging / dataset_id, final)
        except OSError as exc:
            raise OceanBenchError(f"cannot move the export into {final} ({exc.strerror}); nothing was written "
                                  "there") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return final / data_dir.relative_to(staging / dataset_id)


def _write(ds: Dataset, dataset_id: str, root: Path, env_id: str, env_kwargs: dict,
           reference: tuple[float, float], reference_note: str, author: str, author_email: str | None) -> Path:
    """The export of :func:`export_minari` under ``root`` (its staging folder); returns the ``data/`` folder."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    target = root / dataset_id
    ends = episode_ends(ds)
    starts = np.concatenate([[0], ends[:-1] + 1])
    buffers = [EpisodeBuffer(id=k, observations=np.concatenate([ds.observations[a:b + 1],
                                                                ds.next_observations[b:b + 1]]),
                             actions=ds.actions[a:b + 1], rewards=ds.rewards[a:b + 1],
                             terminations=ds.terminals[a:b + 1], truncations=ds.timeouts[a:b + 1], infos={})
               for k, (a, b) in enumerate(zip(starts, ends))]
    spec = gym.spec(env_id)
    spec = gym.envs.registration.EnvSpec(**{**spec.__dict__, "kwargs": {**spec.kwargs, **env_kwargs}}) \
        if env_kwargs else spec
    dim = ds.observations.shape[1]
    obs_space = gym.spaces.Box(-np.inf, np.inf, (dim,), ds.observations.dtype)
    act_space = gym.spaces.Box(-1.0, 1.0, (ds.actions.shape[1],), ds.actions.dtype)
    description = (f"{ds.task} ({ds.source} data of ocean-bench {__version__}), fingerprint {ds.fingerprint}, "
                   f"{len(ds):,} transitions in {len(buffers):,} episodes. Reference scores: {reference_note}.")
    try:
        with minari_root_set(root), warnings.catch_warnings():  # minari writes under its root
            warnings.simplefilter("ignore")
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id, buffer=buffers, env=spec, eval_env=spec,
                algorithm_name=f"ocean-bench {ds.source}", author=author, author_email=author_email,
                code_permalink=CODE,
                action_space=act_space, observation_space=obs_space, ref_min_score=float(reference[0]),
                ref_max_score=float(reference[1]), description=description, data_format="hdf5")
    except (ValueError, TypeError, OSError, gym.error.Error) as exc:
        shutil.rmtree(target, ignore_errors=True)
        raise OceanBenchError(f"cannot write Minari dataset {dataset_id} under {root.parent}: "
                              f"{' '.join(str(exc).split())}") from None
    data_dir = target / "data"
    meta_path = data_dir / METADATA_FILE
    meta = json.loads(meta_path.read_text())
    meta["ocean_bench"] = {"task": ds.task, "source": ds.source, "fingerprint": ds.fingerprint,
                           "final_step_unflagged": not bool(ds.terminals[-1] or ds.timeouts[-1]),
                           **{k: ds.meta[k] for k in ("numerics", "mujoco") if k in ds.meta}}  # what made built-in data
    meta_path.write_text(json.dumps(meta))
    back = read_minari(f"{get_task(ds.task).env}-random-v2", data_dir)  # the same env's shapes
    if back.fingerprint != ds.fingerprint:
        shutil.rmtree(target, ignore_errors=True)
        raise OceanBenchError(f"export of {ds.task} read back with fingerprint {back.fingerprint}, not "
                              f"{ds.fingerprint}; nothing was written at {dataset_id}")
    return data_dir
