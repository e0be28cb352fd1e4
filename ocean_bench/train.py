"""The offline RL loop, the same for every base agent and rollout strategy.

Every ``rollout_freq`` gradient steps the model buffer is refilled by the rollout strategy from
``rollout_batch_size`` dataset states; each gradient step mixes ``real_ratio`` real and the rest
model transitions; every ``eval_every`` steps the deterministic policy is evaluated. The model-free
baselines (``MODEL_FREE``) run the same loop without a dynamics model: no ensemble is trained or
loaded, nothing is rolled out, every batch is drawn from the dataset.
"""

from __future__ import annotations

import json
import math
import os
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import ocean_bench
from ocean_bench import OceanBenchError
from ocean_bench.agents import make_agent
from ocean_bench.buffer import ReplayBuffer
from ocean_bench.config import AGENT_RESOLVED, CQL_WEIGHT, MODEL_FREE, RunSpec, resolve_agent, resolve_dynamics
from ocean_bench.data import load_dataset
from ocean_bench.data.tasks import get_task, task_hparams
from ocean_bench.dynamics.ensemble import DynamicsModel
from ocean_bench.dynamics.train import get_ensemble
from ocean_bench.envs import eval_env_spec, termination_fn
from ocean_bench.evaluate import EnvPool, evaluate
from ocean_bench.rollout import make_rollout
from ocean_bench.store import StoreWriteError, check_writable, write_manifest, write_run, write_samples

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
#: step): a sum is non-finite as soon as one step's loss was, so a diverged run stops within this many steps
FINITE_CHECK_EVERY = 100


def _check_finite_losses(spec: RunSpec, step: int, loss_sum: dict) -> None:
    keys = [k for k in LOSS_KEYS if k in loss_sum]
    if not keys:
        return
    sums = torch.stack([torch.as_tensor(loss_sum[k], dtype=torch.float32) for k in keys])
    finite = torch.isfinite(sums)
    if not bool(finite.all()):
        bad = [k for k, ok in zip(keys, finite.tolist()) if not ok]
        raise RunDiverged(f"run {spec.run_id} diverged at step {step}: non-finite {', '.join(bad)}")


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
    if a.algo == "mopo":
        settings["rollout_length"] = a.rollout_length if a.rollout_length is not None else hp.mopo_rollout_length
        settings["penalty_coef"] = a.penalty_coef if a.penalty_coef is not None else hp.mopo_penalty_coef
    if a.algo == "combo":
        settings["rollout_length"] = a.rollout_length if a.rollout_length is not None else hp.combo_rollout_length
        settings["cql_weight"] = a.cql_weight if a.cql_weight is not None else hp.combo_cql_weight
    if a.algo == "rambo":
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


def base_manifest(spec: RunSpec) -> dict:
    return {"run_id": spec.run_id, "suite": spec.suite, "config": spec.to_dict(), "config_hash": spec.config_hash,
            "versions": versions(), "git_sha": git_sha(), "host": socket.gethostname(), "status": "running",
            "error": None, "started": time.time()}


def checkpoint_path(root: Path, spec: RunSpec) -> Path:
    return Path(root) / spec.suite / "_checkpoints" / f"{spec.run_id}.pt"


def run(spec: RunSpec, results_root: Path, progress: Callable[[str, int, int], None] | None = None) -> pd.DataFrame:
    """Train one run end to end and write its Parquet file and manifest. Returns the rows.

    Resumes from ``<root>/<suite>/_checkpoints/<run_id>.pt`` when an earlier attempt left one (the
    numbers are then the same as without the interruption). ``progress(phase, done, total)`` is
    called as work advances (phase: data, dynamics, train)."""
    check_writable(results_root, spec.suite)
    manifest = base_manifest(spec)
    manifest["pid"] = os.getpid()
    write_manifest(results_root, spec.suite, spec.run_id, manifest)
    ckpt = checkpoint_path(results_root, spec)
    try:
        df, extra = _train(spec, progress, ckpt)
        samples = extra.pop("samples")
        write_samples(results_root, spec.suite, spec.run_id, samples)
        write_run(results_root, spec.suite, spec.run_id, df)  # the Parquet first, then the manifest says done
    except BaseException as exc:
        manifest.update(status="failed", error=f"{type(exc).__name__}: {exc}", finished=time.time())
        try:
            write_manifest(results_root, spec.suite, spec.run_id, manifest)
        except StoreWriteError:
            pass  # the first error is the one to see; the manifest stays "running" (then "interrupted")
        raise
    manifest.update(status="done", finished=time.time(), **extra)
    write_manifest(results_root, spec.suite, spec.run_id, manifest)
    ckpt.unlink(missing_ok=True)
    return df


def _save_checkpoint(path: Path, step: int, rows: list[dict], elapsed: float, agent, model, fake: ReplayBuffer,
                     gen: torch.Generator, timing: dict, u_max: float | None) -> None:
    """Everything needed to continue bit-for-bit: tensors and plain values only (weights_only loads).
    ``model`` None: a model-free run (no ensemble to keep)."""
    blob = {"step": step, "rows": json.dumps(rows), "elapsed": elapsed, "timing": json.dumps(timing),
            "agent": agent.state_dict(), "ensemble": model.ensemble.state_dict() if model is not None else {},
            "fake": {"data": fake.data, "size": fake.size, "ptr": fake.ptr},
            "torch_rng": torch.get_rng_state(), "gen_rng": gen.get_state(), "u_max": json.dumps(u_max)}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def _load_checkpoint(path: Path, dev: str) -> dict | None:
    if not path.exists():
        return None
    try:
        return torch.load(path, map_location=dev, weights_only=True)
    except Exception as exc:  # a torn or foreign file: say so and start over rather than guess
        print(f"warning: checkpoint {path} is unreadable ({type(exc).__name__}); starting the run from step 0",
              file=sys.stderr)
        return None


def _train(spec: RunSpec, progress, ckpt_path: Path | None = None) -> tuple[pd.DataFrame, dict]:
    t0 = time.perf_counter()
    dev = spec.device
    report = progress or (lambda phase, done, total: None)
    task = get_task(spec.data.task)
    settings = resolved_settings(spec)
    torch.manual_seed(spec.seed)
    gen = torch.Generator(device=dev).manual_seed(spec.seed)

    report("data", 0, 1)
    model_free = spec.agent.algo in MODEL_FREE
    dyn_cfg = None if model_free else resolve_dynamics(spec.dynamics, spec.agent.algo)
    ds = load_dataset(spec.data, rebuild=True)  # an unreadable cache file is generated again, under its lock
    # the dynamics holdout needs >= 1 row and so does its training split; a model-free run, 2 rows
    ds.check_trainable(2 if model_free else math.ceil(1 / dyn_cfg.holdout_ratio) + 1)
    eval_env = eval_env_spec(task.name, ds.source, ds.meta.get("env_spec"))  # the env that made the data
    report("data", 1, 1)

    if model_free:
        model, strategy, dyn_record = None, None, None
    else:
        model_seed = 0 if spec.dynamics.share_across_seeds else spec.seed
        ensemble, dyn_record = get_ensemble(
            ds, dyn_cfg, model_seed, task.obs_dim, task.act_dim, dev,
            progress=lambda epoch, mse: report("dynamics", epoch, spec.dynamics.max_epochs or 0))
        model = DynamicsModel(ensemble, termination_fn(task.env, spec.rollout.model_termination),
                              precision=spec.rollout.model_precision,
                              uncertainty_scope=spec.rollout.uncertainty_scope)
    torch.manual_seed(spec.seed)  # the run's RNG does not depend on whether the model was cached

    agent = make_agent(spec.agent, task.obs_dim, task.act_dim, settings, dev)
    a = spec.agent
    if model_free:
        settings.update(agent.fit_dataset(ds))  # no RNG: the same on a fresh and a resumed start
        fake = ReplayBuffer(0, task.obs_dim, task.act_dim, dev)
    else:
        strategy = make_rollout(spec.rollout, settings["rollout_length"], agent.penalty_estimator)
        fake = ReplayBuffer(a.rollout_batch_size * settings["rollout_length"] * settings["model_retain_rollouts"],
                            task.obs_dim, task.act_dim, dev)
    real = ReplayBuffer.from_dataset(ds, dev)
    n_real = int(a.batch_size * settings["real_ratio"])
    n_fake = a.batch_size - n_real
    ckpt_every = spec.checkpoint_every or spec.eval_every

    rows: list[dict] = []
    timing = {"rollout_s": 0.0, "update_s": 0.0, "eval_s": 0.0}
    first_step, elapsed_before = 1, 0.0
    state = _load_checkpoint(ckpt_path, dev) if ckpt_path is not None else None
    if state is not None:
        agent.load_state_dict(state["agent"])
        if model is not None:
            model.ensemble.load_state_dict(state["ensemble"])
        fake.data, fake.size, fake.ptr = state["fake"]["data"], state["fake"]["size"], state["fake"]["ptr"]
        rows, timing = json.loads(state["rows"]), json.loads(state["timing"])
        first_step, elapsed_before = state["step"] + 1, state["elapsed"]
        torch.set_rng_state(state["torch_rng"])
        gen.set_state(state["gen_rng"])
    elif not model_free:
        agent.pretrain(real, gen)
    # u_max (Algorithm 1, line 3): from the trained model, once; a resumed run keeps the value it had
    # (the checkpoint's model may since have been changed by RAMBO's adversarial updates). Uses no RNG.
    if not model_free:
        if state is not None and "u_max" in state:
            strategy.u_max = json.loads(state["u_max"])
        else:
            strategy.prepare(model, real.data["observations"], real.data["actions"])
    resumed_from = first_step - 1

    loss_sum: dict[str, torch.Tensor] = {}
    loss_n = 0
    refills: list[dict] = []
    envs = EnvPool(eval_env)
    t_setup = time.perf_counter() - t0
    for step in range(first_step, spec.total_steps + 1):
        if not model_free and (step - 1) % settings["rollout_freq"] == 0:
            tr = time.perf_counter()
            start = real.sample(a.rollout_batch_size, gen)["observations"]
            trans, stats = strategy.rollout(start, agent.rollout_policy, model, gen)
            trans["rewards"] = agent.model_reward(trans["rewards"], trans["uncertainty"])
            fake.add(trans)
            refills.append(stats)
            timing["rollout_s"] += time.perf_counter() - tr
        tu = time.perf_counter()
        if model_free:
            batch = real.sample(a.batch_size, gen)
        else:
            rb, fb = real.sample(n_real, gen), fake.sample(n_fake, gen)
            batch = {k: torch.cat([rb[k], fb[k]]) for k in rb}
        agent.set_step(step, spec.total_steps)
        losses = agent.update(batch)
        if not model_free and agent.update_model(step, model, real, gen) and spec.rollout.refresh_u_max:
            # the model changed (RAMBO) and the run asks for u_max under the current model
            strategy.prepare(model, real.data["observations"], real.data["actions"])
        for k in (*LOSS_KEYS, *EXTRA_LOSS_KEYS):
            if k in losses:
                loss_sum[k] = loss_sum.get(k, 0.0) + losses[k]
        loss_n += 1
        if step % FINITE_CHECK_EVERY == 0:
            _check_finite_losses(spec, step, loss_sum)
        timing["update_s"] += time.perf_counter() - tu
        final = step == spec.total_steps
        tail = in_tail(spec, step)
        if step % spec.eval_every == 0 or final or tail:
            te = time.perf_counter()
            episodes = spec.final_eval_episodes if final else spec.eval_episodes
            ev = evaluate(lambda o: agent.act(o, deterministic=True), task, episodes,
                          seed=10_000 * (spec.seed + 1) + step, env=envs, device=dev)
            timing["eval_s"] += time.perf_counter() - te
            losses_now = {k: float(loss_sum[k]) / loss_n if k in loss_sum else math.nan
                          for k in (*LOSS_KEYS, *EXTRA_LOSS_KEYS)}
            # a key the agent does not report (TD3+BC and IQL have no temperature) stays NaN
            bad = [k for k in LOSS_KEYS if k in loss_sum and not math.isfinite(losses_now[k])]
            diag = agent.diagnostics()
            losses_now.update({k: float(diag.get(k, math.nan)) for k in DIAGNOSTIC_KEYS})
            if bad or not math.isfinite(ev["return_mean"]):
                raise RunDiverged(f"run {spec.run_id} diverged at step {step}: non-finite {', '.join(bad) or 'return'}")
            roll = {k: _mean_finite([r[k] for r in refills]) for k in ROLLOUT_KEYS}
            elapsed = elapsed_before + time.perf_counter() - t0
            row = _row(spec, ds, eval_env, step, final, episodes, ev, losses_now, roll, dyn_record, elapsed,
                       settings)
            # Tables 3-4's statistic: tail evaluations of eval_episodes each; the final one's first
            # eval_episodes episodes (episode i is seeded seed + i, so they are a normal evaluation)
            tail_score = float(np.mean(ev["normalized_episodes"][:spec.eval_episodes]))
            rows.append({**row, "tail": tail, "tail_score": tail_score if tail else math.nan})
            loss_sum = {}
            loss_n, refills = 0, []
            if ckpt_path is not None and not final and step % ckpt_every == 0:
                _save_checkpoint(ckpt_path, step, rows, elapsed, agent, model, fake, gen, timing,
                                 strategy.u_max if strategy is not None else None)
        report("train", step, spec.total_steps)
    envs.close()
    timing.update(setup_s=t_setup, total_s=elapsed_before + time.perf_counter() - t0)
    samples = state_samples(real, fake, gen, spec)
    extra = {"samples": samples, "data": {"source": ds.source, "fingerprint": ds.fingerprint, "transitions": len(ds)},
             "eval_env": {"id": eval_env.env_id, "model_file": eval_env.model_file, "kwargs": eval_env.kwargs},
             "dynamics": dyn_record, "settings": settings, "timing": timing, "resumed_from_step": resumed_from}
    return pd.DataFrame(rows), extra


def in_tail(spec: RunSpec, step: int) -> bool:
    """Whether ``step`` is one of the last ``spec.tail_evals`` evaluations, every ``tail_eval_every``
    (default ``eval_every``) steps, ending at the final step."""
    every = spec.tail_eval_every or spec.eval_every
    back = spec.total_steps - step
    return back >= 0 and back % every == 0 and back // every < spec.tail_evals


SAMPLE_ROWS = 2000


def state_samples(real: ReplayBuffer, fake: ReplayBuffer, gen: torch.Generator, spec: RunSpec) -> pd.DataFrame:
    """SAMPLE_ROWS dataset states and SAMPLE_ROWS states of the final model buffer (the last
    ``model_retain_rollouts`` refills): columns run_id, kind ("dataset" | "model"), obs_0 .. obs_{D-1}."""
    parts = []
    for kind, buf in (("dataset", real), ("model", fake)):
        if buf.size == 0:
            continue
        obs = buf.sample(SAMPLE_ROWS, gen)["observations"].cpu().numpy()
        df = pd.DataFrame(obs, columns=[f"obs_{i}" for i in range(obs.shape[1])])
        df.insert(0, "kind", kind)
        df.insert(0, "run_id", spec.run_id)
        parts.append(df)
    return pd.concat(parts, ignore_index=True)


def _mean_finite(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _row(spec: RunSpec, ds, eval_env, step, final, episodes, ev, losses, roll, dyn_record, wall, settings) -> dict:
    r = spec.rollout
    return {
        "run_id": spec.run_id, "suite": spec.suite, "task": spec.data.task, "algo": spec.agent.algo,
        "rollout": spec.rollout_name, "n": r.n, "delta": str(r.delta), "u_T": str(r.u_T), "selection": r.selection,
        "estimator": r.estimator, "lam": float(r.lam), "noise_centre": r.noise_centre,
        "uncertainty_scope": r.uncertainty_scope, "seed": spec.seed, "profile": spec.profile,
        "config_hash": spec.config_hash, "data_source": ds.source, "data_fingerprint": ds.fingerprint,
        "eval_env_id": eval_env.env_id, "eval_model_file": eval_env.model_file,
        "rollout_length": settings["rollout_length"], "penalty_coef": settings.get("penalty_coef", math.nan),
        "cql_weight": settings.get("cql_weight", math.nan), "adv_weight": settings.get("adv_weight", math.nan),
        "step": step, "final": final, "eval_episodes": episodes,
        "normalized_score_mean": ev["normalized_mean"], "normalized_score_std": ev["normalized_std"],
        "return_mean": ev["return_mean"], "return_std": ev["return_std"], "episode_length_mean": ev["length_mean"],
        **losses,
        **{f"rollout_{k}": v for k, v in roll.items()},
        "dynamics_holdout_mse": float(np.mean(dyn_record["holdout_mse"])) if dyn_record else math.nan,
        "wall_time_s": wall,
    }


def max_population(spec: RunSpec) -> int:
    """The largest population ``spec`` may train in (interim rule): 1 for the algorithms not yet batched
    and for seeds that train their own dynamics model (they cannot share one); otherwise no limit."""
    if spec.agent.algo in ("rambo", "cql", "td3bc", "iql") or not spec.dynamics.share_across_seeds:
        return 1
    return sys.maxsize


def run_population(specs, results_root, progress=None):
    """Train ``specs`` (one cell's seeds) as one population and write each seed's Parquet file and
    manifest as :func:`run` does; ``progress(spec, phase, done, total)`` (interim: one after the other)."""
    for spec in specs:
        run(spec, results_root, None if progress is None else (lambda ph, d, t, s=spec: progress(s, ph, d, t)))
