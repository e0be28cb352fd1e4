"""Per-seed random streams for a population of P seeds trained in one process.

Every random draw of seed s -- batch indices, the actor's noise, rollout start states, OCEAN's
exploration noise and elite choice, the model's sampling noise -- comes from seed s's own
``torch.Generator``, so a seed's numbers do not depend on which other seeds share its process.
A draw of shape S returns (P, *S): row p from generator p, the same values seed p would draw alone.
All draws are device-side (no host sync); the generators live on the population's device.
"""

from __future__ import annotations

import torch

#: offset between a seed's data stream (batches, rollouts) and its agent stream (the update's noise)
AGENT_STREAM = 1_000_003


class SeedGenerators:
    """P independent generators, one per seed. ``seeds``: the P seeds (generator p is seeded with
    ``seeds[p] + offset``)."""

    def __init__(self, seeds: list[int], device: str | torch.device = "cpu", offset: int = 0) -> None:
        self.seeds = [int(s) for s in seeds]
        self.device = torch.device(device)
        self.gens = [torch.Generator(device=self.device).manual_seed(s + offset) for s in self.seeds]

    def __len__(self) -> int:
        return len(self.gens)

    def _stack(self, draw) -> torch.Tensor:
        return torch.stack([draw(g) for g in self.gens])

    def randn(self, *shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """(P, *shape) standard normals."""
        return self._stack(lambda g: torch.randn(shape, generator=g, device=self.device, dtype=dtype))

    def rand(self, *shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """(P, *shape) uniforms on [0, 1)."""
        return self._stack(lambda g: torch.rand(shape, generator=g, device=self.device, dtype=dtype))

    def randint(self, high: int, *shape: int) -> torch.Tensor:
        """(P, *shape) long, uniform on {0, .., high - 1}; ``high`` the same for every seed."""
        return self._stack(lambda g: torch.randint(high, shape, generator=g, device=self.device))

    def index(self, sizes: torch.Tensor, n: int) -> torch.Tensor:
        """(P, n) long: row p uniform on {0, .., sizes[p] - 1}; ``sizes`` (P,) a device tensor (no
        host sync: floor of a float64 uniform times the size, exact for sizes below 2^52)."""
        u = self.rand(n, dtype=torch.float64)
        idx = (u * sizes.to(torch.float64).unsqueeze(1)).long()
        return torch.minimum(idx, (sizes.long() - 1).clamp_min(0).unsqueeze(1))

    # -- checkpoints ---------------------------------------------------------------------------
    def get_state(self) -> list[torch.Tensor]:
        """One state tensor per seed (seed p's alone is a P = 1 population's state)."""
        return [g.get_state() for g in self.gens]

    def set_state(self, states: list[torch.Tensor]) -> None:
        """``states``: one per seed (rows of a stacked state are fine: each is copied first, since
        ``Generator.set_state`` needs a tensor that starts its own storage)."""
        for g, s in zip(self.gens, states):
            g.set_state(s.clone())
