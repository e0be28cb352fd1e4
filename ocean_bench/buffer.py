"""Fixed-capacity tensor replay buffers with a population axis.

A buffer holds transitions for P seeds: ``data[k]`` is (P', capacity, ...) with P' = P (each seed its
own rows: the model buffers) or P' = 1 (one set of rows all seeds sample from: the dataset). Sizes and
write positions are (P',) device tensors, so adding a variable number of rows per seed and sampling
never wait for the host.
"""

from __future__ import annotations

import torch

from ocean_bench.rng import SeedGenerators

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals")


class ReplayBuffer:
    """A ring buffer per seed (the oldest rows are overwritten), or one shared by all seeds
    (``population`` 1). ``sample`` always returns (P, n, ...) for the P seeds of its generators."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, device: str = "cpu", population: int = 1) -> None:
        self.capacity, self.population = capacity, population
        shapes = {"observations": (obs_dim,), "actions": (act_dim,), "rewards": (),
                  "next_observations": (obs_dim,), "terminals": ()}
        # one spare row per seed: where rows that are not stored are written (and never sampled)
        self.data = {k: torch.zeros((population, capacity + 1, *s), device=device) for k, s in shapes.items()}
        self.size = torch.zeros(population, dtype=torch.long, device=device)
        self.ptr = torch.zeros(population, dtype=torch.long, device=device)

    def add(self, batch: dict[str, torch.Tensor], valid: torch.Tensor | None = None) -> None:
        """batch: (P', m, ...) tensors; ``valid`` (P', m) bool, the rows to store (default: all), in
        order. Needs m <= capacity (each refill fits the buffer)."""
        m = batch["rewards"].shape[1]
        if m == 0 or self.capacity == 0:
            return
        if m > self.capacity:
            raise ValueError(f"{m} rows do not fit a buffer of {self.capacity}")
        dev = self.size.device
        if valid is None:
            valid = torch.ones(self.population, m, dtype=torch.bool, device=dev)
        rank = valid.long().cumsum(1) - 1                                       # (P', m) slot among stored rows
        pos = torch.where(valid, (self.ptr.unsqueeze(1) + rank) % self.capacity, self.capacity)
        flat = (torch.arange(self.population, device=dev).unsqueeze(1) * (self.capacity + 1) + pos).flatten()
        for k in KEYS:
            d = self.data[k]
            d.view(-1, *d.shape[2:]).index_copy_(0, flat, batch[k].to(d.dtype).flatten(0, 1))
        added = valid.long().sum(1)
        self.ptr = (self.ptr + added) % self.capacity
        self.size = torch.clamp(self.size + added, max=self.capacity)

    def sample(self, n: int, rng: SeedGenerators) -> dict[str, torch.Tensor]:
        """(P, n, ...) rows, uniform over each seed's stored rows (the shared rows when P' = 1)."""
        P = len(rng)
        sizes = self.size.expand(P) if self.population == 1 else self.size
        idx = rng.index(sizes, n)
        rows = torch.zeros(P, 1, dtype=torch.long, device=idx.device) if self.population == 1 else \
            torch.arange(P, device=idx.device).unsqueeze(1)
        return {k: v[rows, idx] for k, v in self.data.items()}

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"data": self.data, "size": self.size, "ptr": self.ptr}

    def load_state_dict(self, state: dict) -> None:
        self.data = {k: v.to(self.size.device) for k, v in state["data"].items()}
        self.size, self.ptr = state["size"].to(self.size.device), state["ptr"].to(self.size.device)

    @classmethod
    def from_dataset(cls, ds, device: str = "cpu") -> ReplayBuffer:
        """The dataset's transitions as one buffer every seed samples from."""
        buf = cls(len(ds), ds.observations.shape[1], ds.actions.shape[1], device)
        buf.add({k: torch.as_tensor(getattr(ds, k), dtype=torch.float32, device=device).unsqueeze(0) for k in KEYS})
        return buf
