"""Comparing agents' (or populations') nested states bit for bit."""

import torch


def assert_states_equal(got, want, where="state"):
    """Nested states (dicts, lists, tensors, plain values) equal bit for bit."""
    if isinstance(want, torch.Tensor):
        assert isinstance(got, torch.Tensor) and got.shape == want.shape and torch.equal(got, want), where
    elif isinstance(want, dict):
        assert got.keys() == want.keys(), where
        for key in want:
            assert_states_equal(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, (list, tuple)):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            assert_states_equal(g, w, f"{where}[{i}]")
    else:
        assert got == want, where
