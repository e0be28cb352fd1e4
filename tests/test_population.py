"""Population training end to end (issue 18): the seeds of a cell in one process give each seed's own
numbers, files, failures and checkpoints, as if it had trained alone."""

import math

import pandas as pd
import pytest
from test_end_to_end import tiny_spec

from ocean_bench.config import RunSpec
from ocean_bench.store import read_manifest
from ocean_bench.train import run, run_population


def _rows(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=["wall_time_s"]).reset_index(drop=True)


def _assert_same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """The rows of two runs, bit for bit (pandas' default would allow a relative 1e-5)."""
    pd.testing.assert_frame_equal(_rows(a), _rows(b), check_exact=True)


def _odd(spec: RunSpec, **kw) -> RunSpec:
    """``spec`` with 5 final episodes (an evaluation batch that is no multiple of 16 rows)."""
    return RunSpec(**{**spec.__dict__, "final_eval_episodes": 5, **kw})


@pytest.mark.slow
def test_a_seed_trained_in_a_population_equals_the_seed_trained_alone(tmp_path):
    """Seed 3 of a MOPO+OCEAN population of seeds 0..7 (one batched agent, one shared model, one
    batched evaluation) has exactly the rows of seed 3 trained alone: its own random streams, its own
    slice of every batched computation. Run ids and files are per seed."""
    specs = [_odd(tiny_spec("ocean", seed=s)) for s in range(8)]
    pop = run_population(specs, tmp_path / "pop")
    alone = run(specs[3], tmp_path / "alone")
    _assert_same(pop[specs[3].run_id], alone)
    assert len({float(df["normalized_score_mean"].iloc[-1]) for df in pop.values()}) > 1  # seeds differ
    for s in specs:
        man = read_manifest(tmp_path / "pop", s.suite, s.run_id)
        assert man["status"] == "done" and man["population"] == list(range(8))
    assert sorted(pd.read_parquet(tmp_path / "pop")["run_id"].unique()) == sorted(s.run_id for s in specs)


class _Interrupt(Exception):
    pass


def _stop_at(step):
    def progress(spec, phase, done, total):
        if phase == "train" and done == step:
            raise _Interrupt
    return progress


@pytest.mark.slow
def test_an_interrupted_population_resumes_every_seed_to_identical_numbers(tmp_path):
    """Stopped at step 250 (checkpoints at 200), the population reruns from step 200 with every seed's
    rows equal to an uninterrupted population's; a seed's checkpoint is its own, so the seed can also
    resume alone from it."""
    specs = [_odd(tiny_spec("ocean", seed=s), total_steps=300) for s in (0, 1, 2)]
    full = run_population(specs, tmp_path / "full")
    with pytest.raises(_Interrupt):
        run_population(specs, tmp_path / "cut", _stop_at(250))
    for s in specs:
        assert read_manifest(tmp_path / "cut", s.suite, s.run_id)["status"] == "failed"
        assert (tmp_path / "cut" / s.suite / "_checkpoints" / f"{s.run_id}.pt").exists()
    # seed 2 alone resumes from its own slice of the population's checkpoint
    alone = run(specs[2], tmp_path / "cut")
    assert read_manifest(tmp_path / "cut", specs[2].suite, specs[2].run_id)["resumed_from_step"] == 200
    _assert_same(alone, full[specs[2].run_id])
    resumed = run_population(specs[:2], tmp_path / "cut")
    for s in specs[:2]:
        assert read_manifest(tmp_path / "cut", s.suite, s.run_id)["resumed_from_step"] == 200
        _assert_same(resumed[s.run_id], full[s.run_id])
        assert not (tmp_path / "cut" / s.suite / "_checkpoints" / f"{s.run_id}.pt").exists()


@pytest.mark.slow
def test_a_damaged_checkpoint_restarts_only_its_own_seed(tmp_path, capsys):
    """Stopped at step 150 (checkpoints at 100), then seed 1's checkpoint cut short: seeds 0 and 2 resume
    from step 100, seed 1 trains again from step 0, and every seed's rows equal an uninterrupted
    population's (issue 32: the valid checkpoints were thrown away and every seed restarted)."""
    specs = [_odd(tiny_spec("mbpo", seed=s), total_steps=200, checkpoint_every=100) for s in (0, 1, 2)]
    full = run_population(specs, tmp_path / "full")
    with pytest.raises(_Interrupt):
        run_population(specs, tmp_path / "cut", _stop_at(150))
    damaged = tmp_path / "cut" / specs[1].suite / "_checkpoints" / f"{specs[1].run_id}.pt"
    damaged.write_bytes(damaged.read_bytes()[:200])
    resumed = run_population(specs, tmp_path / "cut")
    err = capsys.readouterr().err
    assert f"checkpoint {damaged} is unreadable" in err and "seeds 0, 2 resume from step 100" in err
    for s, start in zip(specs, (100, 0, 100)):
        assert read_manifest(tmp_path / "cut", s.suite, s.run_id)["resumed_from_step"] == start
        _assert_same(resumed[s.run_id], full[s.run_id])


@pytest.mark.slow
def test_a_diverging_seed_fails_alone_and_its_companions_finish_unchanged(tmp_path, monkeypatch):
    """Seed 1's model rewards turn NaN: seed 1 fails with the divergence, seeds 0 and 2 finish with the
    numbers they have without it (a seed's failure does not touch its companions' computations)."""
    from ocean_bench.agents.mopo import MOPO

    specs = [tiny_spec("mbpo", seed=s) for s in (0, 1, 2)]
    clean = run_population(specs, tmp_path / "clean")
    reward = MOPO.model_reward

    def poisoned(self, rewards, u):
        r = reward(self, rewards, u).clone()
        r[self.seeds.index(1)] = math.nan
        return r

    monkeypatch.setattr(MOPO, "model_reward", poisoned)
    out = run_population(specs, tmp_path / "bad")
    assert isinstance(out[specs[1].run_id], Exception) and "diverged at step 100" in str(out[specs[1].run_id])
    man = read_manifest(tmp_path / "bad", specs[1].suite, specs[1].run_id)
    assert man["status"] == "failed" and "non-finite" in man["error"]
    for s in (specs[0], specs[2]):
        _assert_same(out[s.run_id], clean[s.run_id])
    assert specs[1].run_id not in set(pd.read_parquet(tmp_path / "bad")["run_id"])


def test_a_population_is_seeds_of_one_cell():
    from ocean_bench import OceanBenchError

    with pytest.raises(OceanBenchError, match="differ in their seed only"):
        run_population([tiny_spec("mbpo", seed=0), tiny_spec("ocean", seed=1)], "unused")
    with pytest.raises(OceanBenchError, match="differ in their seed only"):
        run_population([tiny_spec("mbpo", seed=0), tiny_spec("mbpo", seed=0)], "unused")
