"""Plugins declared in-process: distributions written to a temporary folder (a ``.dist-info`` with its
``entry_points.txt``), the only ones ``ocean_bench.plugins`` sees while the fixture is active, so tests
do not depend on what is pip-installed. The example package's code is imported from the repository."""

from __future__ import annotations

import importlib.metadata as md
import sys
import textwrap
from pathlib import Path

from ocean_bench import plugins

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "ocean-bench-examples"
EXAMPLE_ENTRY_POINTS = {"ocean_bench.rollouts": {"cautious": "ocean_bench_examples.cautious:CautiousRollout"},
                        "ocean_bench.agents": {"mopo_std": "ocean_bench_examples.std_penalty:StdPenaltyMOPO"}}

#: strategies that break the rules, and classes that are no plugin at all
BROKEN = '''
import dataclasses
import torch
from ocean_bench.rollout.mbpo import MBPORollout


class ItemRollout(MBPORollout):
    """cautious (each seed's median), with a guard that reads a tensor value on the host."""
    def keep(self, u):
        if torch.isnan(u).any().item():
            raise ValueError("NaN uncertainty")
        return u <= u.median(dim=1, keepdim=True).values


class GlobalRNGRollout(MBPORollout):
    """keeps a random half of the rows, drawn from the global RNG."""
    def keep(self, u):
        return torch.rand(u.shape) < 0.5


class StatefulRollout(MBPORollout):
    """a threshold that moves from step to step, kept on the strategy and not checkpointed."""
    calls = 0
    def keep(self, u):
        self.calls += 1
        return u <= u.median(dim=1, keepdim=True).values * (1 + 0.1 * self.calls)


class RaisingRollout(MBPORollout):
    def step(self, *args):
        raise RuntimeError("the strategy broke")


class NotAStrategy:
    pass


from ocean_bench.agents.mopo import MOPO


class OwnEstimatorMOPO(MOPO):
    """an agent plugin whose penalty names an estimator ocean-bench does not have."""
    like = "mopo"
    penalty_estimator = "my_estimator"


class NoLikeMOPO(MOPO):
    """an agent plugin that does not say whose loop and settings it takes."""


@dataclasses.dataclass(frozen=True)
class _Typed:
    k: int = 3
    flag: bool = False
    word: str = dataclasses.field(default="a", metadata={"choices": ("a", "b")})


class TypedRollout(MBPORollout):
    Params = _Typed
'''


def write_dist(root: Path, name: str, version: str, entry_points: dict[str, dict[str, str]]) -> None:
    """A distribution ``name`` ``version`` in ``root`` declaring ``entry_points`` (group -> name -> value)."""
    info = root / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    text = "".join(f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) + "\n"
                   for group, eps in entry_points.items())
    (info / "entry_points.txt").write_text(text)


class _Isolated:
    """Stands in for ``importlib.metadata`` in ``ocean_bench.plugins``: only ``root``'s distributions."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def entry_points(self, group: str):
        return [ep for d in md.distributions(path=[str(self.root)]) for ep in d.entry_points if ep.group == group]


def use_plugins(monkeypatch, root: Path, dists: dict[str, dict]) -> None:
    """Make ``dists`` (name -> entry points) the installed plugins, with the example package and the
    ``brokenplug`` module of :data:`BROKEN` importable."""
    root.mkdir(parents=True, exist_ok=True)
    for name, eps in dists.items():
        write_dist(root, name, "1.0", eps)
    (root / "brokenplug.py").write_text(textwrap.dedent(BROKEN))
    (root / "failplug.py").write_text("raise ImportError('no module named torch_nonexistent')\n")
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.syspath_prepend(str(EXAMPLES))
    monkeypatch.setattr(plugins, "md", _Isolated(root))
    plugins.declared.cache_clear()
    plugins.load.cache_clear()
    monkeypatch.setattr(sys, "dont_write_bytecode", True)


def reset_plugins() -> None:
    plugins.declared.cache_clear()
    plugins.load.cache_clear()
