"""Minari datasets recorded by Minari's own ``DataCollector`` (tiny: random actions on Hopper-v5)."""

from __future__ import annotations

import contextlib
import importlib.util
import sys
import types

import numpy as np


@contextlib.contextmanager
def _pytree_for_minari():
    """Minari's ``EpisodeBuffer`` maps over steps with ``jax.tree_util.tree_map`` (its ``[create]``
    extra); without jax, torch's ``tree_map`` stands in (same rules: dicts, lists and tuples are nodes,
    arrays and numbers leaves) while the block runs. The stand-in leaves ``sys.modules`` afterwards:
    other libraries (scipy) take a ``jax`` module there for the real one."""
    if importlib.util.find_spec("jax") is not None or "jax.tree_util" in sys.modules:
        yield
        return
    from torch.utils import _pytree

    jax = types.ModuleType("jax")
    jax.tree_util = types.ModuleType("jax.tree_util")
    jax.tree_util.tree_map = _pytree.tree_map
    sys.modules["jax"], sys.modules["jax.tree_util"] = jax, jax.tree_util
    try:
        yield
    finally:
        sys.modules.pop("jax", None)
        sys.modules.pop("jax.tree_util", None)


#: the reference scores written into the recorded dataset's metadata
REF_MIN, REF_MAX = -10.0, 390.0


def record_hopper(dataset_id: str, steps: int = 300, seed: int = 0, **create_kwargs):
    """Record ``steps`` random-action steps of Hopper-v5 (episodes of at most 100 steps) with
    ``minari.DataCollector`` under ``dataset_id`` in ``$MINARI_DATASETS_PATH``; returns the MinariDataset."""
    import gymnasium as gym
    import minari

    kwargs = {"algorithm_name": "random", "author": "ocean-bench tests", "author_email": "dev@ocean-bench",
              "code_permalink": "tests/minari_fixtures.py", "description": "random actions",
              "ref_min_score": REF_MIN, "ref_max_score": REF_MAX}
    kwargs.update(create_kwargs)
    with _pytree_for_minari():
        env = minari.DataCollector(gym.make("Hopper-v5", max_episode_steps=100))
        rng = np.random.default_rng(seed)
        episode = 0
        env.reset(seed=seed)
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            if terminated or truncated:
                episode += 1
                env.reset(seed=seed + episode)  # unseeded, DataCollector draws a random seed
        return env.create_dataset(dataset_id=dataset_id, **kwargs)
