"""Per-seed generators: a seed's draws do not depend on its companions; states round-trip."""

import torch

from ocean_bench.rng import SeedGenerators


def test_a_seeds_draws_are_its_own_generators():
    pop, alone = SeedGenerators([0, 5, 9]), SeedGenerators([5])
    for draw in (lambda r: r.randn(4, 3), lambda r: r.rand(7), lambda r: r.randint(10, 6),
                 lambda r: r.index(torch.full((len(r),), 1000), 50)):
        assert torch.equal(draw(pop)[1:2], draw(alone))


def test_index_is_uniform_below_each_seeds_size():
    rng = SeedGenerators([0, 1])
    idx = rng.index(torch.tensor([3, 100_000]), 20_000)
    assert idx[0].min() == 0 and idx[0].max() == 2 and idx[1].max() < 100_000
    counts = torch.bincount(idx[0], minlength=3).float() / 20_000
    assert torch.allclose(counts, torch.full((3,), 1 / 3), atol=0.02)


def test_stacked_states_round_trip():
    """A population's generator states stacked into one tensor (as agents keep them in checkpoints)
    load back into fresh generators, row by row."""
    a = SeedGenerators([0, 1, 2])
    a.randn(5)
    stacked = torch.stack(a.get_state())
    b = SeedGenerators([7, 8, 9])
    b.set_state(list(stacked))
    assert torch.equal(a.randn(4), b.randn(4))
