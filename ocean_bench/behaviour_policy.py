"""Behaviour policies for the built-in datasets: online SAC on the Gymnasium v5 env, D4RL's recipe.

D4RL (Fu et al. 2020) trained SAC online, took a partially trained policy at about 1/3 of the
expert's score as "medium", the fully trained policy as "expert", and the training replay buffer
up to the medium point as "medium-replay". This module does the same with the project's SAC
(:class:`~ocean_bench.agents.sac.SAC`, rlkit's online learning rates 3e-4, one gradient step per env
step after ``start_steps`` uniform-random steps).

Everything a run needs to continue lives in ``cache_dir()/behaviour/<env>/``:

- ``state.pt``: agent state_dict (actor, critics, targets, temperature, optimizers, the generator of
  its updates' noise), RNG states (numpy action RNG, the generators for acting and batch
  sampling), the env's exact MuJoCo integration state (``mj_getState``) and time-limit
  counter, the step, the episode counter, the evaluation history, the config;
- ``buffer/rows_<a>_<b>.pt``: replay-buffer rows ``[a, b)`` (one file per checkpoint interval; row r
  sits at ring position r % capacity, so the buffer is rebuilt exactly);
- ``snapshots/actor_<step>.pt``: the fp16 actor every ``eval_every`` steps and at the end.

Rerunning :func:`train_behaviour` continues from ``state.pt`` and reaches the same numbers as an
uninterrupted run (evaluations use their own RNG and do not touch the training streams). A larger
``total_steps`` extends a finished run; one at or below the current step ends a run there (its
record becomes the budget, so the export is ``complete``). :func:`export_behaviour` selects medium / expert / replay
snapshots and writes the small shipped files (``ocean_bench/behaviour/<env>/``).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch

from ocean_bench import OceanBenchError, torch_save_atomic, write_atomic
from ocean_bench.agents.sac import SAC
from ocean_bench.buffer import KEYS, ReplayBuffer
from ocean_bench.config import AgentConfig
from ocean_bench.data.dataset import cache_dir
from ocean_bench.data.snapshots import (
    RECORD,
    actor_from_state,
    behaviour_dir,
    load_snapshot,
    save_snapshot,
    snapshot_state,
)
from ocean_bench.data.tasks import ENVS, get_task
from ocean_bench.envs import eval_env_spec, make_env
from ocean_bench.evaluate import EnvPool, evaluate
from ocean_bench.rng import SeedGenerators

#: rlkit's SAC settings, which D4RL's behaviour policies were trained with (lr 3e-4 everywhere)
ONLINE_AGENT = AgentConfig(algo="sac", actor_lr=3e-4, critic_lr=3e-4, alpha_lr=3e-4)
_MJ_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
#: the AgentConfig fields :class:`~ocean_bench.agents.sac.SAC` uses
SAC_FIELDS = ("actor_lr", "critic_lr", "alpha_lr", "gamma", "tau", "batch_size", "hidden")
#: layout of ``state.pt``: the agent as a population of one seed (issue 18), one generator per stream
CHECKPOINT_LAYOUT = "population-v1"


@dataclass(frozen=True)
class BehaviourConfig:
    """One online SAC run. ``total_steps`` is the budget (env steps = gradient steps after warm-up);
    every other field must match a checkpoint to continue it."""

    env: str
    total_steps: int = 1_000_000
    seed: int = 0
    #: uniform-random actions before the first gradient step (CleanRL's ``learning_starts``)
    start_steps: int = 5_000
    #: evaluation and fp16 actor snapshot period K (env steps)
    eval_every: int = 10_000
    eval_episodes: int = 10
    checkpoint_every: int = 10_000
    buffer_capacity: int = 1_000_000
    agent: AgentConfig = field(default_factory=lambda: ONLINE_AGENT)

    def identity(self) -> dict:
        """The fields a resumed run must share with its checkpoint (all but ``total_steps``)."""
        d = asdict(self)
        d.pop("total_steps")
        # only the settings online SAC reads (AgentConfig grows fields for the offline algorithms)
        d["agent"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["agent"].items() if k in SAC_FIELDS}
        return d


def run_dir(env: str) -> Path:
    return cache_dir() / "behaviour" / env


def _check_env(env: str) -> None:
    if env not in ENVS:
        raise OceanBenchError(f"unknown env {env!r}; valid: {', '.join(ENVS)}")


@contextlib.contextmanager
def _exclusive(path: Path):
    """Fail at once (instead of waiting) when another process trains the same env."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OceanBenchError(f"another process is training this env (lock {path} is held)") from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _env_state(env) -> dict:
    """Exact state of a Gymnasium MuJoCo env between steps: MuJoCo integration state (float64) and
    the TimeLimit counter."""
    u = env.unwrapped
    st = np.empty(mujoco.mj_stateSize(u.model, _MJ_STATE))
    mujoco.mj_getState(u.model, u.data, st, _MJ_STATE)
    return {"mj_state": torch.from_numpy(st), "elapsed_steps": int(env._elapsed_steps)}


def _set_env_state(env, state: dict) -> None:
    u = env.unwrapped
    mujoco.mj_setState(u.model, u.data, state["mj_state"].numpy(), _MJ_STATE)
    env._elapsed_steps = state["elapsed_steps"]


def _buffer_rows(buf: ReplayBuffer, a: int, b: int) -> dict[str, torch.Tensor]:
    """Rows ``[a, b)`` of the stream added so far (b - a <= capacity) to the one-seed buffer: dict of
    (b - a, ...) tensors."""
    idx = torch.arange(a, b) % buf.capacity
    return {k: buf.data[k][0, idx].clone() for k in KEYS}


def _rebuild_buffer(buf: ReplayBuffer, folder: Path, step: int) -> None:
    """Place rows ``[max(0, step - capacity), step)`` from the chunk files at their ring positions."""
    first = max(0, step - buf.capacity)
    covered = first
    for path in sorted(folder.glob("rows_*.pt")):
        a, b = (int(x) for x in path.stem.split("_")[1:])
        if b <= first or a >= step:
            continue
        if a > covered:
            break
        rows = torch.load(path, map_location="cpu", weights_only=True)
        lo, hi = max(a, first), min(b, step)
        idx = torch.arange(lo, hi) % buf.capacity
        for k in KEYS:
            buf.data[k][0, idx] = rows[k][lo - a: hi - a]
        covered = max(covered, hi)
    if covered < step:
        raise OceanBenchError(f"replay-buffer rows {covered}..{step} are missing under {folder}; "
                              f"the checkpoint cannot be resumed (delete {folder.parent} to start over)")
    buf.ptr, buf.size = torch.tensor([step % buf.capacity]), torch.tensor([min(step, buf.capacity)])


def _prune_chunks(folder: Path, step: int, capacity: int) -> None:
    for path in folder.glob("rows_*.pt"):
        if int(path.stem.split("_")[2]) <= step - capacity:
            path.unlink()


ProgressFn = Callable[[int, int, "dict | None"], None]


def train_behaviour(cfg: BehaviourConfig, progress: ProgressFn | None = None) -> dict:
    """Train (or continue) the online SAC run of ``cfg.env`` up to ``cfg.total_steps`` env steps.

    ``progress(step, total, evaluation)`` is called every 1000 steps (``evaluation`` None) and after
    every evaluation (a dict: step, normalized_mean, normalized_std, return_mean, ...).
    Returns ``{"step", "history", "dir"}``: the final step and the evaluation history (one dict per
    snapshot, in step order)."""
    _check_env(cfg.env)
    if min(cfg.eval_every, cfg.checkpoint_every) <= 0 or cfg.checkpoint_every > cfg.buffer_capacity:
        raise OceanBenchError("eval_every and checkpoint_every must be positive, checkpoint_every <= capacity")
    folder = run_dir(cfg.env)
    with _exclusive(folder / "train.lock"):
        return _train(cfg, folder, progress or (lambda step, total, ev: None))


def _train(cfg: BehaviourConfig, folder: Path, progress: ProgressFn) -> dict:
    task = get_task(f"{cfg.env}-medium-v2")
    obs_dim, act_dim = task.obs_dim, task.act_dim
    # a population of one seed: networks initialised under torch.manual_seed(cfg.seed), the updates'
    # noise from the agent's own generator (in its state_dict)
    agent = SAC(cfg.agent, obs_dim, act_dim, seeds=[cfg.seed])
    buf = ReplayBuffer(cfg.buffer_capacity, obs_dim, act_dim)
    np_rng = np.random.default_rng(cfg.seed)
    gen_act = SeedGenerators([cfg.seed], offset=1)  # the actions' noise
    gen_buf = SeedGenerators([cfg.seed], offset=2)  # the batches
    env = make_env(cfg.env)
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=cfg.seed)
    step, episode, ep_ret, ep_len, elapsed = 0, 0, 0.0, 0, 0.0
    history: list[dict] = []
    train_returns: list[float] = []

    state_path = folder / "state.pt"
    if state_path.exists():
        try:
            st = torch.load(state_path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise OceanBenchError(f"checkpoint {state_path} is unreadable ({type(exc).__name__}); "
                                  f"delete {folder} to start over") from exc
        if st["identity"] != json.dumps(cfg.identity(), sort_keys=True):
            raise OceanBenchError(f"checkpoint {state_path} was made with other settings "
                                  f"({st['identity']}); use them or delete {folder}")
        if st.get("layout") != CHECKPOINT_LAYOUT:
            raise OceanBenchError(f"checkpoint {state_path} is of an older layout (before the population "
                                  f"agent, {CHECKPOINT_LAYOUT}); delete {folder} to start over")
        agent.load_state_dict(st["agent"])
        step, episode, ep_ret, ep_len = st["step"], st["episode"], st["ep_ret"], st["ep_len"]
        elapsed, history, train_returns = st["elapsed"], st["history"], st["train_returns"]
        np_rng.bit_generator.state = json.loads(st["np_rng"])
        gen_act.set_state(list(st["gen_act"]))
        gen_buf.set_state(list(st["gen_buf"]))
        _set_env_state(env, st["env"])
        obs = st["obs"].numpy().copy()
        _rebuild_buffer(buf, folder / "buffer", step)
    last_ckpt = step
    if step >= cfg.total_steps:
        env.close()
        if state_path.exists() and st.get("total_steps") != cfg.total_steps:
            # a budget at or below the current step ends the run here (export then calls it complete)
            st["total_steps"] = cfg.total_steps
            torch_save_atomic(st, state_path)
        return {"step": step, "history": history, "dir": str(folder)}

    pool = EnvPool(eval_env_spec(task.name, "builtin"))  # the v5 env the built-in data come from
    t0 = time.perf_counter()
    obs_t = torch.empty(1, 1, obs_dim)  # (P = 1, B = 1, obs_dim)

    def checkpoint() -> None:
        nonlocal last_ckpt
        if step > last_ckpt:
            chunk = folder / "buffer" / f"rows_{last_ckpt:08d}_{step:08d}.pt"
            torch_save_atomic(_buffer_rows(buf, last_ckpt, step), chunk)
        torch_save_atomic({
            "identity": json.dumps(cfg.identity(), sort_keys=True), "total_steps": cfg.total_steps,
            "layout": CHECKPOINT_LAYOUT, "agent": agent.state_dict(),
            "step": step, "episode": episode, "ep_ret": ep_ret, "ep_len": ep_len,
            "elapsed": elapsed + time.perf_counter() - t0, "history": history, "train_returns": train_returns,
            "np_rng": json.dumps(np_rng.bit_generator.state),
            "gen_act": torch.stack(gen_act.get_state()), "gen_buf": torch.stack(gen_buf.get_state()),
            "env": _env_state(env),
            "obs": torch.from_numpy(np.asarray(obs, dtype=np.float64)),
        }, folder / "state.pt")
        _prune_chunks(folder / "buffer", step, buf.capacity)
        last_ckpt = step

    def snapshot_and_evaluate() -> None:
        snap = snapshot_state(agent.actor, cfg.env, step, cfg.agent.hidden)
        name = f"actor_{step:08d}.pt"
        save_snapshot(snap, folder / "snapshots" / name)
        actor = actor_from_state(snap)  # evaluate exactly the fp16 weights that are kept
        g = torch.Generator().manual_seed(0)  # the mean action ignores it; keeps the global RNG untouched
        res = evaluate(lambda o: actor(o[0], g)[2].unsqueeze(0), task, cfg.eval_episodes, seeds=[10_000_000 + cfg.seed],
                       env=pool)[0]
        recent = train_returns[-10:]
        ev = {"step": step, "snapshot": name, **res,
              "train_return_recent": float(np.mean(recent)) if recent else float("nan"),
              "wall_s": elapsed + time.perf_counter() - t0}
        history.append(ev)
        progress(step, cfg.total_steps, ev)

    try:
        while step < cfg.total_steps:
            if step < cfg.start_steps:
                action = np_rng.uniform(low, high).astype(np.float32)
            else:
                obs_t.copy_(torch.as_tensor(obs, dtype=torch.float32))
                with torch.no_grad():
                    action = agent.actor(obs_t, gen_act)[0][0, 0].numpy()
            next_obs, reward, terminated, truncated, _ = env.step(action)
            buf.add({"observations": torch.as_tensor(obs, dtype=torch.float32).view(1, 1, -1),  # (P', m, ...)
                     "actions": torch.as_tensor(action, dtype=torch.float32).view(1, 1, -1),
                     "rewards": torch.tensor([[reward]], dtype=torch.float32),
                     "next_observations": torch.as_tensor(next_obs, dtype=torch.float32).view(1, 1, -1),
                     "terminals": torch.tensor([[float(terminated)]])})
            step += 1
            ep_ret += float(reward)
            ep_len += 1
            if terminated or truncated:
                train_returns.append(ep_ret)
                train_returns = train_returns[-100:]
                episode += 1
                obs, _ = env.reset(seed=cfg.seed + episode)
                ep_ret, ep_len = 0.0, 0
            else:
                obs = next_obs
            if step >= cfg.start_steps:
                agent.update(buf.sample(cfg.agent.batch_size, gen_buf))
            if step % cfg.eval_every == 0 or step == cfg.total_steps:
                snapshot_and_evaluate()
            if step % cfg.checkpoint_every == 0 or step == cfg.total_steps:
                checkpoint()
            if step % 1000 == 0:
                progress(step, cfg.total_steps, None)
    finally:
        pool.close()
        env.close()
    return {"step": step, "history": history, "dir": str(folder)}


def read_history(env: str) -> tuple[int, list[dict], dict, int]:
    """(step, evaluation history, config identity, step budget of the latest call) of the cached run."""
    _check_env(env)
    path = run_dir(env) / "state.pt"
    if not path.exists():
        raise OceanBenchError(f"no behaviour run for {env} in {run_dir(env)}; "
                              f"start one with `ocean-bench data train-behaviour {env}`")
    st = torch.load(path, map_location="cpu", weights_only=True)
    return st["step"], st["history"], json.loads(st["identity"]), st.get("total_steps", st["step"])


def replay_segments(history: list[dict], start_steps: int, medium_step: int,
                    replay_snapshots: int = 5) -> list[tuple[int | None, int]]:
    """D4RL's medium-replay as segments of the training stream up to medium's step:
    [(snapshot step, or None for uniform actions, env steps it covers)] in training order. First
    ``start_steps`` uniform-random steps, then ``replay_snapshots`` snapshots evenly spaced among
    those up to medium (medium last), each standing for the env steps since the previous one."""
    by_step = {h["step"]: h for h in history}
    if medium_step not in by_step:
        raise OceanBenchError(f"step {medium_step} is not an evaluated snapshot")
    upto = [h for h in history if start_steps < h["step"] <= medium_step]
    if not upto:
        upto = [by_step[medium_step]]
    picks = sorted({int(round(x)) for x in np.linspace(0, len(upto) - 1, min(replay_snapshots, len(upto)))})
    replay: list[tuple[int | None, int]] = [(None, min(start_steps, medium_step))]
    prev = replay[0][1]
    for i in picks:
        s = upto[i]["step"]
        if s > prev:
            replay.append((s, s - prev))
            prev = s
    return replay


def _scored(h: dict, ev: dict) -> dict:
    """The record of one scored snapshot: its deterministic and stochastic scores."""
    return {"step": h["step"], "normalized": h["normalized_mean"],
            "stochastic_normalized": ev["normalized_mean"], "stochastic_length": ev["length_mean"]}


def first_reaching(history: list[dict], target: float, score) -> tuple[dict, list[dict]]:
    """The first snapshot of ``history`` (training order) with ``score(entry) >= target``, scoring
    lazily up to it. Returns (its entry, [{step, normalized, stochastic_normalized, stochastic_length}]
    of every snapshot scored); ``score`` returns an evaluation dict."""
    scanned = []
    for h in history:
        ev = score(h)
        scanned.append(_scored(h, ev))
        if ev["normalized_mean"] >= target:
            return h, scanned
    best = max(scanned, key=lambda c: c["stochastic_normalized"])
    raise OceanBenchError(f"no snapshot's stochastic policy reaches the medium target {target:.1f} (best "
                          f"{best['stochastic_normalized']:.1f} at step {best['step']}); train longer")


#: expert candidates: snapshots whose deterministic score is within this fraction of the best
EXPERT_CANDIDATES_WITHIN = 0.9
#: seeded episodes of a snapshot's stochastic policy when choosing medium and expert (hopper's
#: falls make 10 too noisy)
STOCHASTIC_EPISODES = 30


def stochastic_score(env: str, snapshot: str, episodes: int = 10, seed: int = 20_000_000) -> dict:
    """Evaluation of a cached snapshot's *stochastic* policy (the one the datasets are sampled
    from): ``episodes`` seeded episodes, action noise from a generator seeded with ``seed``."""
    task = get_task(f"{env}-medium-v2")
    actor = actor_from_state(load_snapshot(run_dir(env) / "snapshots" / snapshot))
    g = torch.Generator().manual_seed(seed)
    return evaluate(lambda o: actor(o[0], g)[0].unsqueeze(0), task, episodes, seeds=[seed],
                    env=eval_env_spec(task.name, "builtin"))[0]


def choose_expert(env: str, history: list[dict], within: float = EXPERT_CANDIDATES_WITHIN,
                  episodes: int = STOCHASTIC_EPISODES) -> tuple[dict, list[dict]]:
    """The expert snapshot: of those whose deterministic score is at least ``within`` x the best,
    the one whose stochastic policy scores best (first on ties), since the expert data is sampled
    from the stochastic policy. Returns (its history entry, [{step, normalized, stochastic_normalized,
    stochastic_length}] of every candidate)."""
    best = max(h["normalized_mean"] for h in history)
    pool = [h for h in history if h["normalized_mean"] >= within * best]
    scored = []
    for h in pool:
        scored.append(_scored(h, stochastic_score(env, h["snapshot"], episodes)))
    top = max(range(len(pool)), key=lambda i: (scored[i]["stochastic_normalized"], -pool[i]["step"]))
    return pool[top], scored


def choose_medium(env: str, history: list[dict], target: float,
                  episodes: int = STOCHASTIC_EPISODES) -> tuple[dict, list[dict]]:
    """The medium snapshot: the first (in training order) whose stochastic policy scores at least
    ``target`` over ``episodes`` seeded episodes. Returns (its entry, the scanned snapshots' scores)."""
    return first_reaching(history, target, lambda h: stochastic_score(env, h["snapshot"], episodes))


def export_behaviour(env: str, dest: Path | None = None, fraction: float = 1 / 3,
                     replay_snapshots: int = 5, medium_target: float | None = None, expert: bool = True) -> dict:
    """Write the shipped files of ``env`` (``dest`` default: ``behaviour_dir()``) from the cached run:
    expert by :func:`choose_expert`; medium by :func:`choose_medium` with the target ``fraction`` x the
    expert's stochastic score (or ``medium_target``, a normalized score); medium-replay by
    :func:`replay_segments`. Files: ``<env>/medium.pt``, ``<env>/expert.pt``, ``<env>/replay_<step>.pt``
    (fp16 actors) and ``<env>/behaviour.json``; old ``*.pt`` files there are removed first.
    ``expert=False`` ships no ``expert.pt`` (record ``expert``: null), for a run that is not at expert
    level yet: expert and medium-expert then stay unavailable. Returns the record."""
    step, history, identity, budget = read_history(env)
    if not history:
        raise OceanBenchError(f"no evaluated snapshot of {env} yet; train longer")
    expert_entry, candidates = choose_expert(env, history)
    expert_stochastic = next(c["stochastic_normalized"] for c in candidates if c["step"] == expert_entry["step"])
    # min(): a run whose best score is still negative (halfcheetah early on) gets the expert itself as the bar
    target = min(fraction * expert_stochastic, expert_stochastic) if medium_target is None else medium_target
    medium_entry, scanned = choose_medium(env, history, target)
    segments = replay_segments(history, identity["start_steps"], medium_entry["step"], replay_snapshots)
    out = (dest or behaviour_dir()) / env
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.pt"):
        old.unlink()
    snaps = run_dir(env) / "snapshots"

    def ship(h: dict, name: str) -> dict:
        shutil.copyfile(snaps / h["snapshot"], out / name)
        load_snapshot(out / name)  # fails loudly on a bad copy
        return {"step": h["step"], "file": name, "normalized": h["normalized_mean"],
                "normalized_std": h["normalized_std"], "return_mean": h["return_mean"]}

    by_step = {h["step"]: h for h in history}
    medium = ship(medium_entry, "medium.pt")
    medium["stochastic_normalized"] = scanned[-1]["stochastic_normalized"]
    best = None
    if expert:
        best = ship(expert_entry, "expert.pt")
        best["stochastic_normalized"] = expert_stochastic
    replay = []
    for s, n in segments:
        if s is None:
            replay.append({"policy": "uniform", "steps": n, "snapshot_step": None})
        elif s == medium_entry["step"]:
            replay.append({"policy": "medium.pt", "steps": n, "snapshot_step": s,
                           "normalized": by_step[s]["normalized_mean"]})
        else:
            name = f"replay_{s:08d}.pt"
            ship(by_step[s], name)
            replay.append({"policy": name, "steps": n, "snapshot_step": s,
                           "normalized": by_step[s]["normalized_mean"]})
    import gymnasium

    top = max(history, key=lambda h: (h["normalized_mean"], -h["step"]))
    record = {
        "env": env, "gym_id": get_task(f"{env}-medium-v2").gym_id, "seed": identity["seed"],
        "steps_trained": step, "step_budget": budget, "complete": step >= budget,
        "provisional_note": ("" if step >= budget else "exported before the step budget was reached: expert is the "
                             "best snapshot so far, and medium is relative to it"),
        "config": identity, "selection_fraction": fraction,
        "expert_rule": (f"of the snapshots with a deterministic score >= {EXPERT_CANDIDATES_WITHIN:g} x the best, the "
                        f"one whose stochastic policy (which samples the data) scores best over {STOCHASTIC_EPISODES} "
                        "seeded episodes"),
        "medium_rule": ((f"first snapshot whose stochastic policy scores >= {fraction:.3g} x the expert's stochastic "
                         f"score over {STOCHASTIC_EPISODES} seeded episodes") if medium_target is None
                        else f"first snapshot whose stochastic policy scores >= the given target {medium_target:g}"),
        "medium_target_normalized": target, "medium": medium, "expert": best, "replay": replay,
        "expert_candidates": candidates, "medium_scan": scanned,
        "best_so_far": {"step": top["step"], "normalized": top["normalized_mean"]},
        "replay_note": ("medium-replay = seeded rollouts of these snapshots' stochastic policies for the env "
                        "steps each covers (uniform actions for the warm-up): distributionally like the "
                        "training replay buffer up to the medium point (D4RL's medium-replay), not bit-equal to it"),
        "snapshots": [{k: (None if isinstance(h[k], float) and math.isnan(h[k]) else h[k])
                       for k in ("step", "normalized_mean", "normalized_std", "return_mean", "return_std",
                                 "length_mean", "train_return_recent", "wall_s")}
                      for h in history],
        "versions": {"torch": torch.__version__, "mujoco": mujoco.__version__, "gymnasium": gymnasium.__version__},
    }
    write_atomic(out / RECORD, lambda tmp: tmp.write_text(json.dumps(record, indent=1) + "\n"))
    return record


def format_eval(ev: dict, total: int) -> str:
    """One plain progress line for an evaluation."""
    rate = ev["step"] / ev["wall_s"] if ev.get("wall_s") else math.nan
    return (f"step {ev['step']:>8,}/{total:,}  eval normalized {ev['normalized_mean']:6.1f} "
            f"(std {ev['normalized_std']:5.1f}, return {ev['return_mean']:8.1f}, len {ev['length_mean']:6.1f})  "
            f"train return (last 10 episodes) {ev['train_return_recent']:8.1f}  {rate:5.0f} steps/s overall")
