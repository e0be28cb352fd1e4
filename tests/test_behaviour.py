"""Behaviour-policy training (resume), fp16 snapshots, and the built-in policy datasets made from them."""

import json
import shutil

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ocean_bench import OceanBenchError
from ocean_bench.behaviour_policy import (
    BehaviourConfig,
    export_behaviour,
    first_reaching,
    replay_segments,
    run_dir,
    train_behaviour,
)
from ocean_bench.cli import app
from ocean_bench.config import AgentConfig
from ocean_bench.data.builtin import builtin_path, load_builtin
from ocean_bench.data.dataset import FIELDS
from ocean_bench.data.policy_data import generate_policy_data, policy_key
from ocean_bench.data.snapshots import (
    actor_from_state,
    load_snapshot,
    save_snapshot,
    single_actor_state,
    snapshot_state,
)
from ocean_bench.data.tasks import all_task_names
from ocean_bench.envs import hopper_terminated
from ocean_bench.nn import EnsembleTanhGaussianActor, TanhGaussianActor
from ocean_bench.rng import SeedGenerators

TINY = {"start_steps": 50, "eval_every": 40, "checkpoint_every": 40, "eval_episodes": 1,
        "buffer_capacity": 100, "agent": AgentConfig(hidden=(32, 32))}


def _tiny(env, total, **kw):
    return BehaviourConfig(env, total_steps=total, **{**TINY, **kw})


class Stop(Exception):
    pass


def test_resume_is_exact(tmp_path, monkeypatch):
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path / "a"))
    ref = train_behaviour(_tiny("hopper", 170))
    ref_state = torch.load(run_dir("hopper") / "state.pt", weights_only=True)

    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path / "b"))

    def crash(step, total, ev):  # dies after the eval at 120, before that step's checkpoint
        if ev is not None and step == 120:
            raise Stop

    with pytest.raises(Stop):
        train_behaviour(_tiny("hopper", 170), crash)
    assert torch.load(run_dir("hopper") / "state.pt", weights_only=True)["step"] == 80
    train_behaviour(_tiny("hopper", 130))  # stops between checkpoints: extended below from step 130
    out = train_behaviour(_tiny("hopper", 170))
    state = torch.load(run_dir("hopper") / "state.pt", weights_only=True)
    assert state["step"] == 170 and out["step"] == 170
    for part in ("actor", "critic", "critic_target"):
        for k, v in ref_state["agent"][part].items():
            assert torch.equal(v, state["agent"][part][k]), (part, k)
    assert torch.equal(ref_state["agent"]["log_alpha"], state["agent"]["log_alpha"])
    for gen in ("gen_act", "gen_buf"):  # the acting and batch streams, and the agent's update noise
        assert torch.equal(ref_state[gen], state[gen])
    assert torch.equal(ref_state["agent"]["rng"], state["agent"]["rng"])
    scores = {h["step"]: h["normalized_mean"] for h in out["history"]}
    assert [(h["step"], h["normalized_mean"]) for h in ref["history"]] == \
        [(s, scores[s]) for s in (40, 80, 120, 160, 170)]
    assert 130 in scores  # the extra end-of-budget snapshot of the shorter run
    with pytest.raises(OceanBenchError, match="other settings"):
        train_behaviour(_tiny("hopper", 200, seed=1))
    # a budget below the current step ends the run where it is (nothing trained, budget recorded)
    train_behaviour(_tiny("hopper", 150))
    after = torch.load(run_dir("hopper") / "state.pt", weights_only=True)
    assert after["step"] == 170 and after["total_steps"] == 150
    assert torch.equal(after["agent"]["log_alpha"], state["agent"]["log_alpha"])
    from ocean_bench.behaviour_policy import read_history

    step, _, _, budget = read_history("hopper")
    assert step >= budget
    # a checkpoint of the single-actor agent (before populations) is refused in one line, not misread
    old = {k: v for k, v in after.items() if k != "layout"}
    torch.save(old, run_dir("hopper") / "state.pt")
    with pytest.raises(OceanBenchError, match=r"older layout .*delete .* to start over$"):
        train_behaviour(_tiny("hopper", 200))


def test_snapshot_roundtrips_through_fp16_and_weights_only(tmp_path):
    torch.manual_seed(0)
    actor = EnsembleTanhGaussianActor(1, 11, 3, (32, 32))
    state = snapshot_state(actor, "hopper", 1234, (32, 32))
    assert (state["obs_dim"], state["act_dim"]) == (11, 3)
    save_snapshot(state, tmp_path / "s.pt")
    raw = torch.load(tmp_path / "s.pt", weights_only=True)
    assert all(v.dtype == torch.float16 for v in raw["state_dict"].values())
    # the shipped layout: the single actor's nn.Linear keys and (out, in) weights
    assert {k: tuple(v.shape) for k, v in raw["state_dict"].items()} == \
        {k: tuple(v.shape) for k, v in TanhGaussianActor(11, 3, (32, 32)).state_dict().items()}
    rng_before = torch.get_rng_state()
    loaded = actor_from_state(load_snapshot(tmp_path / "s.pt"))
    assert torch.equal(rng_before, torch.get_rng_state())  # loading never moves the training RNG
    for k, v in single_actor_state(actor).items():
        assert torch.equal(loaded.state_dict()[k], v.half().float())
    obs = torch.randn(5, 11)
    assert torch.allclose(loaded(obs)[2], actor(obs[None], deterministic=True)[2][0], atol=1e-2)
    (tmp_path / "bad.pt").write_bytes(b"nope")
    with pytest.raises(OceanBenchError, match="unreadable"):
        load_snapshot(tmp_path / "bad.pt")


def test_snapshot_of_a_trained_population_actor_acts_as_that_seed():
    """Seed 7's member of a trained 2-seed SAC, as a TanhGaussianActor: the same mean and sampled
    actions (same noise) as the population actor, exactly up to float rounding in fp32 and up to
    fp16 rounding of the weights through a snapshot."""
    from ocean_bench.agents.sac import SAC

    sac = SAC(AgentConfig(hidden=(32, 32), actor_lr=1e-2), 11, 3, seeds=[3, 7])
    data = SeedGenerators([3, 7])
    batch = {"observations": data.randn(64, 11), "actions": data.rand(64, 3) * 2 - 1, "rewards": data.randn(64),
             "next_observations": data.randn(64, 11), "terminals": torch.zeros(2, 64)}
    w0 = sac.actor.net.out.weight.detach().clone()
    for _ in range(20):
        sac.update(batch)
    assert not torch.equal(sac.actor.net.out.weight, w0)
    obs = torch.randn(40, 11) * 3
    with torch.no_grad():
        sample, _, mean = sac.actor(obs.expand(2, 40, 11), SeedGenerators([3, 7], offset=5))
        exact = TanhGaussianActor(11, 3, (32, 32))
        exact.load_state_dict(single_actor_state(sac.actor, member=1))
        s1, _, m1 = exact(obs, torch.Generator().manual_seed(7 + 5))
        torch.testing.assert_close(m1, mean[1])
        torch.testing.assert_close(s1, sample[1])
        assert not torch.allclose(m1, mean[0], atol=1e-3)  # the other seed's member acts otherwise
        snap = actor_from_state(snapshot_state(sac.actor, "hopper", 20, (32, 32), member=1))
        s2, _, m2 = snap(obs, torch.Generator().manual_seed(7 + 5))
        torch.testing.assert_close(m2, mean[1], atol=1e-2, rtol=0)
        torch.testing.assert_close(s2, sample[1], atol=1e-2, rtol=0)


def test_replay_segments_follow_d4rl_recipe():
    hist = [{"step": s} for s in (10, 20, 30, 40, 50)]
    assert replay_segments(hist, start_steps=5, medium_step=30, replay_snapshots=2) == [(None, 5), (10, 5), (30, 20)]
    segs = replay_segments(hist, start_steps=5, medium_step=50, replay_snapshots=3)
    assert segs == [(None, 5), (10, 5), (30, 20), (50, 20)]
    assert sum(n for _, n in segs) == 50
    assert replay_segments(hist, start_steps=15, medium_step=10) == [(None, 10)]  # medium before training began
    with pytest.raises(OceanBenchError, match="step 35"):
        replay_segments(hist, start_steps=5, medium_step=35)


def test_first_reaching_scores_lazily_in_training_order():
    hist = [{"step": s, "normalized_mean": d} for s, d in [(10, 5.0), (20, 50.0), (30, 20.0), (40, 60.0)]]
    stoch = {10: 1.0, 20: 9.0, 30: 15.0, 40: 30.0}  # the stochastic score, not the deterministic one, decides
    calls = []

    def score(h):
        calls.append(h["step"])
        return {"normalized_mean": stoch[h["step"]], "length_mean": 1000.0}

    entry, scanned = first_reaching(hist, 12.0, score)
    assert entry["step"] == 30 and calls == [10, 20, 30]
    assert [c["stochastic_normalized"] for c in scanned] == [1.0, 9.0, 15.0]
    assert scanned[1]["normalized"] == 50.0
    with pytest.raises(OceanBenchError, match=r"target 31\.0 \(best 30\.0 at step 40\); train longer"):
        first_reaching(hist, 31.0, score)


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """Tiny trained and exported behaviour files for hopper and halfcheetah."""
    root = tmp_path_factory.mktemp("behaviour")
    mp = pytest.MonkeyPatch()
    mp.setenv("OCEAN_BENCH_CACHE", str(root / "cache"))
    mp.setenv("OCEAN_BENCH_BEHAVIOUR_DIR", str(root / "ship"))
    for env in ("hopper", "halfcheetah"):
        train_behaviour(_tiny(env, 130, eval_every=20, start_steps=10))
        export_behaviour(env, replay_snapshots=3)
    yield root / "ship"
    mp.undo()


def _episode_ends(ds):
    return np.flatnonzero(ds.terminals | ds.timeouts)


def test_shipped_record_names_its_files(shipped):
    rec = json.loads((shipped / "hopper" / "behaviour.json").read_text())
    assert rec["steps_trained"] == 130 and len(rec["snapshots"]) == 7
    assert rec["replay"][0] == {"policy": "uniform", "steps": min(10, rec["medium"]["step"]), "snapshot_step": None}
    trained = rec["medium"]["step"] > rec["config"]["start_steps"]
    assert rec["replay"][-1]["policy"] == ("medium.pt" if trained else "uniform")
    assert sum(s["steps"] for s in rec["replay"]) == rec["medium"]["step"]
    for seg in rec["replay"][1:]:
        assert (shipped / "hopper" / seg["policy"]).exists()


def test_policy_data_is_deterministic_with_d4rl_semantics(shipped):
    a = generate_policy_data("hopper-medium-v2", 2000, seed=0)
    assert a.fingerprint == generate_policy_data("hopper-medium-v2", 2000, seed=0).fingerprint
    assert a.fingerprint != generate_policy_data("hopper-medium-v2", 2000, seed=1).fingerprint
    assert a.fingerprint != generate_policy_data("hopper-expert-v2", 2000, seed=0).fingerprint
    assert a.observations.shape[1:] == (11,) and a.actions.shape[1:] == (3,)
    assert np.abs(a.actions).max() <= 1
    # terminals are the env's own termination (hopper falls), never also a timeout
    assert a.terminals.sum() > 0 and not (a.terminals & a.timeouts).any()
    assert np.array_equal(hopper_terminated(torch.as_tensor(a.next_observations)).numpy(), a.terminals)
    ends = _episode_ends(a)
    inside = np.ones(len(a), bool)
    inside[ends] = False
    np.testing.assert_array_equal(a.next_observations[:-1][inside[:-1]], a.observations[1:][inside[:-1]])
    # sizes are whole episodes, and a smaller size is a prefix of a larger one
    assert len(a) <= 2000 and ends[-1] == len(a) - 1
    small = generate_policy_data("hopper-medium-v2", 700, seed=0)
    assert len(small) <= 700 and _episode_ends(small)[-1] == len(small) - 1
    np.testing.assert_array_equal(small.observations, a.observations[: len(small)])


def test_halfcheetah_policy_episodes_time_out_at_1000(shipped):
    ds = generate_policy_data("halfcheetah-expert-v2", 2500, seed=0)
    assert len(ds) == 2000 and ds.terminals.sum() == 0
    assert np.flatnonzero(ds.timeouts).tolist() == [999, 1999]
    one = generate_policy_data("halfcheetah-medium-v2", 10, seed=0)  # at least one whole episode
    assert len(one) == 1000 and one.timeouts[-1]


def test_medium_expert_is_the_concatenation(shipped):
    me = load_builtin("hopper-medium-expert-v2", 2000, seed=0)
    med = load_builtin("hopper-medium-v2", 1000, seed=0)
    exp = load_builtin("hopper-expert-v2", 1000, seed=0)
    for k in FIELDS:
        np.testing.assert_array_equal(getattr(me, k), np.concatenate([getattr(med, k), getattr(exp, k)]))
    assert load_builtin("hopper-medium-expert-v2", 2000, seed=0).fingerprint == me.fingerprint  # from cache


def test_medium_replay_follows_the_record(shipped):
    rec = json.loads((shipped / "hopper" / "behaviour.json").read_text())
    full = generate_policy_data("hopper-medium-replay-v2", None, seed=0)
    natural = sum(s["steps"] for s in rec["replay"])
    assert len(full) <= natural and _episode_ends(full)[-1] == len(full) - 1
    big = generate_policy_data("hopper-medium-replay-v2", 2000, seed=0)
    assert len(big) <= 2000 and _episode_ends(big)[-1] == len(big) - 1
    assert big.fingerprint == generate_policy_data("hopper-medium-replay-v2", 2000, seed=0).fingerprint


def test_missing_snapshots_are_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("OCEAN_BENCH_BEHAVIOUR_DIR", str(tmp_path / "none"))
    with pytest.raises(OceanBenchError, match=r"behaviour\.json.*train-behaviour walker2d") as exc:
        load_builtin("walker2d-medium-v2", 100)
    assert "\n" not in str(exc.value)
    (tmp_path / "none" / "walker2d").mkdir(parents=True)
    (tmp_path / "none" / "walker2d" / "behaviour.json").write_text(json.dumps({"replay": []}))
    with pytest.raises(OceanBenchError, match=r"medium\.pt.*ocean-bench data train-behaviour walker2d"):
        load_builtin("walker2d-medium-expert-v2", 100)
    res = CliRunner().invoke(app, ["data", "generate", "walker2d-expert-v2", "--size", "100"])
    assert res.exit_code == 2 and "expert.pt" in res.stderr


def test_cli_generate_and_list_show_all_builtin_sets(shipped, monkeypatch):
    from ocean_bench.cli import data as cli_data

    monkeypatch.setattr(cli_data.console, "width", 250)
    res = CliRunner().invoke(app, ["data", "generate", "hopper-medium-v2", "--size", "1500"])
    assert res.exit_code == 0, res.output
    ds = load_builtin("hopper-medium-v2", 1500)
    assert f"{len(ds):,} transitions" in res.stdout and f"{ds.fingerprint} (no record)" in res.stdout
    for flags, status in ((["--record-fingerprint"], "recorded now"), ([], "as recorded")):
        res = CliRunner().invoke(app, ["data", "generate", "hopper-medium-v2", "--size", "1500", *flags])
        assert res.exit_code == 0 and f"cached  {len(ds):,} transitions" in res.stdout, res.output
        assert f"{ds.fingerprint} ({status})" in res.stdout
    path = builtin_path("hopper-medium-v2", 1500)  # a copy made "from older snapshots" shows as stale
    old = path.with_name(path.name.replace(f"-p{policy_key('hopper-medium-v2')}", "-p00000000"))
    shutil.copyfile(path, old)
    res = CliRunner().invoke(app, ["data", "list"])
    assert res.exit_code == 0, res.output
    rows = [line.split() for line in res.stdout.splitlines() if line.split() and line.split()[0] in all_task_names()]
    builtin = {r[0]: r for r in rows if r[1] == "builtin"}
    assert set(builtin) == set(all_task_names())
    medium_rows = {r[-1]: r for r in rows if r[:2] == ["hopper-medium-v2", "builtin"]}
    assert medium_rows[path.name][2] == "cached" and medium_rows[path.name][3] == f"{len(ds):,}"
    assert medium_rows[old.name][2] == "stale"
    assert builtin["walker2d-expert-v2"][2] == "no" and "walker2d" in builtin["walker2d-expert-v2"][-1]
    assert builtin["halfcheetah-medium-replay-v2"][-1] == "halfcheetah-medium-replay-v2"  # "generate <task>"


def test_export_without_expert_keeps_expert_kinds_unavailable(shipped, tmp_path, monkeypatch):
    rec = export_behaviour("hopper", dest=tmp_path, expert=False)
    assert rec["expert"] is None and not (tmp_path / "hopper" / "expert.pt").exists()
    monkeypatch.setenv("OCEAN_BENCH_BEHAVIOUR_DIR", str(tmp_path))
    assert len(generate_policy_data("hopper-medium-v2", 500)) <= 500
    for task in ("hopper-expert-v2", "hopper-medium-expert-v2"):
        with pytest.raises(OceanBenchError, match=r"expert\.pt.*train-behaviour hopper"):
            load_builtin(task, 500)


def test_expert_is_the_best_stochastic_policy_among_near_best_snapshots(shipped):
    """expert.pt: of the snapshots within 0.9 x the best deterministic score, the one whose
    stochastic policy (which samples the expert data) scores best; scores are seeded."""
    from ocean_bench.behaviour_policy import EXPERT_CANDIDATES_WITHIN, choose_expert, read_history, stochastic_score

    rec = json.loads((shipped / "hopper" / "behaviour.json").read_text())
    _, history, _, _ = read_history("hopper")
    best = max(h["normalized_mean"] for h in history)
    cands = rec["expert_candidates"]
    assert [c["step"] for c in cands] == [h["step"] for h in history
                                          if h["normalized_mean"] >= EXPERT_CANDIDATES_WITHIN * best]
    top = max(c["stochastic_normalized"] for c in cands)
    assert rec["expert"]["stochastic_normalized"] == top
    assert rec["expert"]["step"] == next(c["step"] for c in cands if c["stochastic_normalized"] == top)
    entry, again = choose_expert("hopper", history)
    assert again == cands and entry["step"] == rec["expert"]["step"]
    snap = history[-1]["snapshot"]
    assert stochastic_score("hopper", snap, 2) == stochastic_score("hopper", snap, 2)


def test_medium_is_the_first_snapshot_whose_stochastic_policy_reaches_a_third_of_the_expert(shipped):
    from ocean_bench.behaviour_policy import STOCHASTIC_EPISODES, read_history, stochastic_score

    for env in ("hopper", "halfcheetah"):
        rec = json.loads((shipped / env / "behaviour.json").read_text())
        target = rec["medium_target_normalized"]
        ref = rec["expert"]["stochastic_normalized"]
        assert target == pytest.approx(min(ref / 3, ref))
        scan = rec["medium_scan"]
        _, history, _, _ = read_history(env)
        assert [c["step"] for c in scan] == [h["step"] for h in history][:len(scan)]  # training order, from the start
        assert scan[-1]["step"] == rec["medium"]["step"] and scan[-1]["stochastic_normalized"] >= target
        assert all(c["stochastic_normalized"] < target for c in scan[:-1])
        assert rec["medium"]["stochastic_normalized"] == scan[-1]["stochastic_normalized"]
        snap = next(h["snapshot"] for h in history if h["step"] == rec["medium"]["step"])
        assert stochastic_score(env, snap, STOCHASTIC_EPISODES)["normalized_mean"] == scan[-1]["stochastic_normalized"]
