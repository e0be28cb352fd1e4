"""Throughput measured on this machine: ``ocean-bench bench`` and the cost estimate of
``run suite --dry-run``. ``bench`` keeps its rates (with the date, thread count and load) in the cache;
a dry run uses them, and measures only when none are kept, so its estimate does not follow the load of
the moment."""

from __future__ import annotations

import contextlib
import json
import math
import os
import statistics
import time
from collections.abc import Callable
from contextvars import ContextVar
from functools import cache
from pathlib import Path

import torch

from ocean_bench import write_atomic
from ocean_bench.config import RunSpec
from ocean_bench.data.dataset import cache_dir
from ocean_bench.rng import SeedGenerators

#: what :func:`measured_rates` returns
RATE_KEYS = ("sac_steps_per_s", "sac_bf16_steps_per_s", "combo_steps_per_s", "combo_bf16_steps_per_s",
             "cql_steps_per_s", "td3bc_steps_per_s", "iql_steps_per_s", "dynamics_steps_per_s",
             "dynamics_bf16_steps_per_s", "model_rows_per_s", "model_rows_bf16_per_s")


#: called after each item a measurement has timed (a dry run's progress bar); None: nothing is told
_item_timed: ContextVar[Callable[[], None] | None] = ContextVar("item_timed", default=None)
#: the items of a measurement: those of the first population size, those of each further one (the
#: dynamics items are measured once per device)
ITEMS_FIRST, ITEMS_MORE = len(RATE_KEYS), len(RATE_KEYS) - 4


@contextlib.contextmanager
def telling(callback: Callable[[], None]):
    """Within it, ``callback()`` after each item a measurement in this thread has timed."""
    token = _item_timed.set(callback)
    try:
        yield
    finally:
        _item_timed.reset(token)


def _rate(fn: Callable[[], object], seconds: float, device: str, windows: int = 5) -> float:
    """Calls per second of ``fn``: the median over ``windows`` windows that share about ``seconds``
    (after one warm-up call), so that a short slow phase of a shared machine does not decide it. A call
    slower than a window (bf16 on a CPU without native bf16 matmuls: 30 s for 20,000 model rows) is
    measured in one window after the warm-up instead, so that measuring costs two calls, not ``windows + 1``."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    window = seconds / windows
    t = time.perf_counter()
    fn()
    sync()
    slow = time.perf_counter() - t >= window  # one call fills a window: one window decides
    rates = []
    for _ in range(1 if slow else windows):
        sync()
        t, n = time.perf_counter(), 0
        while n == 0 or time.perf_counter() - t < window:
            fn()
            n += 1
        sync()
        rates.append(n / (time.perf_counter() - t))
    if (told := _item_timed.get()) is not None:
        told()
    return statistics.median(rates)


@cache
def measured_rates(device: str = "cpu", seconds: float = 0.7, obs_dim: int = 17, act_dim: int = 6,
                   population: int = 1) -> dict[str, float]:
    """Walker2d sizes, batch 256 per seed, a population of ``population`` seeds: SAC and COMBO
    population updates/s, dynamics training steps/s (7 members), model rows/s of one step with
    uncertainty (20,000 rows); each also with its opt-in bf16 matmuls (``*_bf16``); and the model-free
    baselines' population updates/s (CQL, TD3+BC, IQL; fp32). Seed-steps/s = updates/s x population.
    The dynamics items do not depend on the population: they are measured once per device."""
    return {**_agent_rates(device, seconds, obs_dim, act_dim, population),
            **_model_rates(device, seconds, obs_dim, act_dim)}


def _agent_rates(device: str, seconds: float, obs_dim: int, act_dim: int, population: int) -> dict[str, float]:
    from ocean_bench.agents.combo import COMBO
    from ocean_bench.agents.cql import CQL
    from ocean_bench.agents.iql import IQL
    from ocean_bench.agents.sac import SAC
    from ocean_bench.agents.td3bc import TD3BC
    from ocean_bench.config import AgentConfig

    torch.manual_seed(0)
    b = 256
    P = population
    batch = {"observations": torch.randn(P, b, obs_dim), "actions": torch.rand(P, b, act_dim) * 2 - 1,
             "rewards": torch.randn(P, b), "next_observations": torch.randn(P, b, obs_dim),
             "terminals": torch.zeros(P, b)}
    batch = {k: v.to(device) for k, v in batch.items()}
    seeds = list(range(P))
    sac = SAC(AgentConfig(), obs_dim, act_dim, device, seeds=seeds)
    sac_bf16 = SAC(AgentConfig(precision="bf16"), obs_dim, act_dim, device, seeds=seeds)
    combo = COMBO(AgentConfig(algo="combo"), obs_dim, act_dim, cql_weight=1.0, real_ratio=0.5, device=device,
                  seeds=seeds)
    combo_bf16 = COMBO(AgentConfig(algo="combo", precision="bf16"), obs_dim, act_dim, cql_weight=1.0,
                       real_ratio=0.5, device=device, seeds=seeds)
    cql = CQL(AgentConfig(algo="cql"), obs_dim, act_dim, cql_weight=5.0, device=device, seeds=seeds)
    td3bc = TD3BC(AgentConfig(algo="td3bc"), obs_dim, act_dim, device, seeds=seeds)
    iql = IQL(AgentConfig(algo="iql"), obs_dim, act_dim, device, seeds=seeds)
    steps = iter(range(1, 1 << 62))

    def td3bc_update():
        td3bc.set_step(next(steps), 0)  # actor steps every policy_freq updates, as in training
        return td3bc.update(batch)

    return {
        "sac_steps_per_s": _rate(lambda: sac.update(batch), seconds, device),
        "sac_bf16_steps_per_s": _rate(lambda: sac_bf16.update(batch), seconds, device),
        "combo_steps_per_s": _rate(lambda: combo.update(batch), seconds, device),
        "combo_bf16_steps_per_s": _rate(lambda: combo_bf16.update(batch), seconds, device),
        "cql_steps_per_s": _rate(lambda: cql.update(batch), seconds, device),
        "td3bc_steps_per_s": _rate(td3bc_update, seconds, device),
        "iql_steps_per_s": _rate(lambda: iql.update(batch), seconds, device),
    }


@cache
def _model_rates(device: str, seconds: float, obs_dim: int, act_dim: int) -> dict[str, float]:
    from ocean_bench.config import DynamicsConfig
    from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
    from ocean_bench.dynamics.train import make_optimizer, train_step
    from ocean_bench.envs import termination_fn

    torch.manual_seed(0)
    b = 256
    cfg = DynamicsConfig()
    ens = EnsembleDynamics(obs_dim, act_dim, cfg).to(device)
    opt = make_optimizer(ens)
    ens_bf16 = EnsembleDynamics(obs_dim, act_dim, DynamicsConfig(precision="bf16")).to(device)
    opt_bf16 = make_optimizer(ens_bf16)
    x = torch.randn(cfg.num_members, b, obs_dim + act_dim, device=device)
    y = torch.randn(cfg.num_members, b, obs_dim + 1, device=device)

    model = DynamicsModel(ens, termination_fn("walker2d"))
    model_bf16 = DynamicsModel(ens, termination_fn("walker2d"), precision="bf16")
    rows = 20_000
    obs, act = torch.randn(rows, obs_dim, device=device), torch.rand(rows, act_dim, device=device)
    rng = SeedGenerators([0], device)
    member, noise = model.random_members(rng, rows)[0], rng.randn(rows, obs_dim + 1)[0]
    return {
        "dynamics_steps_per_s": _rate(lambda: train_step(ens, opt, x, y), seconds, device),
        "dynamics_bf16_steps_per_s": _rate(lambda: train_step(ens_bf16, opt_bf16, x, y), seconds, device),
        "model_rows_per_s": rows * _rate(lambda: model.step(obs, act, member, ("max_aleatoric",), noise), seconds,
                                         device),
        "model_rows_bf16_per_s": rows * _rate(lambda: model_bf16.step(obs, act, member, ("max_aleatoric",), noise),
                                              seconds, device),
    }


#: a load average per core at or above which a measurement is said to have been taken on a busy machine
HIGH_LOAD = 0.5


def load_per_core() -> float:
    """The 1-minute load average divided by the cores (0 where the OS has none)."""
    try:
        return os.getloadavg()[0] / (os.cpu_count() or 1)
    except OSError:
        return 0.0


def rates_path() -> Path:
    """Where ``ocean-bench bench`` keeps its rates: ``<cache>/rates.json``."""
    return cache_dir() / "rates.json"


def _rates_key(device: str, population: int, numerics: str = "default", threads: int | None = None) -> str:
    """Kept rates belong to one device, population, thread count (default: this process's), CPU model, torch
    version and numeric path."""
    from ocean_bench.numerics import label
    from ocean_bench.record import cpu_model

    path = "" if numerics == "default" else f"|numerics={label(numerics)}"
    threads = torch.get_num_threads() if threads is None else threads
    return f"{device}|P={population}|threads={threads}|{cpu_model()}|torch {torch.__version__}{path}"


def _read_kept() -> tuple[dict, str | None]:
    """The kept rates and what is wrong with their file: ({}, None) when there is none, ({}, reason)
    when it cannot be read or is no JSON object (the next ``bench`` rewrites it)."""
    path = rates_path()
    try:
        kept = json.loads(path.read_text())
    except FileNotFoundError:
        return {}, None
    except OSError as exc:
        return {}, f"the kept rates file {path} cannot be read ({exc.strerror or type(exc).__name__})"
    except ValueError:
        return {}, f"the kept rates file {path} is damaged (not JSON)"
    if not isinstance(kept, dict):
        return {}, f"the kept rates file {path} is damaged (a JSON {type(kept).__name__}, not an object)"
    return kept, None


def keep_rates(device: str, population: int, rates: dict[str, float], load: float, numerics: str = "default",
               threads: int | None = None) -> Path:
    """Keep ``rates`` (measured now on ``numerics`` at ``threads`` torch threads, default this process's, at
    ``load`` per core) for later dry runs. Raises OSError when the file cannot be written (a read-only cache,
    a folder in its place)."""
    kept = _read_kept()[0]
    threads = torch.get_num_threads() if threads is None else threads
    kept[_rates_key(device, population, numerics, threads)] = {
        "rates": rates, "measured": time.strftime("%Y-%m-%d %H:%M"), "torch_threads": threads, "load_per_core": load}
    write_atomic(rates_path(), lambda tmp: tmp.write_text(json.dumps(kept, indent=2, sort_keys=True)))
    return rates_path()


def _valid(entry) -> dict | None:
    """``entry`` with float rates when it is a full set of finite positive rates, else None."""
    try:
        rates = {k: float(v) for k, v in entry["rates"].items()}
        ok = set(RATE_KEYS) <= set(rates) and all(math.isfinite(v) and v > 0 for v in rates.values())
        return {**entry, "rates": rates} if ok else None
    except (TypeError, KeyError, AttributeError, ValueError):
        return None


def kept_rates(device: str, population: int, numerics: str = "default") -> dict | None:
    """The entry ``bench`` kept for this device, population, thread count, CPU, torch and numeric path; None
    if none is kept or it is not a full set of positive rates."""
    return _valid(_read_kept()[0].get(_rates_key(device, population, numerics)))


def kept_problem(device: str, population: int, numerics: str = "default") -> str | None:
    """Why no rates are kept for this device, population and numeric path although a file or an entry is
    there (damaged file, damaged entry), else None."""
    kept, problem = _read_kept()
    if problem:
        return problem
    key = _rates_key(device, population, numerics)
    if key in kept and _valid(kept[key]) is None:
        return f"the entry for P = {population} in the kept rates file {rates_path()} is damaged (not a full set of " \
               "finite positive rates)"
    return None


def _per_seed(key: str) -> bool:
    """Whether rate ``key`` counts population updates (seed-steps are it x P) rather than model work."""
    return key.endswith("_steps_per_s") and not key.startswith("dynamics")


def scaled_rates(device: str, population: int, numerics: str = "default") -> tuple[dict[str, float], str] | None:
    """Rates for ``population`` from those kept for other population sizes (same device, threads, CPU,
    torch, numeric path), and a line that says so: seed-step throughput (a rate x P) interpolated linearly
    in P between the nearest kept sizes below and above, the nearest one's beyond them; model work taken as
    kept. None when none is kept."""
    rest = _rates_key(device, 1, numerics).split("|", 2)[2]  # threads, CPU, torch, numeric path
    kept = {}
    for key, entry in _read_kept()[0].items():
        parts = key.split("|", 2)
        if (len(parts) == 3 and parts[0] == device and parts[2] == rest and parts[1].startswith("P=")
                and parts[1][2:].isdigit() and _valid(entry) is not None):
            kept[int(parts[1][2:])] = _valid(entry)
    if not kept:
        return None
    below = max((p for p in kept if p < population), default=None)
    above = min((p for p in kept if p > population), default=None)
    lo, hi = below or above, above or below
    w = 0.0 if lo == hi else (population - lo) / (hi - lo)
    out = {}
    for k in RATE_KEYS:
        a, b = kept[lo]["rates"][k], kept[hi]["rates"][k]
        if _per_seed(k):
            out[k] = ((1 - w) * a * lo + w * b * hi) / population
        else:
            out[k] = (1 - w) * a + w * b
    sizes = " and ".join(f"P = {p}" for p in sorted({lo, hi}))
    how = "interpolated linearly in P" if lo != hi else "taken as the same seed-steps/s"
    return out, (f"rates scaled from those `ocean-bench bench` kept for {sizes} on {kept[lo]['measured']} "
                 f"(seed-step throughput {how})")


def measured_rates_on(numerics: str, device: str = "cpu", seconds: float = 0.7, population: int = 1) -> dict:
    """:func:`measured_rates` on the numeric path ``numerics``: here for ``default``; for ``portable`` here
    when this process is portable, else in a portable child process (:func:`ocean_bench.numerics.call_portable`,
    at its one thread)."""
    from ocean_bench.numerics import call_portable

    if numerics == "default":
        return measured_rates(device, seconds, population=population)
    return call_portable(_measured_rates_portable, device, seconds, population)


def _measured_rates_portable(device: str, seconds: float, population: int, progress=None) -> dict:
    return measured_rates(device, seconds, population=population)


def rates_for_estimate(device: str = "cpu", population: int = 1,
                       numerics: str = "default") -> tuple[dict[str, float], str]:
    """The rates a cost estimate uses and a line saying where they came from: those ``bench`` kept for the
    runs' numeric path ``numerics`` (or scaled from other kept population sizes), else measured now on this
    process's path (not kept: a dry run may run on a busy machine), flagged when the load was high or the
    path is not the runs'."""
    from ocean_bench.numerics import current

    entry = kept_rates(device, population, numerics)
    if entry is not None:
        return entry["rates"], (f"rates kept by `ocean-bench bench` on {entry['measured']} at "
                                f"{entry['torch_threads']} torch threads, load {entry['load_per_core']:.2f} per core"
                                + ("" if numerics == "default" else f", {numerics} numerics"))
    problem = kept_problem(device, population, numerics)
    scaled = scaled_rates(device, population, numerics) if problem is None else None
    if scaled is not None:
        return scaled
    before = load_per_core()
    rates = measured_rates(device, population=population)
    load = max(before, load_per_core())
    why = (f"{problem}: ignored; `ocean-bench bench` rewrites it" if problem else
           "none kept: `ocean-bench bench` on an idle machine keeps them")
    line = f"rates measured now at {torch.get_num_threads()} torch threads ({why})"
    if numerics != current():
        line += (f"; on the {current()} numeric path, not the runs' {numerics} (`ocean-bench bench` keeps both "
                 "paths' rates)")
    if load >= HIGH_LOAD:
        line += f"; the load was high ({load:.2f} per core), so the estimate is too high"
    return rates, line


#: OfflineRL-Kit's throughput on a 2-core CPU of this kind (issue 10's reference measurements)
REFERENCE = {"sac_steps_per_s": 95.0, "dynamics_steps_per_s": 62.0, "model_rows_per_s": 18_000.0}


def estimate_seconds(spec: RunSpec, population: int = 1, device: str = "cpu",
                     rates: dict[str, float] | None = None) -> float:
    """The run's share of a population of ``population`` seeds trained together on ``device``:
    gradient steps at the measured population update rate of the run's algorithm, divided by the
    population (RAMBO: SAC's, plus its adversarial model steps at the dynamics rate), plus the model
    rows of every refill (every slot of every step: rollouts compute all B x h rows, so early
    terminations save nothing) at the rates of the run's precisions. A model-free baseline: its
    gradient steps only (its own rate, fp32). ``rates``: default :func:`rates_for_estimate`'s."""
    from ocean_bench.config import MODEL_FREE, base_algo
    from ocean_bench.rollout import strategy_class
    from ocean_bench.train import resolved_settings

    rates = rates if rates is not None else rates_for_estimate(device, population)[0]
    if spec.agent.algo in MODEL_FREE:
        return spec.total_steps / rates[f"{spec.agent.algo}_steps_per_s"] / population
    settings = resolved_settings(spec)
    bf16 = "_bf16" if spec.agent.precision == "bf16" else ""
    algo = base_algo(spec.agent.algo)  # an agent plugin: the rate of the algorithm it is ``like``
    step_rate = rates[f"combo{bf16}_steps_per_s" if algo == "combo" else f"sac{bf16}_steps_per_s"]
    seconds = spec.total_steps / step_rate / population
    if algo == "rambo":
        dyn_rate = rates["dynamics_bf16_steps_per_s" if spec.dynamics.precision == "bf16" else "dynamics_steps_per_s"]
        seconds += spec.total_steps / spec.agent.adv_update_freq * spec.agent.adv_steps / dyn_rate
    refills = spec.total_steps / settings["rollout_freq"]
    rows_per_state = strategy_class(spec.rollout.strategy).rows_per_state(spec.rollout)
    rows = refills * spec.agent.rollout_batch_size * settings["rollout_length"] * rows_per_state
    row_rate = rates["model_rows_bf16_per_s" if spec.rollout.model_precision == "bf16" else "model_rows_per_s"]
    return seconds + rows / row_rate
