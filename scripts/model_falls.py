"""What a task's cached dynamics model says about falls, on the data's own transitions (issue 20).

    python scripts/model_falls.py [--suite evidence] [--task hopper-medium-v2] [--rows 50000]
                                  [--checkpoint results/<suite>/_checkpoints/<run_id>.pt] [--episodes 5]

For the suite's MOPO run of the task it loads the built-in dataset and the cached dynamics model
(never trains one: copy results/<suite>/_dynamics/*.pt into the cache first) and prints, on the
data's (s, a) pairs:
- how often the rollout termination function applied to the data's s' agrees with its terminals;
- the model's one-step sample (a random elite and its Gaussian noise, as in a rollout): RMSE of
  s' and of r, and how often it terminates on the truly terminal rows and on all rows;
- MOPO's uncertainty u (its estimator over the model's scope) and penalty lambda * u: median over all
  rows and k steps before a termination (k = 10, 5, 1, 0), against the data's mean reward; and the
  ensemble's disagreement (max pairwise distance of the members' mean next states) on all rows.
With ``--checkpoint`` (a MOPO run's checkpoint of this task), the same about the run's own policy:
its deterministic episodes in the real env (seeded as the run's evaluations), and on their
transitions, k steps before the fall (k = 0: the transition that falls): the model's one-step
termination, u and penalty, the data's distance (nearest data state, per-dimension standardised),
the critic's Q(s, a) against the discounted return the episode really got from there, how many of
100 model rollouts of the policy from there (the rollout's own sampling) terminate within the k + 1
steps the real episode took to fall (for k + 1 up to the rollout length), and the ensemble's
disagreement there.
Single thread; ~10 s in all for 50k rows and 5 episodes (hopper-medium, the 2-core AMD EPYC).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch


def main() -> int:
    from ocean_bench import OceanBenchError
    from ocean_bench.agents.mopo import MOPO
    from ocean_bench.config import resolve_dynamics
    from ocean_bench.data import load_dataset
    from ocean_bench.data.tasks import get_task
    from ocean_bench.dynamics.ensemble import DynamicsModel
    from ocean_bench.dynamics.train import ensemble_path, load_ensemble
    from ocean_bench.envs import termination_fn
    from ocean_bench.rng import SeedGenerators
    from ocean_bench.suites import filter_specs, load_suite
    from ocean_bench.train import resolved_settings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="evidence")
    ap.add_argument("--task", default="hopper-medium-v2")
    ap.add_argument("--rows", type=int, default=50_000, help="data rows to evaluate (all terminal rows always)")
    ap.add_argument("--checkpoint", help="a MOPO run checkpoint of this task: also its policy's own falls")
    ap.add_argument("--episodes", type=int, default=5, help="real episodes of the checkpoint's policy")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.checkpoint and not Path(args.checkpoint).is_file():
        print(f"error: --checkpoint {args.checkpoint}: no such file (a run's results/<suite>/_checkpoints/*.pt)",
              file=sys.stderr)
        return 2
    try:
        specs = filter_specs(load_suite(args.suite).specs, [f"task={args.task}", "algo=mopo", "rollout=mbpo"])
    except OceanBenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    spec, task = specs[0], get_task(args.task)
    ds = load_dataset(spec.data)
    cfg = resolve_dynamics(spec.dynamics, spec.agent.algo)
    path = ensemble_path(ds, cfg, 0)  # the suite's model: shared across seeds
    if not path.exists():
        print(f"error: no cached dynamics model {path}: copy results/{args.suite}/_dynamics/*.pt there "
              "(or run the suite, which trains it)", file=sys.stderr)
        return 2
    ensemble, record = load_ensemble(path, task.obs_dim, task.act_dim, cfg)
    model = DynamicsModel(ensemble, termination_fn(task.env, spec.rollout.model_termination),
                          uncertainty_scope=spec.rollout.uncertainty_scope)
    settings = resolved_settings(spec)
    lam = settings["penalty_coef"]
    estimator = MOPO.penalty_estimator

    term = ds.terminals.astype(bool)
    # steps to the episode's termination (-1 in episodes that end by a timeout or with the data); an
    # episode ends at a terminal or a timeout, as in Dataset.episode_returns
    idx = np.arange(len(ds))
    ends = np.append(np.flatnonzero(term | ds.timeouts.astype(bool)), len(ds) - 1)
    end_of = ends[np.searchsorted(ends, idx)]
    to_term = np.where(term[end_of], end_of - idx, -1)
    rng = np.random.default_rng(0)
    sample = rng.choice(len(ds), min(args.rows, len(ds)), replace=False)
    rows = np.union1d(sample, np.flatnonzero(np.isin(to_term, (0, 1, 5, 10))))
    rand = np.isin(rows, sample)  # the uniform sample: the all-rows figures; the rest: the terminations'
    all_rows = f"{int(rand.sum()):,} random rows"
    t = lambda a: torch.as_tensor(a[rows], dtype=torch.float32)  # noqa: E731
    obs, act, nobs, rew = t(ds.observations), t(ds.actions), t(ds.next_observations), t(ds.rewards)
    gen = SeedGenerators([0], "cpu")
    member, noise = model.random_members(gen, len(rows))[0], gen.randn(len(rows), task.obs_dim + 1)[0]
    out = model.step(obs, act, member, (estimator, EPISTEMIC), noise)
    u = out.uncertainty[estimator].numpy()
    real_done = model.termination(torch.as_tensor(ds.next_observations, dtype=torch.float32)).numpy()
    k = to_term[rows]
    model_done = out.terminals.numpy().astype(bool)

    print(f"{args.task} ({ds.source}, fingerprint {ds.fingerprint}, {len(ds):,} transitions, "
          f"{int(term.sum())} terminations); model {path.name} (mean holdout MSE "
          f"{np.mean(record['holdout_mse']):.4f}); MOPO lambda = {lam}, estimator {estimator}")
    print(f"termination fn on the data's s' agrees with its terminals on {np.mean(real_done == term):.2%} of rows "
          f"({int((real_done & ~term).sum())} false, {int((~real_done & term).sum())} missed)")
    r = torch.as_tensor(rand)
    print(f"model sample on {all_rows}: RMSE s' {torch.sqrt(((out.next_obs - nobs)[r] ** 2).mean()):.4f}, "
          f"r {torch.sqrt(((out.rewards - rew)[r] ** 2).mean()):.4f}; terminates on {model_done[rand].mean():.2%} "
          f"of them (data: {term[rows][rand].mean():.2%}) and on {model_done[k == 0].mean():.1%} of the "
          f"{int((k == 0).sum())} terminal rows")
    print(f"data mean reward {ds.rewards.mean():.2f}; u median {np.median(u[rand]):.3f} "
          f"(penalty {lam * np.median(u[rand]):.2f} a step) on {all_rows}; {EPISTEMIC} median "
          f"{np.median(out.uncertainty[EPISTEMIC].numpy()[rand]):.3f}")
    for steps in (10, 5, 1, 0):
        sel = k == steps
        print(f"  {steps:>2} steps before a termination: u median {np.median(u[sel]):.3f} "
              f"(penalty {lam * np.median(u[sel]):.2f}), {int(sel.sum())} rows")
    if args.checkpoint:
        return policy_falls(args, spec, task, ds, model, settings, estimator)
    return 0


STEPS_BEFORE = (20, 10, 4, 2, 1, 0)
#: the ensemble's disagreement, printed beside MOPO's (aleatoric) u
EPISTEMIC = "max_pairwise_diff"


def policy_falls(args, spec, task, ds, model, settings, estimator) -> int:
    """The checkpoint's policy in the real env and in the model (module docstring)."""
    import json

    from ocean_bench.agents import make_agent
    from ocean_bench.envs import eval_env_spec
    from ocean_bench.rng import SeedGenerators

    try:
        state = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
        last = json.loads(state["rows"])[-1]
    except (OSError, RuntimeError, KeyError, IndexError, ValueError) as e:
        print(f"error: --checkpoint {args.checkpoint} is not a readable run checkpoint ({type(e).__name__})",
              file=sys.stderr)
        return 2
    if (last["task"], last["algo"]) != (args.task, "mopo"):
        print(f"error: checkpoint {args.checkpoint} is a {last['algo']} run of {last['task']}, "
              f"not mopo on {args.task}", file=sys.stderr)
        return 2
    seed = int(last["seed"])
    agent = make_agent(spec.agent, task.obs_dim, task.act_dim, settings, "cpu", seeds=[seed])
    agent.load_state_dict(state["agent"])
    env = eval_env_spec(task.name, ds.source, ds.meta.get("env_spec")).make()
    gamma = spec.agent.gamma
    episodes = []
    for i in range(args.episodes):  # as the run's evaluation: episode i reset with seed + i
        o, _ = env.reset(seed=seed + i)
        obs, act, rew, fell = [], [], [], False
        while True:
            a = agent.act(torch.as_tensor(o, dtype=torch.float32).view(1, 1, -1))[0, 0].numpy()
            obs.append(o)
            act.append(a)
            o, r, terminated, truncated, _ = env.step(a)
            rew.append(r)
            if terminated or truncated:
                fell = bool(terminated)
                break
        episodes.append((np.array(obs, dtype=np.float32), np.array(act, dtype=np.float32), np.array(rew), fell))
    env.close()
    lengths = [len(e[2]) for e in episodes]
    print(f"\npolicy of {args.checkpoint} (seed {seed}, step {state['step']}): {args.episodes} real episodes, "
          f"lengths {lengths}, {sum(e[3] for e in episodes)} end in a fall")
    mu, sd = ds.observations.mean(0), ds.observations.std(0) + 1e-6
    ref = torch.as_tensor((ds.observations[np.random.default_rng(0).choice(len(ds), min(50_000, len(ds)),
                                                                             replace=False)] - mu) / sd)
    gen = SeedGenerators([seed], "cpu")
    k_max = settings["rollout_length"]
    rows = []
    for obs, act, rew, fell in episodes:
        T = len(rew)
        disc = np.zeros(T)  # the discounted return the episode got from step t on
        acc = 0.0
        for t in range(T - 1, -1, -1):
            acc = rew[t] + gamma * acc
            disc[t] = acc
        o, a = torch.as_tensor(obs), torch.as_tensor(act)
        member, noise = model.random_members(gen, T)[0], gen.randn(T, task.obs_dim + 1)[0]
        out = model.step(o, a, member, (estimator, EPISTEMIC), noise)
        with torch.no_grad():
            q = agent.critic(o[None], a[None])[0].min(0).values.numpy()
        dist = torch.cdist(torch.as_tensor((obs - mu) / sd), ref).min(1).values.numpy()
        for t in range(T):
            before = T - 1 - t if fell else -1
            rows.append((before, bool(out.terminals[t]), float(out.uncertainty[estimator][t]), float(dist[t]),
                         float(q[t]), float(disc[t]), _model_falls_within(model, agent, gen, o[t], before, k_max),
                         float(out.uncertainty[EPISTEMIC][t])))
    tab = np.array(rows, dtype=float)
    lam = settings["penalty_coef"]
    print(f"nearest data state (standardised distance) on the data itself: "
          f"{_self_distance(ref):.2f} median")
    print(f"{'steps before fall':>18} {'rows':>5} {'model ends':>10} {'u':>6} {'penalty':>7} {'data dist':>9} "
          f"{'Q(s,a)':>7} {'real G':>7} {'k-step model fall':>17} {'pairwise':>8}")
    for k in (*STEPS_BEFORE, None):
        sel = tab[:, 0] == k if k is not None else np.ones(len(tab), bool)
        if not sel.any():
            continue
        c = tab[sel]
        within = c[:, 6][~np.isnan(c[:, 6])]
        print(f"{'all' if k is None else k:>18} {int(sel.sum()):>5} {c[:, 1].mean():>10.0%} {np.median(c[:, 2]):>6.3f} "
              f"{lam * np.median(c[:, 2]):>7.2f} {np.median(c[:, 3]):>9.2f} {np.median(c[:, 4]):>7.1f} "
              f"{np.median(c[:, 5]):>7.1f} {(f'{within.mean():.0%}' if len(within) else '-'):>17} "
              f"{np.median(c[:, 7]):>8.3f}")
    return 0


def _self_distance(ref: torch.Tensor) -> float:
    """Median distance of 1,000 data states to their nearest other data state."""
    d = torch.cdist(ref[:1000], ref)
    d[torch.arange(1000), torch.arange(1000)] = float("inf")
    return float(d.min(1).values.median())


def _model_falls_within(model, agent, gen, obs, before: int, k_max: int, rollouts: int = 100) -> float:
    """The fraction of ``rollouts`` model rollouts of the policy (sampled actions, a random elite and
    its noise per step, as in training's rollouts) from ``obs``, ``before`` real steps before the
    falling one, that terminate within the ``before + 1`` steps the real episode took; nan unless
    0 < before < k_max (k_max: the rollout length; before = 0 is the one-step column)."""
    if not 0 < before < k_max:
        return float("nan")
    o = obs.view(1, -1).expand(rollouts, -1)
    ended = torch.zeros(rollouts, dtype=torch.bool)
    for _ in range(before + 1):
        a = agent.rollout_policy(o.unsqueeze(0), gen)[0][0]
        out = model.step(o, a, model.random_members(gen, rollouts)[0], (), gen.randn(rollouts, o.shape[-1] + 1)[0])
        ended |= out.terminals.bool()
        o = out.next_obs
    return float(ended.float().mean())


if __name__ == "__main__":
    sys.exit(main())
