"""What a task's cached dynamics model says about falls, on the data's own transitions (issue 20).

    python scripts/model_falls.py [--suite evidence] [--task hopper-medium-v2] [--rows 50000]

For the suite's MOPO run of the task it loads the built-in dataset and the cached dynamics model
(never trains one: copy results/<suite>/_dynamics/*.pt into the cache first) and prints, on the
data's (s, a) pairs:
- how often the rollout termination function applied to the data's s' agrees with its terminals;
- the model's one-step sample (a random elite and its Gaussian noise, as in a rollout): RMSE of
  s' and of r, and how often it terminates on the truly terminal rows and on all rows;
- MOPO's uncertainty u (its estimator over the model's scope) and penalty lambda * u: median over all
  rows and k steps before a termination (k = 10, 5, 1, 0), against the data's mean reward.
Single thread; ~10 s on 50k rows.
"""

from __future__ import annotations

import argparse
import sys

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
    args = ap.parse_args()
    torch.set_num_threads(1)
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
    out = model.step(obs, act, member, (estimator,), noise)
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
          f"(penalty {lam * np.median(u[rand]):.2f} a step) on {all_rows}")
    for steps in (10, 5, 1, 0):
        sel = k == steps
        print(f"  {steps:>2} steps before a termination: u median {np.median(u[sel]):.3f} "
              f"(penalty {lam * np.median(u[sel]):.2f}), {int(sel.sum())} rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
