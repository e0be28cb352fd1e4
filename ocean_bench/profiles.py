"""Profiles scale a run down (or not): ``paper`` is the protocol as published."""

from __future__ import annotations

from dataclasses import replace

from ocean_bench import OceanBenchError
from ocean_bench.config import MODEL_AGENT_FIELDS, MODEL_FREE, RunSpec, base_algo, override

#: per profile: overrides of RunSpec fields, and of its data / dynamics / agent parts
PROFILES: dict[str, dict[str, dict]] = {
    # the paper: 2M gradient steps for MOPO (Table 1), 1M for COMBO and RAMBO (Table 2) and for the
    # model-free baselines (OfflineRL-Kit's run_cql/td3bc/iql.py: 1000 epochs of 1000 steps), 100 final
    # episodes; Tables 3-4 average the last 10 evaluations, which OfflineRL-Kit makes every 1000 steps:
    # we evaluate every 10k steps on 10 episodes, every 1000 steps in the last 10k, and checkpoint
    # every 50k steps
    "paper": {"run": {"total_steps": {"mopo": 2_000_000, "combo": 1_000_000, "rambo": 1_000_000,
                                      "cql": 1_000_000, "td3bc": 1_000_000, "iql": 1_000_000},
                      "eval_every": 10_000, "eval_episodes": 10, "final_eval_episodes": 100,
                      "tail_evals": 10, "tail_eval_every": 1_000, "checkpoint_every": 50_000},
              "data": {}, "dynamics": {}, "agent": {}},
    # The scaled-down profiles keep the actor's lr constant: they are the first steps of the paper's
    # run, whose cosine schedule (over 2M / 1M steps) is still within 0.2% of its initial lr after
    # 50k steps; annealing over a 20-epoch run instead would take the lr to ~0 within it.
    # a laptop-sized run that still learns something: ~minutes to an hour
    "mini": {"run": {"total_steps": 50_000, "eval_every": 5_000, "eval_episodes": 5, "final_eval_episodes": 10},
             "data": {"size": 200_000}, "dynamics": {"max_epochs": 30},
             "agent": {"rollout_batch_size": 10_000, "bc_epochs": 10, "adv_steps": 250,
                       "actor_lr_schedule": "constant"}},
    # the evidence suite (suites/evidence.toml, issue 20): mini's agent scale with the dynamics model trained
    # 5x longer: under mini's cap of 30 epochs every model of the three evidence tasks was still improving,
    # and MOPO on halfcheetah-medium then drove its Q to ~200 while its real score fell to ~0 (data: 27.8).
    # Trained to convergence as the paper's (until no member improves by 1% for 5 epochs), hopper-medium's
    # model was still improving by ~1% an epoch at epoch 140 (109k gradient steps, 47 min at 2 threads):
    # more than a 2-core CPU affords per task. 150 epochs (117k steps on 200k transitions) is the cap; 10 final
    # episodes
    "evidence": {"run": {"total_steps": 50_000, "eval_every": 5_000, "eval_episodes": 5, "final_eval_episodes": 10},
                 "data": {"size": 200_000}, "dynamics": {"max_epochs": 150},
                 "agent": {"rollout_batch_size": 10_000, "bc_epochs": 10, "adv_steps": 250,
                           "actor_lr_schedule": "constant"}},
    # plumbing check: everything runs end to end in well under two minutes
    "smoke": {"run": {"total_steps": 2_000, "eval_every": 1_000, "eval_episodes": 2, "final_eval_episodes": 3},
              "data": {"size": 20_000}, "dynamics": {"max_epochs": 5},
              "agent": {"rollout_batch_size": 2_000, "rollout_freq": 500, "bc_epochs": 2, "adv_steps": 50,
                        "actor_lr_schedule": "constant"}},
    # the CI regression suite (suites/ci.toml, `.ci/run`): the smallest scale at which MOPO learns
    # something on halfcheetah-random (MOPO: normalized 1.3-3.3 at 15k steps, 6.8-12.5 at 20k), so that an algorithmic
    # break moves the score by more than the seeds' spread; 3.5 (mbpo) to 5.5 (OCEAN) minutes per run on one core
    "ci": {"run": {"total_steps": 20_000, "eval_every": 5_000, "eval_episodes": 2, "final_eval_episodes": 5},
           "data": {"size": 50_000}, "dynamics": {"max_epochs": 20},
           "agent": {"rollout_batch_size": 5_000, "bc_epochs": 5, "adv_steps": 50, "actor_lr_schedule": "constant"}},
    # the test suite's runs (scheduler, store, regress plumbing): seconds per run, nothing is learned
    "test": {"run": {"total_steps": 1_000, "eval_every": 500, "eval_episodes": 2, "final_eval_episodes": 5},
             "data": {"size": 10_000}, "dynamics": {"max_epochs": 3},
             "agent": {"rollout_batch_size": 1_000, "rollout_freq": 250, "bc_epochs": 1, "adv_steps": 20,
                       "actor_lr_schedule": "constant"}},
}


def apply_profile(spec: RunSpec, profile: str) -> RunSpec:
    """``spec`` with the profile's settings (fields the profile does not name stay as they are; a
    model-free algorithm's spec takes none of the model loop's agent fields)."""
    if profile not in PROFILES:
        raise OceanBenchError(f"unknown profile {profile!r}; valid: {', '.join(PROFILES)}")
    p = PROFILES[profile]
    run = {k: (v[base_algo(spec.agent.algo)] if isinstance(v, dict) else v) for k, v in p["run"].items()}
    agent = {k: v for k, v in p["agent"].items() if spec.agent.algo not in MODEL_FREE or k not in MODEL_AGENT_FIELDS}
    return replace(
        spec,
        profile=profile,
        data=override(spec.data, **p["data"]),
        dynamics=override(spec.dynamics, **p["dynamics"]),
        agent=override(spec.agent, **agent),
        **run,
    )


def profile_keys() -> set[str]:
    """Dotted keys (``total_steps``, ``data.size``, ...) that profiles decide."""
    keys = set()
    for p in PROFILES.values():
        keys |= set(p["run"])
        for section in ("data", "dynamics", "agent"):
            keys |= {f"{section}.{k}" for k in p[section]}
    return keys
