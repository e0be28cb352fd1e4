"""Evaluation of P policies at once: seeded episodes, one batched policy call per step, a policy's
results independent of the other policies'."""

import pytest
import torch

from ocean_bench.data.tasks import get_task
from ocean_bench.envs import eval_env_spec
from ocean_bench.evaluate import EnvPool, evaluate

TASK = get_task("hopper-random-v2")  # hopper: random policies fall at different steps
ENV = eval_env_spec(TASK.name, "builtin")


def linear_policies(n: int) -> torch.Tensor:
    """(n, obs_dim, act_dim) weights of n random linear policies (tanh(obs @ W_p))."""
    return torch.randn(n, 11, 3, generator=torch.Generator().manual_seed(1)) * 0.5


def batched(w: torch.Tensor):
    """act_fn of the policies ``w``: (P, B, obs_dim) -> (P, B, act_dim), one bmm for all P."""
    return lambda o: torch.tanh(torch.bmm(o, w))


def test_a_policy_scores_the_same_in_a_population_as_alone():
    w, seeds = linear_policies(3), [5, 17, 5]
    together = evaluate(batched(w), TASK, 4, seeds, ENV)
    alone = [evaluate(batched(w[p:p + 1]), TASK, 4, [seeds[p]], ENV)[0] for p in range(3)]
    assert together == alone  # exactly
    lengths = {r["length_mean"] for r in together}
    assert len(lengths) == 3  # the policies' episodes end at different steps


def test_episode_i_of_policy_p_is_seeded_seeds_p_plus_i():
    def act(o):  # row-wise: an episode's actions do not depend on the batch it is in
        return torch.tanh(o[..., :3] * 2.0)

    both = evaluate(act, TASK, 3, [5, 40], ENV)
    for p, seed in enumerate([5, 40]):
        for i in range(3):
            single = evaluate(act, TASK, 1, [seed + i], ENV)[0]
            assert both[p]["normalized_episodes"][i] == single["normalized_episodes"][0]


def test_the_batch_keeps_its_shape_until_every_episode_ends():
    shapes = []
    w = linear_policies(2)

    def act(o):
        shapes.append(tuple(o.shape))
        return batched(w)(o)

    res = evaluate(act, TASK, 3, [0, 100], ENV)
    assert set(shapes) == {(2, 3, 11)}
    lengths = [r["length_mean"] * 3 for r in res]
    assert len(shapes) < sum(lengths)  # one call per step for all 6 episodes, not one per episode


def test_actions_of_finished_episodes_are_ignored():
    w = linear_policies(2)
    ref = evaluate(batched(w), TASK, 3, [0, 100], ENV)
    last = [None]

    def act(o):  # NaN actions for the rows fed the same observation again (finished episodes)
        a = batched(w)(o)
        if last[0] is not None:
            a = torch.where((o == last[0]).all(-1, keepdim=True), torch.nan, a)
        last[0] = o.clone()
        return a

    assert evaluate(act, TASK, 3, [0, 100], ENV) == ref


def test_reused_envs_equal_fresh_envs():
    w = linear_policies(2)
    pool = EnvPool(ENV)
    first = evaluate(batched(w), TASK, 3, [5, 9], pool)
    assert len(pool.envs) == 6  # P x episodes envs
    evaluate(batched(w[:1]), TASK, 2, [99], pool)  # the pool's envs are used for something else
    again = evaluate(batched(w), TASK, 3, [5, 9], pool)
    fresh = evaluate(batched(w), TASK, 3, [5, 9], ENV)
    pool.close()
    assert first == again == fresh


def test_actions_without_the_population_axis_are_refused():
    w = linear_policies(1)[0]
    with pytest.raises(ValueError, match=r"act_fn returned actions of shape \(2, 3\), not \(1, 2, act_dim\)"):
        evaluate(lambda o: torch.tanh(o[0] @ w), TASK, 2, [0], ENV)


def test_one_policy_reproduces_the_shipped_behaviour_record():
    """P = 1 is the single-policy evaluation the built-in behaviour record was made with: the
    medium snapshot's deterministic score (10 episodes, seeds 10_000_000 + i) is the recorded one, to
    1e-4 relative: the record was made on one CPU, and another's SIMD kernels round the actor's matmuls
    differently (measured on an AMD EPYC: 27.388115722 against the recorded 27.388116970); any other
    snapshot, episode count or seed is off by far more."""
    import json

    from ocean_bench.data.snapshots import actor_from_state, behaviour_dir, load_snapshot

    rec = json.loads((behaviour_dir() / "hopper" / "behaviour.json").read_text())
    actor = actor_from_state(load_snapshot(behaviour_dir() / "hopper" / rec["medium"]["file"]))
    g = torch.Generator().manual_seed(0)
    task = get_task("hopper-medium-v2")
    res = evaluate(lambda o: actor(o[0], g)[2].unsqueeze(0), task, rec["config"]["eval_episodes"],
                   [10_000_000 + rec["seed"]], eval_env_spec(task.name, "builtin"))[0]
    assert res["normalized_mean"] == pytest.approx(rec["medium"]["normalized"], rel=1e-4)
    assert res["return_mean"] == pytest.approx(rec["medium"]["return_mean"], rel=1e-4)
