"""Figure 1: the rollouts after training (on a closed-form model of the maze), their file in the
store, the report's panels and table, damaged files and bad requests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from report_fixtures import write_synthetic_run

from ocean_bench import OceanBenchError, maze
from ocean_bench.config import RolloutConfig, RunSpec
from ocean_bench.dynamics.ensemble import ModelStep
from ocean_bench.report import write_report
from ocean_bench.report.fig1 import metrics
from ocean_bench.rng import SeedGenerators
from ocean_bench.rollout.figure import DATASET_ROWS, figure_rollouts
from ocean_bench.store import read_rollouts, rollouts_path, write_rollouts

TASK = "maze2d-umaze-v1"


class PointModel:
    """The maze's kinematics without walls, in :class:`DynamicsModel`'s interface: x, y move by
    0.1 a per step; velocities are a; u(s, a) = |a|."""

    num_elites = 2

    def random_members(self, rng, n):
        return rng.randint(self.num_elites, n)

    def uncertainty(self, obs, act, estimator):
        return torch.linalg.vector_norm(act, dim=-1)

    def step(self, obs, act, member, estimators, noise):
        nxt = torch.cat([obs[:, :2] + 0.1 * act, act], dim=1)
        u = self.uncertainty(obs, act, None)
        done = torch.zeros(len(obs), dtype=torch.bool)
        return ModelStep(nxt, torch.zeros(len(obs)), done, {e: u for e in estimators})


def push(obs, rng):
    """Always +x, the deterministic action too."""
    a = torch.zeros(*obs.shape[:2], 2)
    a[..., 0] = 1.0
    return a, a


def _rollouts(seeds=(0, 1), horizon=20, states=50):
    d = maze.generate(3000, seed=5)
    data, acts = torch.as_tensor(d["observations"]), torch.as_tensor(d["actions"])
    cfg = RolloutConfig(figure_horizon=horizon, figure_states=states)
    rng = SeedGenerators(list(seeds), "cpu")

    def sample(n, g):
        idx = g.randint(len(data), n)
        return data[idx]

    return figure_rollouts(cfg, push, "max_aleatoric", PointModel(), data, acts, sample, rng,
                           [f"run-s{s}" for s in seeds])


def test_figure_rollouts_hold_every_kind_and_step():
    frames = _rollouts()
    assert len(frames) == 2
    df = frames[0]
    assert set(df["run_id"]) == {"run-s0"}
    counts = df.groupby("kind").size().to_dict()
    assert counts["dataset"] == DATASET_ROWS and counts["start"] == 50
    assert counts["policy"] == counts["random"] == 50 * 20 and 0 < counts["ocean"] <= 50 * 20
    pol = df[df["kind"] == "policy"]
    assert sorted(set(pol["step"])) == list(range(1, 21)) and sorted(set(pol["start"])) == list(range(50))
    # the policy's first predicted state is its start moved 0.1 along x
    starts = df[df["kind"] == "start"].set_index("start")
    first = pol[pol["step"] == 1].set_index("start")
    np.testing.assert_allclose(first["obs_0"], starts["obs_0"] + 0.1, atol=1e-6)
    np.testing.assert_allclose(first["obs_1"], starts["obs_1"], atol=1e-6)
    assert not frames[0][["obs_0", "obs_1"]].equals(frames[1][["obs_0", "obs_1"]])  # each seed its own draws


def test_random_rollouts_cover_more_squares_than_always_pushing_one_way():
    df = _rollouts(seeds=(0,), horizon=50, states=200)[0]
    m = {k: metrics(df.loc[df["kind"] == k, ["obs_0", "obs_1"]].to_numpy(float)) for k in ("policy", "random")}
    assert m["random"]["squares"] > m["policy"]["squares"] + 0.1
    assert m["policy"]["outside"] > m["random"]["outside"]  # pushing +x for 50 steps leaves the world
    for v in m.values():
        assert v["goal_arm"] + v["bridge"] + v["opposite_arm"] + v["outside"] == pytest.approx(1.0)


def _store(root: Path, seeds=(0, 1, 2)) -> list[str]:
    frames = _rollouts(seeds=seeds)
    ids = []
    for seed, df in zip(seeds, frames):
        rid = write_synthetic_run(root, "fig1", TASK, "mopo", "mbpo", seed, [10.0, 12.0], profile="test",
                                  source="builtin")
        write_rollouts(root, "fig1", rid, df.assign(run_id=rid))
        ids.append(rid)
    return ids


def test_report_draws_three_panels_and_the_table(tmp_path):
    ids = _store(tmp_path / "results")
    files = write_report(tmp_path / "results", "fig1", tmp_path / "reports", profile="test")
    names = {f.name for f in files}
    assert {"fig1.png", "fig1.svg", "fig1.md", "index.html"} <= names
    table = (tmp_path / "reports" / "fig1" / "tables" / "fig1.md").read_text()
    for label in ("MOPO's policy", "uniform random actions", "MOPO+OCEAN", "dataset states"):
        assert label in table
    assert "H = 20 steps from N = 50 dataset states" in table and "3 seeds" in table
    html = (tmp_path / "reports" / "fig1" / "index.html").read_text()
    assert "Figure 1" in html and ids[0] in html


def test_a_damaged_rollouts_file_is_flagged_and_left_out(tmp_path):
    ids = _store(tmp_path / "results")
    rollouts_path(tmp_path / "results", "fig1", ids[1]).write_bytes(b"PAR1 torn")
    with pytest.raises(Exception, match="unreadable"):
        read_rollouts(rollouts_path(tmp_path / "results", "fig1", ids[1]))
    warned = []
    write_report(tmp_path / "results", "fig1", tmp_path / "reports", profile="test", warn=warned.append)
    assert any(f"Figure 1 leaves out seed 1 ({ids[1]}): rollouts file" in w and "unreadable" in w for w in warned)
    table = (tmp_path / "reports" / "fig1" / "tables" / "fig1.md").read_text()
    seeds, left_out = table.split("rollouts of H")[0].split("left out of every number")
    assert "2 seeds" in seeds and ids[1] not in seeds and "seed 1 (rollouts file" in left_out


@pytest.mark.parametrize("damage", ["missing", "nan"])
def test_a_missing_or_non_finite_rollouts_file_is_named_and_left_out_of_every_number(tmp_path, damage):
    """Before: a missing seed's file made the figure say "2 seeds" without naming it; a file of NaNs counted as
    100% in walls / off the map, and moved the dataset row."""
    import pandas as pd

    ids = _store(tmp_path / "results")
    whole = write_report(tmp_path / "results", "fig1", tmp_path / "whole", profile="test")
    assert whole
    path = rollouts_path(tmp_path / "results", "fig1", ids[2])
    if damage == "missing":
        path.unlink()
    else:
        df = pd.read_parquet(path)
        df[["obs_0", "obs_1"]] = float("nan")
        write_rollouts(tmp_path / "results", "fig1", ids[2], df)
    warned = []
    write_report(tmp_path / "results", "fig1", tmp_path / "cut", profile="test", warn=warned.append)
    why = "is missing" if damage == "missing" else "rows with non-finite positions"
    assert any(f"Figure 1 leaves out seed 2 ({ids[2]})" in w and why in w for w in warned), warned
    cut = (tmp_path / "cut" / "fig1" / "tables" / "fig1.md").read_text()
    assert "2 seeds" in cut and f"left out of every number: seed 2 (its rollouts file {path}" in cut
    # every number, the dataset row included, is the other two seeds' alone
    _store(tmp_path / "two", seeds=(0, 1))
    assert write_report(tmp_path / "two", "fig1", tmp_path / "ref", profile="test")
    rows = [ln for ln in cut.splitlines() if ln.startswith("| ")]
    ref_rows = [ln for ln in (tmp_path / "ref" / "fig1" / "tables" / "fig1.md").read_text().splitlines()
                if ln.startswith("| ")]
    assert len(rows) == 5 and rows == ref_rows


def test_with_every_rollouts_file_gone_the_report_says_why_figure1_is_missing(tmp_path):
    ids = _store(tmp_path / "results")
    for rid in ids:
        rollouts_path(tmp_path / "results", "fig1", rid).unlink()
    from ocean_bench.store import write_manifest

    for rid in ids:  # their configs asked for Figure 1's rollouts
        write_manifest(tmp_path / "results", "fig1", rid, {"run_id": rid, "status": "done",
                                                            "config": {"rollout": {"figure_horizon": 20}}})
    warned = []
    write_report(tmp_path / "results", "fig1", tmp_path / "reports", profile="test", warn=warned.append)
    report = (tmp_path / "reports" / "fig1" / "report.md").read_text()
    assert "Figure 1 is not drawn: none of the maze runs has a usable rollouts file" in report
    assert all(rid in report for rid in ids)


def test_a_suite_without_maze_runs_has_no_figure1(tmp_path):
    write_synthetic_run(tmp_path / "results", "other", "hopper-medium-v2", "mopo", "mbpo", 0, [10.0], profile="test")
    files = write_report(tmp_path / "results", "other", tmp_path / "reports", profile="test")
    assert "fig1.png" not in {f.name for f in files}


@pytest.mark.parametrize("key, value, what", [
    ("figure_horizon", 0, "rollout.figure_horizon must be in [1, 1000], got 0"),
    ("figure_horizon", -5, "rollout.figure_horizon must be in [1, 1000], got -5"),
    ("figure_horizon", 10 ** 6, "rollout.figure_horizon must be in [1, 1000], got 1000000"),
    ("figure_states", 0, "rollout.figure_states must be in [1, 10000], got 0"),
    ("figure_states", 10 ** 7, "rollout.figure_states must be in [1, 10000], got 10000000")])
def test_bad_horizon_or_states_is_one_line_and_exit_2(tmp_path, key, value, what):
    with pytest.raises(OceanBenchError, match=what.replace("[", r"\[").replace("]", r"\]")):
        RolloutConfig(**{key: value})
    suite = tmp_path / "bad.toml"
    suite.write_text(f'profile = "test"\nseeds = 1\n[defaults.data]\ntask = "{TASK}"\nsource = "builtin"\n'
                     f'[defaults.rollout]\n{key} = {value}\n[[matrix]]\nalgo = ["mopo"]\nrollout = ["mbpo"]\n')
    res = subprocess.run([sys.executable, "-m", "ocean_bench.cli", "run", "suite", str(suite), "--results",
                          str(tmp_path / "results")], capture_output=True, text=True)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and key in res.stderr
    assert not (tmp_path / "results").exists()


def test_figure1_asked_of_a_suite_without_maze_runs_is_refused(tmp_path):
    with pytest.raises(OceanBenchError, match="only for maze2d tasks"):
        RunSpec(rollout=RolloutConfig(figure_horizon=50))
    suite = tmp_path / "nomaze.toml"
    suite.write_text('profile = "test"\nseeds = 1\n[defaults.rollout]\nfigure_horizon = 50\n'
                     '[[matrix]]\ntask = ["hopper-random-v2"]\nalgo = ["mopo"]\nrollout = ["mbpo"]\n')
    res = subprocess.run([sys.executable, "-m", "ocean_bench.cli", "run", "suite", str(suite), "--results",
                          str(tmp_path / "results")], capture_output=True, text=True)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "only for maze2d tasks" in res.stderr and not (tmp_path / "results").exists()


def test_figure_keys_leave_run_ids_of_other_suites_alone():
    assert RunSpec().run_id == RunSpec(rollout=RolloutConfig(figure_horizon=None, figure_states=200)).run_id


@pytest.mark.slow
def test_fig1_suite_and_report_end_to_end(tmp_path, monkeypatch):
    """``run suite fig1 --profile test`` then ``report fig1 --profile test``: the panels and the table."""
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path / "cache"))
    env = {**__import__("os").environ, "OCEAN_BENCH_CACHE": str(tmp_path / "cache"),
           "D4RL_DATASET_DIR": str(tmp_path / "none"), "MINARI_DATASETS_PATH": str(tmp_path / "none")}
    cli = [sys.executable, "-m", "ocean_bench.cli"]
    run = subprocess.run(cli + ["run", "suite", "fig1", "--profile", "test", "--seeds", "0,1", "--threads", "1",
                                "--results", str(tmp_path / "results")], capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr
    rep = subprocess.run(cli + ["report", "fig1", "--profile", "test", "--results", str(tmp_path / "results"),
                                "--out", str(tmp_path / "reports")], capture_output=True, text=True, env=env)
    assert rep.returncode == 0, rep.stderr
    assert (tmp_path / "reports" / "fig1" / "figures" / "fig1.png").stat().st_size > 10_000
    table = (tmp_path / "reports" / "fig1" / "tables" / "fig1.md").read_text()
    assert "H = 50 steps from N = 200 dataset states" in table and "2 seeds" in table
    for rid in pd.read_parquet(next((tmp_path / "results" / "fig1" / "runs").glob("*.parquet")))["run_id"].unique():
        df = read_rollouts(rollouts_path(tmp_path / "results", "fig1", rid))
        assert set(df["kind"]) == {"dataset", "start", "policy", "random", "ocean"}


def test_the_committed_builtin_result_is_the_one_docs_state():
    """results/fig1-builtin renders, and docs/evidence.md's Figure 1 table holds its numbers."""
    from ocean_bench.report.fig1 import figure1
    from ocean_bench.report.results import load_results

    repo = Path(__file__).resolve().parents[1]
    res = load_results(repo / "results", "fig1-builtin")
    plot, grid = figure1(res)
    assert plot is not None and not res.notes
    doc = (repo / "docs" / "evidence.md").read_text().split("## Figure 1 on the built-in maze")[1]
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in doc.splitlines() if line.startswith("| ") and "[" in line}
    labels = {"dataset sample (2,000 per seed)": 0, "MOPO's policy": 1, "uniform random actions": 2,
              "MOPO+OCEAN's exploration": 3}
    assert set(rows) == set(labels)
    for label, i in labels.items():
        assert rows[label] == [e.text for e in grid.rows[i][1:]], label


def test_status_flags_a_damaged_rollouts_file_and_the_run_stays_done(tmp_path):
    import shutil

    repo = Path(__file__).resolve().parents[1]
    shutil.copytree(repo / "results" / "fig1-builtin", tmp_path / "fig1-builtin")
    victim = sorted((tmp_path / "fig1-builtin" / "_rollouts").glob("*.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    res = subprocess.run([sys.executable, "-m", "ocean_bench.cli", "status", "fig1-builtin", "--results",
                          str(tmp_path)], capture_output=True, text=True, cwd=repo, env={**__import__("os").environ,
                                                                                         "COLUMNS": "300"})
    assert res.returncode == 0, res.stderr
    assert "3 done" in res.stdout and "Figure 1 leaves it out" in res.stdout + res.stderr
