"""The offline RL loop, the same for every base agent and rollout strategy.

Every ``rollout_freq`` gradient steps the model buffer is refilled by the rollout strategy from
``rollout_batch_size`` dataset states; each gradient step mixes ``real_ratio`` real and the rest
model transitions; every ``eval_every`` steps the deterministic policy is evaluated. The seeds of one
cell train together as a population (:func:`run_population`): one batched agent, one shared dynamics
model, each seed's random draws from its own generators, each seed's rows and files its own. The model-free
baselines (``MODEL_FREE``) run the same loop without a dynamics model: no ensemble is trained or
loaded, nothing is rolled out, every batch is drawn from the dataset.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import socket
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import ocean_bench
from ocean_bench import NoSpace, OceanBenchError, inside, numerics, torch_save_atomic
from ocean_bench.agents import make_agent
from ocean_bench.allocator import keep_freed_memory
from ocean_bench.buffer import ReplayBuffer
from ocean_bench.config import (
    AGENT_RESOLVED,
    CQL_WEIGHT,
    MODEL_FREE,
    RunSpec,
    base_algo,
    population_key,
    resolve_agent,
    resolve_dynamics,
)
from ocean_bench.data import load_dataset
from ocean_bench.data.tasks import get_task, task_hparams
from ocean_bench.dynamics.ensemble import DynamicsModel
from ocean_bench.dynamics.train import get_ensemble
from ocean_bench.envs import eval_env_spec, termination_fn
from ocean_bench.evaluate import EnvPool, evaluate
from ocean_bench.population import member_state, merge_states
from ocean_bench.record import COLUMNS, compute_record
from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout import make_rollout
from ocean_bench.store import (
    StoreWriteError,
    check_writable,
    previous_manifest,
    write_manifest,
    write_rollouts,
    write_run,
    write_samples,
)

LOSS_KEYS = ("actor_loss", "critic_loss", "alpha", "q_mean")
#: per-step diagnostics only some agents return (COMBO's conservative gap and its multiplier); NaN otherwise
EXTRA_LOSS_KEYS = ("cql_gap", "cql_alpha")
#: per-model-update diagnostics from ``agent.diagnostics()`` (RAMBO's adversarial update); NaN otherwise
DIAGNOSTIC_KEYS = ("adv_loss", "nll_loss")
ROLLOUT_KEYS = ("transitions", "frac_explored", "frac_truncated", "mean_length", "u_policy_q10", "u_policy_q50",
                "u_policy_q90", "u_stored_q10", "u_stored_q50", "u_stored_q90", "u_max")


class RunDiverged(OceanBenchError):
    pass


#: the summed losses are checked for NaN/inf every this many steps (one host sync each time, not one per
#: step): a sum is non-finite as soon as one step's loss was, so a diverged seed stops within this many steps
FINITE_CHECK_EVERY = 100


def resolved_settings(spec: RunSpec) -> dict:
    """The values a spec leaves as None: per-task ones from OfflineRL-Kit's table
    (``rollout_length`` and the algorithm's coefficient), per-algorithm loop and SAC defaults
    (:func:`~ocean_bench.config.resolve_agent`) and the algorithm's dynamics training settings.
    A model-free algorithm has rollout length 0 (nothing is rolled out) and no dynamics settings."""
    a = resolve_agent(spec.agent)
    if a.algo in MODEL_FREE:
        settings = {k: getattr(a, k) for k in AGENT_RESOLVED} | {"rollout_length": 0}
        if a.algo == "cql":
            settings["cql_weight"] = a.cql_weight if a.cql_weight is not None else CQL_WEIGHT
        return settings
    hp = task_hparams(spec.data.task)
    settings = {"hparams_from": hp.source_task, **{k: getattr(a, k) for k in AGENT_RESOLVED}}
    dyn = resolve_dynamics(spec.dynamics, a.algo)
    settings["dynamics"] = {k: getattr(dyn, k) for k in ("lr", "holdout_ratio", "logvar_loss_coef", "patience")}
    algo = base_algo(a.algo)  # an agent plugin takes the per-task values of the algorithm it is ``like``
    if algo == "mopo":
        settings["rollout_length"] = a.rollout_length if a.rollout_length is not None else hp.mopo_rollout_length
        settings["penalty_coef"] = a.penalty_coef if a.penalty_coef is not None else hp.mopo_penalty_coef
    if algo == "combo":
        settings["rollout_length"] = a.rollout_length if a.rollout_length is not None else hp.combo_rollout_length
        settings["cql_weight"] = a.cql_weight if a.cql_weight is not None else hp.combo_cql_weight
    if algo == "rambo":
        settings["rollout_length"] = a.rollout_length if a.rollout_length is not None else hp.rambo_rollout_length
        settings["adv_weight"] = a.adv_weight if a.adv_weight is not None else hp.rambo_adv_weight
    return settings


def versions() -> dict:
    import gymnasium
    import mujoco

    return {"ocean_bench": ocean_bench.__version__, "torch": torch.__version__, "gymnasium": gymnasium.__version__,
            "mujoco": mujoco.__version__, "numpy": np.__version__, "pandas": pd.__version__,
            "python": platform.python_version()}


def git_sha() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def base_manifest(spec: RunSpec, previous: dict | None = None) -> dict:
    """A starting run's manifest. ``record``: what its numbers depend on beyond the config
    (:func:`ocean_bench.record.compute_record`). ``previous``: the manifest this run had before (it
    resumes, or is trained again); its ``record`` and ``population`` are kept beside the new ones."""
    man = {"run_id": spec.run_id, "suite": spec.suite, "config": spec.to_dict(), "config_hash": spec.config_hash,
           "versions": versions(), "git_sha": git_sha(), "host": socket.gethostname(), "status": "running",
           "error": None, "started": time.time(), "record": compute_record(spec.device)}
    if used := plugin_record(spec):
        man["plugins"] = used
    if previous and previous.get("record"):
        man["previous_record"] = previous["record"]
        man["previous_population"] = previous.get("population")
    return man


def plugin_record(spec: RunSpec) -> dict:
    """The plugins a run uses, kind -> name, distribution, version, parameters and the sha256 of the
    plugin module's source (:func:`ocean_bench.plugins.source_digest`); {} for a built-in run."""
    from ocean_bench import plugins
    from ocean_bench.config import find_plugin

    out = {}
    for kind, cfg, name in (("rollout", spec.rollout, spec.rollout.strategy), ("agent", spec.agent, spec.agent.algo)):
        if cfg.plugin:
            p = find_plugin(kind, name)
            out[kind] = {"name": name, "dist": p.dist, "version": p.version, "params": dict(cfg.params),
                         "source_sha256": plugins.source_digest(plugins.load(p))}
    return out


def checkpoint_path(root: Path, spec: RunSpec) -> Path:
    return inside(Path(root), spec.suite, "_checkpoints", f"{spec.run_id}.pt")


#: the memory a population's model buffers may take (fp32 rows of every seed together)
POPULATION_MEMORY_BYTES = 8 * 2**30
MAX_POPULATION = 64


def max_population(spec: RunSpec) -> int:
    """The most seeds ``spec`` may train with in one process: 1 for RAMBO (its adversarial update
    changes the dynamics model of one seed) and for seeds with their own dynamics model
    (``dynamics.share_across_seeds`` false); else as many as whose model buffers fit
    ``POPULATION_MEMORY_BYTES``."""
    own_model = spec.agent.algo not in MODEL_FREE and not spec.dynamics.share_across_seeds
    if base_algo(spec.agent.algo) == "rambo" or own_model:
        return 1
    if spec.agent.algo in MODEL_FREE:
        return MAX_POPULATION
    settings, task = resolved_settings(spec), get_task(spec.data.task)
    rows = spec.agent.rollout_batch_size * settings["rollout_length"] * settings["model_retain_rollouts"]
    row_bytes = 4 * (2 * task.obs_dim + task.act_dim + 2)
    return max(1, min(MAX_POPULATION, POPULATION_MEMORY_BYTES // max(1, rows * row_bytes)))


def run(spec: RunSpec, results_root: Path, progress: Callable[[str, int, int], None] | None = None) -> pd.DataFrame:
    """Train one run end to end (a population of one) and write its Parquet file and manifest.
    Returns its rows; raises what made it fail (the manifest says failed)."""
    cb = None if progress is None else (lambda s, phase, done, total: progress(phase, done, total))
    out = run_population([spec], results_root, cb)[spec.run_id]
    if isinstance(out, BaseException):
        raise out
    return out


def run_population(specs: list[RunSpec], results_root: Path,
                   progress: Callable[[RunSpec, str, int, int], None] | None = None,
                   placement: dict | None = None) -> dict:
    """Train ``specs`` -- seeds of one cell (equal :func:`~ocean_bench.config.population_key`) -- as one
    population in this process, and write each seed's Parquet file and manifest as a run of its own.

    Returns run_id -> its rows (DataFrame), or the exception that failed that seed (a seed that
    diverges fails alone; its companions go on). An error of the whole population (bad data, an
    interrupt) marks every seed failed and is raised. Resumes from the seeds'
    ``<root>/<suite>/_checkpoints/<run_id>.pt`` when every seed has one at the same step (the
    numbers are then the same as without the interruption). ``progress(spec, phase, done, total)``
    is called for every seed as work advances (phase: data, dynamics, train). ``placement``: where a
    scheduler put the population (a Ray task's node and GPUs), kept in each manifest."""
    specs = sorted(specs, key=lambda s: s.seed)
    if len({population_key(s) for s in specs}) != 1 or len({s.seed for s in specs}) != len(specs):
        raise OceanBenchError("a population is seeds of one cell: the specs must differ in their seed only")
    numerics.apply(specs[0].numerics)  # a portable run never trains on another path
    check_writable(results_root, specs[0].suite)
    keep_freed_memory()  # rollouts' large temporaries are reused, not mapped anew at every model step
    manifests = {}
    for spec in specs:
        previous = previous_manifest(results_root, spec.suite, spec.run_id)
        manifests[spec.run_id] = base_manifest(spec, previous) | {"pid": os.getpid(),
                                                                  "population": [s.seed for s in specs]}
        if placement:
            manifests[spec.run_id]["placement"] = placement
        write_manifest(results_root, spec.suite, spec.run_id, manifests[spec.run_id])
    ckpts = [checkpoint_path(results_root, s) for s in specs]
    try:
        by_seed: dict[int, tuple] = {}
        for group, paths, states in _checkpoint_groups(specs, ckpts):
            by_seed.update(zip((s.seed for s in group), _train(group, progress, paths, states)))
        outcomes = [by_seed[s.seed] for s in specs]
    except BaseException as exc:
        for spec in specs:
            _write_failed(results_root, spec, manifests[spec.run_id], exc)
        raise
    results: dict = {}
    for spec, ckpt, (df, extra) in zip(specs, ckpts, outcomes):
        man = manifests[spec.run_id]
        if isinstance(df, BaseException):
            _write_failed(results_root, spec, man, df)
            results[spec.run_id] = df
            continue
        try:
            write_samples(results_root, spec.suite, spec.run_id, extra.pop("samples"))
            if (figure := extra.pop("figure")) is not None:
                write_rollouts(results_root, spec.suite, spec.run_id, figure)
            write_run(results_root, spec.suite, spec.run_id, df)  # the Parquet first, then the manifest says done
        except BaseException as exc:
            _write_failed(results_root, spec, man, exc)
            raise
        man.update(status="done", finished=time.time(), **extra)
        write_manifest(results_root, spec.suite, spec.run_id, man)
        ckpt.unlink(missing_ok=True)
        results[spec.run_id] = df
    return results


#: the frames of a failure's traceback a manifest keeps (the innermost)
TRACEBACK_FRAMES = 8


def _write_failed(root: Path, spec: RunSpec, manifest: dict, exc: BaseException) -> None:
    """The run's manifest says ``failed`` with ``exc``, or ``interrupted`` when ``exc`` is an interruption
    (Ctrl-C, or SIGTERM turned into one): no code failed, and the run resumes from its checkpoint."""
    if isinstance(exc, KeyboardInterrupt):
        how = str(exc) or "Ctrl-C"
        manifest.update(status="interrupted", error=f"interrupted ({how}); rerun to resume", finished=time.time())
    else:  # the last frames too (file:line), for a bug in a plugin or in ocean-bench: `status --errors`
        line = str(exc) if isinstance(exc, OceanBenchError) else f"{type(exc).__name__}: {exc}"  # ours: one line
        manifest.update(status="failed", error=line, finished=time.time(),
                        traceback="".join(traceback.format_exception(exc, limit=-TRACEBACK_FRAMES)))
    try:
        write_manifest(root, spec.suite, spec.run_id, manifest)
    except StoreWriteError:
        pass  # the first error is the one to see; the manifest stays "running" (then "interrupted")


def _save_checkpoints(paths: list[Path], step: int, rows: list[list[dict]], elapsed: float, agent, model,
                      fake: ReplayBuffer, data_rng: SeedGenerators, timing: dict, u_max,
                      failed: list[str | None]) -> None:
    """Every seed's own checkpoint (``paths[p]``: its slice of the population's state): everything
    needed to continue bit-for-bit, tensors and plain values only (weights_only loads). The
    population's state is taken once. ``model`` None: a model-free run."""
    P = len(paths)
    agent_state, fake_state, rng_states = agent.state_dict(), fake.state_dict(), data_rng.get_state()
    ensemble = model.ensemble.state_dict() if model is not None else {}
    u_max = u_max if u_max is not None else torch.tensor(math.nan)
    for p, path in enumerate(paths):
        blob = {"step": step, "rows": json.dumps(rows[p]), "elapsed": elapsed, "timing": json.dumps(timing),
                "agent": member_state(agent_state, p, P), "ensemble": ensemble,
                "fake": member_state(fake_state, p, P), "data_rng": rng_states[p], "u_max": u_max,
                "failed": json.dumps(failed[p])}
        torch_save_atomic(blob, path)


def _nbytes(state) -> int:
    """Bytes of the tensors in a nested state (dicts, lists, tensors, plain values)."""
    if isinstance(state, torch.Tensor):
        return state.nelement() * state.element_size()
    if isinstance(state, dict):
        return sum(_nbytes(v) for v in state.values())
    if isinstance(state, list | tuple):
        return sum(_nbytes(v) for v in state)
    return 0


def check_checkpoint_space(paths: list[Path], agent, model, fake: ReplayBuffer) -> None:
    """One line before the first step when the checkpoints' disk cannot take them. Their size is known
    now: the population's state, its model buffer allocated whole, and the dynamics model in every
    seed's file (``model`` None: model-free). Each file's new copy is written beside its old one."""
    P = len(paths)
    per_seed = ((_nbytes(agent.state_dict()) + _nbytes(fake.state_dict())) // P
                + (_nbytes(model.ensemble.state_dict()) if model is not None else 0) + 2**20)  # + its plain values
    on_disk = sum(p.stat().st_size for p in paths if p.exists())
    need = max(P * per_seed - on_disk, per_seed)
    free = shutil.disk_usage(paths[0].parent).free
    if free < need:
        raise NoSpace(f"no space left on device for the checkpoints in {paths[0].parent}: {P} seed(s) need about "
                      f"{need / 2**20:.1f} MiB, {free / 2**20:.1f} MiB are free; free some, or pass another --results")


def _load_checkpoint(path: Path, dev: str) -> dict | None:
    if not path.exists():
        return None
    try:
        blob = torch.load(path, map_location=dev, weights_only=True)
        if "data_rng" not in blob:
            raise KeyError("data_rng")  # a checkpoint of an older layout
        return blob
    except Exception as exc:  # a torn or foreign file: say so and start over rather than guess
        print(f"warning: checkpoint {path} is unreadable ({type(exc).__name__}); starting the run from step 0",
              file=sys.stderr)
        return None


def _checkpoint_groups(specs: list[RunSpec], paths: list[Path]) -> list[tuple[list[RunSpec], list[Path], list | None]]:
    """The population split by where its seeds resume: (specs, checkpoint paths, their checkpoints) per
    step a seed's checkpoint is at, resumed in that order, then the seeds without a readable checkpoint
    (checkpoints None: from step 0). A seed's numbers do not depend on its companions, so one damaged or
    missing checkpoint restarts only its own seed."""
    groups: dict[int | None, list] = {}
    for spec, path in zip(specs, paths):
        state = _load_checkpoint(path, spec.device)
        groups.setdefault(None if state is None else int(state["step"]), []).append((spec, path, state))
    if len(groups) > 1:
        print("warning: the seeds' checkpoints are at different steps; "
              + "; ".join(f"seed{'s' * (len(g) > 1)} {', '.join(str(s.seed) for s, _, _ in g)} "
                          + (f"resume from step {step}" if step is not None else "start from step 0")
                          for step, g in sorted(groups.items(), key=lambda kv: -1 if kv[0] is None else kv[0])),
              file=sys.stderr)
    for step, group in groups.items():
        for spec, _, _ in group if step is not None else ():
            print(f"resumed {spec.run_id} from step {step}", flush=True)
    order = sorted(groups, key=lambda step: -1 if step is None else step, reverse=True)
    return [([s for s, _, _ in groups[k]], [p for _, p, _ in groups[k]],
             None if k is None else [st for _, _, st in groups[k]]) for k in order]


class _Population:
    """Per-seed bookkeeping of a population: rows, running loss sums, refill statistics, failures."""

    def __init__(self, specs: list[RunSpec]) -> None:
        self.specs = specs
        self.rows: list[list[dict]] = [[] for _ in specs]
        self.failed: list[str | None] = [None] * len(specs)
        self.reset()

    def reset(self) -> None:
        self.loss_sum: dict[str, torch.Tensor] = {}
        self.loss_n = 0
        self.refills: list[dict[str, torch.Tensor]] = []

    def add_losses(self, losses: dict) -> None:
        for k in (*LOSS_KEYS, *EXTRA_LOSS_KEYS):
            if k in losses:
                self.loss_sum[k] = self.loss_sum.get(k, 0.0) + losses[k]
        self.loss_n += 1

    def check_finite(self, step: int) -> None:
        """Marks failed every seed whose summed losses are no longer finite (one host sync)."""
        keys = [k for k in LOSS_KEYS if k in self.loss_sum]
        if not keys:
            return
        finite = torch.isfinite(torch.stack([self.loss_sum[k].float() for k in keys])).cpu()
        for p in range(len(self.specs)):
            if self.failed[p] is None and not bool(finite[:, p].all()):
                bad = [k for k, ok in zip(keys, finite[:, p].tolist()) if not ok]
                self.failed[p] = f"run {self.specs[p].run_id} diverged at step {step}: non-finite {', '.join(bad)}"

    def losses_now(self) -> list[dict[str, float]]:
        """Per seed: the mean of each loss since the last evaluation (NaN for keys the agent lacks)."""
        means = {k: (self.loss_sum[k] / self.loss_n).float().cpu().tolist() for k in self.loss_sum}
        return [{k: means[k][p] if k in means else math.nan for k in (*LOSS_KEYS, *EXTRA_LOSS_KEYS)}
                for p in range(len(self.specs))]

    def rollout_now(self) -> list[dict[str, float]]:
        """Per seed: each rollout statistic averaged over the refills since the last evaluation
        (ignoring NaN, e.g. quantiles of a refill that stored nothing)."""
        P = len(self.specs)
        if not self.refills:
            return [{k: math.nan for k in ROLLOUT_KEYS} for _ in range(P)]
        table = {k: torch.stack([r[k].float().expand(P) for r in self.refills]).nanmean(0).cpu().tolist()
                 for k in ROLLOUT_KEYS}
        return [{k: table[k][p] for k in ROLLOUT_KEYS} for p in range(P)]


def _train(specs: list[RunSpec], progress, ckpt_paths: list[Path], states: list[dict] | None = None) -> list[tuple]:
    """Train the population, from step 0 or (``states``: every seed's checkpoint, all at one step) from
    there; per seed (rows DataFrame, manifest extras) or (exception, None)."""
    t0 = time.perf_counter()
    spec = specs[0]  # every field but the seed is the same for all
    P, seeds, dev = len(specs), [s.seed for s in specs], spec.device

    def report(phase, done, total):
        if progress is not None:
            for s in specs:
                progress(s, phase, done, total)

    task = get_task(spec.data.task)
    settings = resolved_settings(spec)
    data_rng = SeedGenerators(seeds, dev)

    report("data", 0, 1)
    model_free = spec.agent.algo in MODEL_FREE
    dyn_cfg = None if model_free else resolve_dynamics(spec.dynamics, spec.agent.algo)
    ds = load_dataset(spec.data, rebuild=True)  # an unreadable cache file is generated again, under its lock
    # the dynamics holdout needs >= 1 row and so does its training split; a model-free run, 2 rows
    ds.check_trainable(2 if model_free else math.ceil(1 / dyn_cfg.holdout_ratio) + 1)
    if ds.meta.get("env_spec_problem"):
        raise OceanBenchError(f"Minari dataset {task.name}: {ds.meta['env_spec_problem']}; runs need the env "
                              f"that made the data")
    eval_env = eval_env_spec(task.name, ds.source, ds.meta.get("env_spec"))  # the env that made the data
    task = task.scored_with(ds.meta.get("score_reference"))  # a Minari dataset's own reference scores
    report("data", 1, 1)

    if model_free:
        model, strategy, dyn_record = None, None, None
    else:
        if not spec.dynamics.share_across_seeds and P > 1:
            raise OceanBenchError("seeds with their own dynamics model (share_across_seeds false) "
                                  "train one per process")
        model_seed = 0 if spec.dynamics.share_across_seeds else spec.seed
        ensemble, dyn_record = get_ensemble(
            ds, dyn_cfg, model_seed, task.obs_dim, task.act_dim, dev,
            progress=lambda epoch, mse: report("dynamics", epoch, spec.dynamics.max_epochs or 0))
        model = DynamicsModel(ensemble, termination_fn(task.env, spec.rollout.model_termination),
                              precision=spec.rollout.model_precision,
                              uncertainty_scope=spec.rollout.uncertainty_scope)

    agent = make_agent(spec.agent, task.obs_dim, task.act_dim, settings, dev, seeds=seeds)
    a = spec.agent
    if model_free:
        settings.update(agent.fit_dataset(ds))  # no RNG: the same on a fresh and a resumed start
        fake = ReplayBuffer(0, task.obs_dim, task.act_dim, dev, population=P)
    else:
        strategy = make_rollout(spec.rollout, settings["rollout_length"], agent.penalty_estimator)
        fake = ReplayBuffer(a.rollout_batch_size * settings["rollout_length"] * settings["model_retain_rollouts"],
                            task.obs_dim, task.act_dim, dev, population=P)
    real = ReplayBuffer.from_dataset(ds, dev)
    n_real = int(a.batch_size * settings["real_ratio"])
    n_fake = a.batch_size - n_real
    ckpt_every = spec.checkpoint_every or spec.eval_every

    pop = _Population(specs)
    timing = {"rollout_s": 0.0, "update_s": 0.0, "eval_s": 0.0}
    first_step, elapsed_before = 1, 0.0
    if states is not None:
        agent.load_state_dict(merge_states([s["agent"] for s in states]))
        if model is not None:
            model.ensemble.load_state_dict(states[0]["ensemble"])
        fake.load_state_dict(merge_states([s["fake"] for s in states]))
        pop.rows = [json.loads(s["rows"]) for s in states]
        pop.failed = [json.loads(s["failed"]) for s in states]
        timing = json.loads(states[0]["timing"])
        first_step, elapsed_before = states[0]["step"] + 1, states[0]["elapsed"]
        data_rng.set_state([s["data_rng"] for s in states])
    elif not model_free:
        agent.pretrain(real, data_rng)
    # u_max (Algorithm 1, line 3): from the trained model, once; a resumed run keeps the value it had
    # (the checkpoint's model may since have been changed by RAMBO's adversarial updates). Uses no RNG.
    dataset_sa = (real.data["observations"][0, :real.capacity], real.data["actions"][0, :real.capacity])
    if not model_free:
        if states is not None and not bool(torch.isnan(states[0]["u_max"]).all()):
            strategy.u_max = states[0]["u_max"]
        else:
            strategy.prepare(model, *dataset_sa)
    resumed_from = first_step - 1

    if ckpt_paths and spec.total_steps > ckpt_every:
        check_checkpoint_space(ckpt_paths, agent, model, fake)
    envs = EnvPool(eval_env)
    record = compute_record(dev)  # this process's: every row it evaluates carries it
    t_setup = time.perf_counter() - t0
    for step in range(first_step, spec.total_steps + 1):
        if not model_free and (step - 1) % settings["rollout_freq"] == 0:
            tr = time.perf_counter()
            start = real.sample(a.rollout_batch_size, data_rng)["observations"]
            trans, stats = strategy.rollout(start, agent.rollout_policy, model, data_rng)
            trans["rewards"] = agent.model_reward(trans["rewards"], trans["uncertainty"])
            fake.add(trans, trans["valid"])
            pop.refills.append(stats)
            timing["rollout_s"] += time.perf_counter() - tr
        tu = time.perf_counter()
        if model_free:
            batch = real.sample(a.batch_size, data_rng)
        else:
            rb, fb = real.sample(n_real, data_rng), fake.sample(n_fake, data_rng)
            batch = {k: torch.cat([rb[k], fb[k]], dim=1) for k in rb}
        agent.set_step(step, spec.total_steps)
        losses = agent.update(batch)
        if not model_free and agent.update_model(step, model, real, data_rng) and spec.rollout.refresh_u_max:
            # the model changed (RAMBO) and the run asks for u_max under the current model
            strategy.prepare(model, *dataset_sa)
        pop.add_losses(losses)
        if step % FINITE_CHECK_EVERY == 0:
            pop.check_finite(step)
            if all(pop.failed):
                break  # every seed diverged: nothing left to train
        timing["update_s"] += time.perf_counter() - tu
        final = step == spec.total_steps
        tail = in_tail(spec, step)
        if step % spec.eval_every == 0 or final or tail:
            _evaluate(specs, pop, agent, task, ds, eval_env, envs, step, final, tail, dyn_record, settings,
                      timing, elapsed_before + time.perf_counter() - t0, record)
            pop.reset()
            if ckpt_paths and not final and step % ckpt_every == 0:
                _save_checkpoints(ckpt_paths, step, pop.rows, elapsed_before + time.perf_counter() - t0, agent,
                                  model, fake, data_rng, timing, strategy.u_max if strategy is not None else None,
                                  pop.failed)
        report("train", step, spec.total_steps)
    envs.close()
    timing.update(setup_s=t_setup, total_s=elapsed_before + time.perf_counter() - t0)
    samples = state_samples(real, fake, data_rng, specs)
    figures = [None] * P
    if not model_free and spec.rollout.figure_horizon is not None:  # Figure 1, after everything else drew
        from ocean_bench.rollout.figure import figure_rollouts

        figures = figure_rollouts(spec.rollout, agent.rollout_policy, agent.penalty_estimator, model, *dataset_sa,
                                  lambda n, g: real.sample(n, g)["observations"], data_rng, [s.run_id for s in specs])
    out = []
    for p in range(P):
        if pop.failed[p] is not None:
            out.append((RunDiverged(pop.failed[p]), None))
            continue
        extra = {"samples": samples[p], "figure": figures[p],
                 "data": {"source": ds.source, "fingerprint": ds.fingerprint, "transitions": len(ds)},
                 "eval_env": {"id": eval_env.env_id, "model_file": eval_env.model_file, "kwargs": eval_env.kwargs},
                 "score_reference": {"reference": task.reference, "min": task.ref_min, "max": task.ref_max},
                 "dynamics": dyn_record, "settings": settings, "timing": timing, "resumed_from_step": resumed_from}
        out.append((pd.DataFrame(pop.rows[p]), extra))
    return out


def _evaluate(specs, pop: _Population, agent, task, ds, eval_env, envs, step: int, final: bool, tail: bool,
              dyn_record, settings, timing: dict, elapsed: float, record: dict) -> None:
    """Evaluate every seed's deterministic policy at once and append each seed's row (``record``: the
    compute record its columns carry)."""
    spec = specs[0]
    te = time.perf_counter()
    episodes = spec.final_eval_episodes if final else spec.eval_episodes
    evs = evaluate(lambda o: agent.act(o, deterministic=True), task, episodes,
                   seeds=[10_000 * (s.seed + 1) + step for s in specs], env=envs, device=spec.device)
    timing["eval_s"] += time.perf_counter() - te
    losses, rolls = pop.losses_now(), pop.rollout_now()
    diag = {k: v.float().expand(len(specs)).cpu().tolist() for k, v in agent.diagnostics().items()}
    for p, (s, ev) in enumerate(zip(specs, evs)):
        if pop.failed[p] is not None:
            continue
        lp = dict(losses[p])
        lp.update({k: diag[k][p] if k in diag else math.nan for k in DIAGNOSTIC_KEYS})
        bad = [k for k in LOSS_KEYS if k in pop.loss_sum and not math.isfinite(lp[k])]
        if bad or not math.isfinite(ev["return_mean"]):
            pop.failed[p] = f"run {s.run_id} diverged at step {step}: non-finite {', '.join(bad) or 'return'}"
            continue
        row = _row(s, ds, eval_env, step, final, episodes, ev, lp, rolls[p], dyn_record, elapsed, settings, task,
                   record)
        # Tables 3-4's statistic: tail evaluations of eval_episodes each; the final one's first
        # eval_episodes episodes (episode i is seeded seed + i, so they are a normal evaluation)
        tail_score = float(np.mean(ev["normalized_episodes"][:spec.eval_episodes]))
        pop.rows[p].append({**row, "tail": tail, "tail_score": tail_score if tail else math.nan})


def in_tail(spec: RunSpec, step: int) -> bool:
    """Whether ``step`` is one of the last ``spec.tail_evals`` evaluations, every ``tail_eval_every``
    (default ``eval_every``) steps, ending at the final step."""
    every = spec.tail_eval_every or spec.eval_every
    back = spec.total_steps - step
    return back >= 0 and back % every == 0 and back // every < spec.tail_evals


SAMPLE_ROWS = 2000


def state_samples(real: ReplayBuffer, fake: ReplayBuffer, rng: SeedGenerators,
                  specs: list[RunSpec]) -> list[pd.DataFrame]:
    """Per seed: SAMPLE_ROWS dataset states and SAMPLE_ROWS states of its final model buffer (the last
    ``model_retain_rollouts`` refills): columns run_id, kind ("dataset" | "model"), obs_0 .. obs_{D-1}."""
    draws = [("dataset", real.sample(SAMPLE_ROWS, rng)["observations"].cpu().numpy())]
    if fake.capacity > 0 and bool((fake.size > 0).all()):
        draws.append(("model", fake.sample(SAMPLE_ROWS, rng)["observations"].cpu().numpy()))
    out = []
    for p, spec in enumerate(specs):
        parts = []
        for kind, obs in draws:
            df = pd.DataFrame(obs[p], columns=[f"obs_{i}" for i in range(obs.shape[2])])
            df.insert(0, "kind", kind)
            df.insert(0, "run_id", spec.run_id)
            parts.append(df)
        out.append(pd.concat(parts, ignore_index=True))
    return out


def _row(spec: RunSpec, ds, eval_env, step, final, episodes, ev, losses, roll, dyn_record, wall, settings,
         task, record) -> dict:
    r = spec.rollout
    return {
        "run_id": spec.run_id, "suite": spec.suite, "task": spec.data.task, "algo": spec.algo_label,
        "rollout": spec.rollout_label, "n": r.n, "delta": str(r.delta), "u_T": str(r.u_T), "selection": r.selection,
        "estimator": r.estimator, "lam": float(r.lam), "noise_centre": r.noise_centre,
        "uncertainty_scope": r.uncertainty_scope, "seed": spec.seed, "profile": spec.profile,
        "config_hash": spec.config_hash, "data_source": ds.source, "data_fingerprint": ds.fingerprint,
        "eval_env_id": eval_env.env_id, "eval_model_file": eval_env.model_file,
        "score_reference": task.reference, "score_ref_min": task.ref_min, "score_ref_max": task.ref_max,
        "rollout_length": settings["rollout_length"], "penalty_coef": settings.get("penalty_coef", math.nan),
        "cql_weight": settings.get("cql_weight", math.nan), "adv_weight": settings.get("adv_weight", math.nan),
        "step": step, "final": final, "eval_episodes": episodes,
        "normalized_score_mean": ev["normalized_mean"], "normalized_score_std": ev["normalized_std"],
        "return_mean": ev["return_mean"], "return_std": ev["return_std"], "episode_length_mean": ev["length_mean"],
        **losses,
        **{f"rollout_{k}": v for k, v in roll.items()},
        "dynamics_holdout_mse": float(np.mean(dyn_record["holdout_mse"])) if dyn_record else math.nan,
        "wall_time_s": wall,
        **{col: record[k] for k, col in COLUMNS.items()},
        **{f"plugin_{kind}": cfg.plugin for kind, cfg in (("rollout", spec.rollout), ("agent", spec.agent))
           if cfg.plugin},
    }

