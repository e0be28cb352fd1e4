"""Cheap per-source summaries (transitions, episode returns) read without the observations."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def episode_returns(rewards: np.ndarray, terminals: np.ndarray, timeouts: np.ndarray) -> np.ndarray:
    """Undiscounted return of every episode (the rule of ``Dataset.episode_returns``): an episode
    ends at a terminal or a timeout, a trailing unfinished episode counts too. Inputs are (N,)."""
    n = len(rewards)
    if n == 0:
        return np.zeros(0)
    ends = np.flatnonzero(terminals.astype(bool) | timeouts.astype(bool))
    if len(ends) == 0 or ends[-1] != n - 1:
        ends = np.append(ends, n - 1)
    csum = np.concatenate([[0.0], np.cumsum(rewards, dtype=np.float64)])
    starts = np.concatenate([[0], ends[:-1] + 1])
    return csum[ends + 1] - csum[starts]


@dataclass(frozen=True)
class DataSummary:
    """What ``ocean-bench data list`` shows for one (task, source): ``returns`` is (episodes,)."""

    source: str
    path: str
    transitions: int
    returns: np.ndarray

    @property
    def episodes(self) -> int:
        return len(self.returns)
