"""A population's state as its seeds' states: every tensor of an agent's (or a buffer's) state has the
population on its first axis -- P * k rows, seed p's rows p * k .. (p + 1) * k - 1 -- or is a 0-dim
value all seeds share (an optimizer's step count). So seed p's own state is a slice, a population's
is the concatenation, and a seed's checkpoint does not depend on its companions."""

from __future__ import annotations

import torch


def member_state(state, p: int, population: int):
    """Seed p's slice of a nested state (dicts, lists, tensors, plain values)."""
    if isinstance(state, torch.Tensor):
        if state.dim() == 0:
            return state
        k = state.shape[0] // population
        return state[p * k:(p + 1) * k].clone()
    if isinstance(state, dict):
        return {key: member_state(v, p, population) for key, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(member_state(v, p, population) for v in state)
    return state


def merge_states(states: list):
    """The population state of seed states (the inverse of :func:`member_state`)."""
    first = states[0]
    if isinstance(first, torch.Tensor):
        return first if first.dim() == 0 else torch.cat(states)
    if isinstance(first, dict):
        return {key: merge_states([s[key] for s in states]) for key in first}
    if isinstance(first, (list, tuple)):
        return type(first)(merge_states([s[i] for s in states]) for i in range(len(first)))
    return first
