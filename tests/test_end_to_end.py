"""End-to-end: a tiny MOPO run from spec to Parquet; determinism; the CLI's errors."""

import contextlib
import io
import math

import pandas as pd
import pytest
from typer.testing import CliRunner

from ocean_bench.cli import app
from ocean_bench.config import AgentConfig, DataSpec, DynamicsConfig, RolloutConfig, RunSpec
from ocean_bench.record import COLUMNS as RECORD_COLUMNS
from ocean_bench.store import read_manifest
from ocean_bench.train import run

EXPECTED_COLUMNS = {
    "run_id", "suite", "task", "algo", "rollout", "n", "delta", "u_T", "selection", "estimator", "lam", "seed",
    "profile", "config_hash", "data_source", "data_fingerprint", "eval_env_id", "eval_model_file", "rollout_length",
    "penalty_coef", "step", "final",
    "eval_episodes", "normalized_score_mean", "normalized_score_std", "return_mean", "return_std",
    "episode_length_mean", "actor_loss", "critic_loss", "alpha", "q_mean", "rollout_transitions",
    "rollout_frac_explored", "rollout_frac_truncated", "rollout_mean_length", "rollout_u_policy_q10",
    "rollout_u_policy_q50", "rollout_u_policy_q90", "rollout_u_stored_q10", "rollout_u_stored_q50",
    "rollout_u_stored_q90", "rollout_u_max", "dynamics_holdout_mse", "wall_time_s", "cql_weight", "adv_weight",
    "cql_gap", "cql_alpha", "adv_loss", "nll_loss", "tail", "tail_score", "noise_centre", "uncertainty_scope",
    "score_reference", "score_ref_min", "score_ref_max", *RECORD_COLUMNS.values(),
}


def tiny_spec(strategy="mbpo", seed=0, task="hopper-random-v2") -> RunSpec:
    return RunSpec(
        data=DataSpec(task=task, size=4000),
        dynamics=DynamicsConfig(max_epochs=2),
        agent=AgentConfig(rollout_batch_size=400, rollout_freq=100),
        rollout=RolloutConfig(strategy=strategy),
        seed=seed, profile="test", suite="test", total_steps=200, eval_every=100, eval_episodes=2,
        final_eval_episodes=2)


def test_run_writes_parquet_and_manifest(tmp_path):
    spec = tiny_spec()
    df = run(spec, tmp_path)
    loaded = pd.read_parquet(tmp_path)  # the whole results folder loads
    assert set(loaded.columns) == EXPECTED_COLUMNS
    assert len(loaded) == 2 and loaded["step"].tolist() == [100, 200] and loaded["final"].tolist() == [False, True]
    assert all(math.isfinite(v) for v in loaded["normalized_score_mean"])
    assert (loaded["rollout_transitions"] > 0).all()
    assert (loaded["rollout_mean_length"] <= loaded["rollout_length"]).all()
    man = read_manifest(tmp_path, "test", spec.run_id)
    assert man["status"] == "done" and man["config_hash"] == spec.config_hash
    assert man["config"]["rollout"]["strategy"] == "mbpo" and "torch" in man["versions"]
    assert man["data"]["fingerprint"] == df["data_fingerprint"].iloc[0]
    assert not list(tmp_path.rglob("*.tmp*"))
    assert set(zip(loaded["eval_env_id"], loaded["eval_model_file"])) == {("Hopper-v5", "hopper.xml")}
    assert man["eval_env"] == {"id": "Hopper-v5", "model_file": "hopper.xml", "kwargs": {}}


@pytest.mark.slow
def test_d4rl_walker2d_run_is_evaluated_on_the_model_that_made_the_data(tmp_path, monkeypatch):
    from dataclasses import replace

    from h5_fixtures import d4rl_arrays, write_d4rl

    from ocean_bench.data.d4rl import d4rl_path

    task = "walker2d-medium-v2"
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    write_d4rl(d4rl_path(task), d4rl_arrays(obs_dim=17, act_dim=6, episodes=[(1000, "timeout")] * 3, nq=9, nv=9))
    spec = tiny_spec(task=task)
    spec = replace(spec, data=replace(spec.data, source="d4rl"))
    df = run(spec, tmp_path / "results")
    assert (df["data_source"] == "d4rl").all()
    assert set(zip(df["eval_env_id"], df["eval_model_file"])) == {("Walker2d-v4", "walker2d.xml")}
    assert read_manifest(tmp_path / "results", "test", spec.run_id)["eval_env"]["id"] == "Walker2d-v4"


def test_same_seed_same_numbers(tmp_path):
    a = run(tiny_spec(seed=1), tmp_path / "a")
    b = run(tiny_spec(seed=1), tmp_path / "b")  # second run loads the cached model
    cols = ["normalized_score_mean", "return_mean", "actor_loss", "critic_loss", "rollout_transitions"]
    pd.testing.assert_frame_equal(a[cols], b[cols])
    c = run(tiny_spec(seed=2), tmp_path / "c")
    assert not a["critic_loss"].equals(c["critic_loss"])


@pytest.mark.slow
def test_ocean_run_records_plausible_rollout_stats(tmp_path):
    df = run(tiny_spec("ocean", task="walker2d-random-v2"), tmp_path)
    assert (df["rollout_frac_explored"] > 0).all() and (df["rollout_frac_explored"] < 1).all()
    assert (df["rollout_mean_length"] <= df["rollout_length"]).all()
    assert df["rollout_u_max"].notna().all()


runner = CliRunner()


@pytest.mark.parametrize("args,needle", [
    (["--task", "hopper-nope-v2"], "hopper-medium-replay-v2"),
    (["--algo", "dqn"], "valid: mopo"),
    (["--rollout", "greedy"], "mbpo, ocean, noise, truncation"),
    (["--delta", "big"], "--delta"),
    (["--profile", "huge"], "paper, mini, evidence, smoke"),
])
def test_cli_bad_input_is_one_line_exit_2(args, needle, tmp_path):
    res = runner.invoke(app, ["run", "single", *args, "--results", str(tmp_path)])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("error:")


def test_cli_run_single(tmp_path):
    res = runner.invoke(app, ["run", "single", "--task", "hopper-random-v2", "--profile", "smoke", "--steps", "100",
                              "--results", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "normalized score" in res.output
    df = pd.read_parquet(tmp_path)
    assert df["profile"].unique().tolist() == ["smoke"] and df["final"].iloc[-1]


class _Interrupt(Exception):
    pass


def assert_resumes_identically(spec: RunSpec, tmp_path, kill_at: int = 250, resumed_from: int = 200):
    """Run ``spec`` once through; run it again but stop it at step ``kill_at``, then rerun: the
    rerun must resume from the checkpoint at ``resumed_from`` and give the same rows."""
    full = run(spec, tmp_path / "full")

    def stop(phase, done, total):
        if phase == "train" and done == kill_at:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        run(spec, tmp_path / "cut", stop)
    assert read_manifest(tmp_path / "cut", spec.suite, spec.run_id)["status"] == "failed"
    assert (tmp_path / "cut" / spec.suite / "_checkpoints" / f"{spec.run_id}.pt").exists()
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        resumed = run(spec, tmp_path / "cut")
    assert f"resumed {spec.run_id} from step {resumed_from}\n" in said.getvalue()  # a resume says so
    assert read_manifest(tmp_path / "cut", spec.suite, spec.run_id)["resumed_from_step"] == resumed_from
    cols = [c for c in full.columns if c != "wall_time_s"]
    pd.testing.assert_frame_equal(full[cols], resumed[cols])
    assert not (tmp_path / "cut" / spec.suite / "_checkpoints" / f"{spec.run_id}.pt").exists()


@pytest.mark.parametrize("strategy", ["mbpo", pytest.param("ocean", marks=pytest.mark.slow)])
def test_interrupted_run_resumes_to_identical_numbers(tmp_path, strategy):
    assert_resumes_identically(RunSpec(**{**tiny_spec(strategy).__dict__, "total_steps": 300}), tmp_path)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:.*NaN value")
def test_nan_divergence_is_a_clear_failure_and_keeps_other_results(tmp_path, monkeypatch):
    from ocean_bench.agents.mopo import MOPO
    from ocean_bench.train import RunDiverged

    ok = run(tiny_spec(seed=3), tmp_path)  # a finished run in the same store
    monkeypatch.setattr(MOPO, "model_reward", lambda self, r, u: r * float("nan"))
    spec = tiny_spec(seed=4)
    with pytest.raises(RunDiverged, match=r"diverged at step 100: non-finite .*critic_loss"):
        run(spec, tmp_path)
    man = read_manifest(tmp_path, "test", spec.run_id)
    assert man["status"] == "failed" and "diverged at step 100" in man["error"]
    assert pd.read_parquet(tmp_path)["run_id"].unique().tolist() == [ok["run_id"].iloc[0]]


@pytest.mark.filterwarnings("ignore:.*NaN value")
def test_divergence_is_caught_within_100_steps_not_at_the_next_evaluation(tmp_path, monkeypatch):
    from ocean_bench.agents.mopo import MOPO
    from ocean_bench.train import FINITE_CHECK_EVERY, RunDiverged

    updates = []
    update = MOPO.update
    monkeypatch.setattr(MOPO, "model_reward", lambda self, r, u: r * float("nan"))
    monkeypatch.setattr(MOPO, "update", lambda self, batch: updates.append(1) or update(self, batch))
    spec = RunSpec(**{**tiny_spec(seed=5).__dict__, "total_steps": 1000, "eval_every": 500})
    with pytest.raises(RunDiverged, match=rf"diverged at step {FINITE_CHECK_EVERY}: non-finite .*critic_loss"):
        run(spec, tmp_path)
    assert len(updates) == FINITE_CHECK_EVERY  # stopped at the first check, 400 steps before the evaluation
