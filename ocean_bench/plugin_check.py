"""``ocean-bench plugins --check NAME``: the rules every built-in strategy and agent passes, run on a
plugin, on a small random model (seconds on a CPU). Each rule holds or fails with a reason:

- ``population``: seed p of a population rolls (a strategy) or updates (an agent) bit for bit as it
  would alone; a draw from the global RNG or a statistic taken across seeds breaks it.
- ``host_reads``: no tensor value is read on the host inside a rollout (``.item()``, ``float()``,
  ``bool(tensor)``, ``.cpu()``, ``.tolist()``, boolean-mask indexing, ...): on a GPU each is a sync.
  For an agent: its ``rollout_policy`` and ``model_reward``, the hooks a rollout calls.
- ``resume``: a run restarted from its checkpointed state (the generators' states; an agent's
  ``state_dict``) gives the same numbers as one that never stopped: no hidden state between refills.

The outcome is kept in ``<cache>/plugin_checks.json`` (keyed by kind and name, with the plugin's
distribution, version and source digest), which ``ocean-bench plugins`` shows. The checks run at one
torch thread, as the population tests do (a matmul's split of its sums depends on the thread count).
"""

from __future__ import annotations

import io
import json
import time
import traceback
from contextlib import contextmanager

import torch

from ocean_bench import OceanBenchError, plugins, write_atomic
from ocean_bench.config import AgentConfig, DataSpec, DynamicsConfig, RolloutConfig, RunSpec, find_plugin
from ocean_bench.data.dataset import cache_dir
from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
from ocean_bench.envs import termination_fn
from ocean_bench.population import member_state
from ocean_bench.rng import SeedGenerators

RULES = ("population", "host_reads", "resume")
OBS_DIM, ACT_DIM, P, B, LENGTH = 11, 3, 4, 30, 4
HOST_READS = ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__", "__index__", "nonzero")


def status_path():
    return cache_dir() / "plugin_checks.json"


def read_status() -> dict:
    """``"kind:name"`` -> the last check's record ({} when none, or the file is unreadable)."""
    try:
        data = json.loads(status_path().read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


@contextmanager
def no_host_reads():
    """Inside: every host read of a tensor value raises AssertionError("host read ...")."""
    saved = {name: getattr(torch.Tensor, name) for name in (*HOST_READS, "__getitem__")}
    getitem = saved["__getitem__"]

    def refuse(*args, **kwargs):
        raise AssertionError("host read of a tensor value inside a rollout")

    def no_mask_getitem(self, idx):
        for i in idx if isinstance(idx, tuple) else (idx,):
            if isinstance(i, torch.Tensor) and i.dtype == torch.bool:
                refuse()
        return getitem(self, idx)

    try:
        for name in HOST_READS:
            setattr(torch.Tensor, name, refuse)
        torch.Tensor.__getitem__ = no_mask_getitem
        yield
    finally:
        for name, fn in saved.items():
            setattr(torch.Tensor, name, fn)


def small_model() -> DynamicsModel:
    """A random 5-member ensemble (3 elites) on hopper's termination rule: some trajectories end."""
    torch.manual_seed(0)
    ens = EnsembleDynamics(OBS_DIM, ACT_DIM, DynamicsConfig(num_members=5, num_elites=3, hidden=(16, 16),
                                                           weight_decay=(0.0, 0.0, 0.0)))
    with torch.no_grad():
        ens.max_logvar.fill_(-4.0)
    ens.elites.copy_(torch.tensor([2, 3, 4]))
    return DynamicsModel(ens, termination_fn("hopper"), chunk_size=100)


def _linear_policy():
    W = 0.5 * torch.randn(OBS_DIM, ACT_DIM, generator=torch.Generator().manual_seed(1))

    def policy(obs, rng):
        """each seed's linear actor + N(0, 0.3^2) from its own generator."""
        mean = torch.tanh(torch.bmm(obs, W.expand(len(obs), -1, -1)))
        return (mean + 0.3 * rng.randn(obs.shape[1], ACT_DIM)).clamp(-1.0, 1.0), mean
    return policy, W


def _start(p: int = P) -> torch.Tensor:
    start = 0.1 * torch.randn(p, B, OBS_DIM, generator=torch.Generator().manual_seed(2))
    start[..., 0] += 1.2
    return start


def _equal(a: dict, b: dict, what: str) -> None:
    for key, v in b.items():
        if not torch.equal(torch.nan_to_num(a[key], nan=-7.0), torch.nan_to_num(v, nan=-7.0)):
            raise AssertionError(f"{what}: {key!r} differs")


def check_rollout(cfg: RolloutConfig, strategy_cls) -> dict[str, str]:
    """The three rules for a strategy class under ``cfg`` -> rule -> "pass" or "fail: why"."""
    model, (policy, W) = small_model(), _linear_policy()
    start = _start()

    def fresh():
        strat = strategy_cls(cfg, LENGTH, "max_aleatoric")
        data = start.flatten(0, 1)
        strat.prepare(model, data, torch.tanh(data @ W))
        return strat

    def population():
        torch.manual_seed(10)
        pop, pop_stats = fresh().rollout(start, policy, model, SeedGenerators(list(range(P))))
        torch.manual_seed(11)  # the global RNG in another state: a strategy that draws from it differs
        alone, alone_stats = fresh().rollout(start[2:3], policy, model, SeedGenerators([2]))
        _equal({k: v[2:3] for k, v in pop.items()}, alone, "seed 2 in a population vs alone")
        _equal({k: v[2:3] for k, v in pop_stats.items()}, alone_stats, "seed 2's statistics")
        if pop["valid"].shape != (P, B * LENGTH) or pop["valid"].dtype != torch.bool:
            raise AssertionError(f"valid has shape {tuple(pop['valid'].shape)}, dtype {pop['valid'].dtype}; "
                                 f"expected ({P}, {B * LENGTH}) bool")

    def host_reads():
        strat = fresh()
        rng = SeedGenerators(list(range(P)))
        with no_host_reads():
            strat.rollout(start, policy, model, rng)

    def resume():
        rng = SeedGenerators(list(range(P)))
        strat = fresh()
        torch.manual_seed(20)
        strat.rollout(start, policy, model, rng)
        saved = rng.get_state()
        second, second_stats = strat.rollout(start, policy, model, rng)
        resumed_rng = SeedGenerators(list(range(P)))
        resumed_rng.set_state(saved)
        torch.manual_seed(21)
        again, again_stats = fresh().rollout(start, policy, model, resumed_rng)
        _equal(second, again, "the refill after a resume")
        _equal(second_stats, again_stats, "its statistics")

    return {name: _outcome(fn) for name, fn in (("population", population), ("host_reads", host_reads),
                                                  ("resume", resume))}


def check_agent(cfg: AgentConfig) -> dict[str, str]:
    """The three rules for the agent plugin of ``cfg.algo`` -> rule -> "pass" or "fail: why"."""
    from ocean_bench.agents import make_agent
    from ocean_bench.train import resolved_settings

    settings = resolved_settings(RunSpec(data=DataSpec(task="hopper-random-v2"), agent=cfg))
    g = torch.Generator().manual_seed(3)
    n = 64

    def batch(p: int) -> dict:
        return {"observations": torch.randn(p, n, OBS_DIM, generator=g), "actions": torch.rand(p, n, ACT_DIM,
                generator=g) * 2 - 1, "rewards": torch.randn(p, n, generator=g),
                "next_observations": torch.randn(p, n, OBS_DIM, generator=g),
                "terminals": (torch.rand(p, n, generator=g) < 0.1).float()}

    batches = [batch(2) for _ in range(3)]

    def agent(seeds):
        return make_agent(cfg, OBS_DIM, ACT_DIM, settings, "cpu", seeds=seeds)

    def steps(a, bs, first=1):
        for i, b in enumerate(bs, start=first):
            a.set_step(i, 100)
            a.update(b)

    def population():
        torch.manual_seed(10)
        pop = agent([0, 1])
        steps(pop, batches)
        torch.manual_seed(11)
        alone = agent([1])
        steps(alone, [{k: v[1:2] for k, v in b.items()} for b in batches])
        _equal_states(member_state(pop.state_dict(), 1, 2), alone.state_dict(), "seed 1 in a population vs alone")
        r, u = torch.randn(2, 50, generator=g), torch.rand(2, 50, generator=g)
        _equal({"model_reward": pop.model_reward(r, u)[1:2]}, {"model_reward": alone.model_reward(r[1:2], u[1:2])},
               "model_reward of seed 1")

    def host_reads():
        a = agent([0, 1])
        obs = torch.randn(2, 20, OBS_DIM, generator=g)
        with no_host_reads():
            a.rollout_policy(obs, SeedGenerators([0, 1]))
            a.model_reward(torch.randn(2, 20), torch.rand(2, 20))

    def resume():
        a = agent([0, 1])
        steps(a, batches[:1])
        saved = a.state_dict()
        torch.save(saved, buf := io.BytesIO())
        steps(a, batches[1:], first=2)
        b = agent([0, 1])
        buf.seek(0)
        b.load_state_dict(torch.load(buf, weights_only=True))
        torch.manual_seed(21)
        steps(b, batches[1:], first=2)
        _equal_states(b.state_dict(), a.state_dict(), "the agent after a resume")

    return {name: _outcome(fn) for name, fn in (("population", population), ("host_reads", host_reads),
                                                  ("resume", resume))}


def _equal_states(a, b, what: str, path: str = "") -> None:
    if isinstance(b, torch.Tensor):
        if not torch.equal(a, b):
            raise AssertionError(f"{what}: {path or 'state'} differs")
    elif isinstance(b, dict):
        for k in b:
            _equal_states(a[k], b[k], what, f"{path}.{k}" if path else str(k))
    elif isinstance(b, (list, tuple)):
        for i, (x, y) in enumerate(zip(a, b)):
            _equal_states(x, y, what, f"{path}[{i}]")


def _outcome(fn) -> str:
    try:
        fn()
    except AssertionError as exc:
        return f"fail: {exc}"
    except Exception as exc:  # the plugin's own code raised: that rule does not hold
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return f"fail: {type(exc).__name__}: {exc} (at {where.filename}:{where.lineno})"
    return "pass"


def run_check(name: str, params: tuple = ()) -> tuple[str, dict[str, str]]:
    """Check the plugin ``name`` (a rollout or an agent plugin; ``params``: (key, value) pairs, else its
    defaults) and record the outcome. Returns (kind, rule -> outcome)."""
    kinds = [k for k in plugins.GROUPS if any(p.name == name for p in plugins.declared(k))]
    if not kinds:
        raise OceanBenchError(f"no installed plugin is named {name!r}; see `ocean-bench plugins`")
    if len(kinds) > 1:
        raise OceanBenchError(f"{name!r} names both a rollout and an agent plugin; rename one")
    kind = kinds[0]
    plugin = find_plugin(kind, name)
    cls = plugins.load(plugin)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # bit-for-bit comparisons: a matmul's split of its sums depends on the threads
    try:
        if kind == "rollout":
            outcome = check_rollout(RolloutConfig(strategy=name, estimator="max_pairwise_diff", params=params),
                                    cls)
        else:
            outcome = check_agent(AgentConfig(algo=name, params=params))
    finally:
        torch.set_num_threads(threads)
    status = read_status()
    status[f"{kind}:{name}"] = {"identity": plugin.identity, "source_sha256": plugins.source_digest(cls),
                                "rules": outcome, "checked": time.time()}
    write_atomic(status_path(), lambda tmp: tmp.write_text(json.dumps(status, indent=1, sort_keys=True)))
    return kind, outcome
