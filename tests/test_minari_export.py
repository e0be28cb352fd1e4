"""``data export --format minari`` (issue 31): Minari's layout, exact arrays, the same fingerprint,
a bit-identical run."""

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from h5_fixtures import d4rl_arrays, write_d4rl
from typer.testing import CliRunner

from ocean_bench.cli import app
from ocean_bench.config import AgentConfig, DataSpec, DynamicsConfig, RunSpec
from ocean_bench.data import load_dataset
from ocean_bench.data.d4rl import d4rl_path
from ocean_bench.data.tasks import get_task, task_hparams
from ocean_bench.numerics import PORTABLE_LABEL
from ocean_bench.train import run

runner = CliRunner()
TASK, SIZE = "hopper-random-v2", 3000
EXPORT = "mujoco/hopper/random-builtin-v0"


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    return tmp_path / "minari"


def _export(*args):
    res = runner.invoke(app, ["data", "export", *args, "--format", "minari"])
    assert res.exit_code == 0, res.output
    return res


def test_builtin_export_reads_back_exactly_through_minari(home):
    minari = pytest.importorskip("minari")
    src = load_dataset(DataSpec(task=TASK, source="builtin", size=SIZE))
    assert not (src.terminals[-1] or src.timeouts[-1])  # cut at its size inside an episode
    _export(TASK, "--source", "builtin", "--size", str(SIZE))
    ref = minari.load_dataset(EXPORT)
    eps = list(ref.iterate_episodes())
    np.testing.assert_array_equal(np.concatenate([e.observations[:-1] for e in eps]), src.observations)
    np.testing.assert_array_equal(np.concatenate([e.observations[1:] for e in eps]), src.next_observations)
    np.testing.assert_array_equal(np.concatenate([e.actions for e in eps]), src.actions)
    np.testing.assert_array_equal(np.concatenate([e.rewards for e in eps]), src.rewards)
    np.testing.assert_array_equal(np.concatenate([e.terminations for e in eps]), src.terminals)
    np.testing.assert_array_equal(np.concatenate([e.truncations for e in eps]), src.timeouts)
    assert ref.total_steps == SIZE
    back = load_dataset(DataSpec(task=EXPORT, source="minari"))
    assert back.fingerprint == src.fingerprint
    meta = json.loads((home / EXPORT / "data" / "metadata.json").read_text())
    info = get_task(TASK)
    assert (meta["ref_min_score"], meta["ref_max_score"]) == (info.ref_min, info.ref_max)
    assert json.loads(meta["env_spec"])["id"] == "Hopper-v5" and json.loads(meta["eval_env_spec"])["id"] == "Hopper-v5"
    assert "D4RL's constants for hopper" in meta["description"] and src.fingerprint in meta["description"]
    assert meta["author"] == ["ocean-bench"] and "ocean-bench" in meta["code_permalink"]
    assert meta["ocean_bench"]["fingerprint"] == src.fingerprint
    assert task_hparams(EXPORT).source_task == task_hparams(TASK).source_task


def test_d4rl_export_keeps_the_fingerprint_and_its_task_settings(home, tmp_path):
    task = "hopper-medium-replay-v2"
    write_d4rl(d4rl_path(task), d4rl_arrays())
    src = load_dataset(DataSpec(task=task, source="d4rl"))
    out = tmp_path / "elsewhere"
    res = _export(task, "--source", "d4rl", "--out", str(out), "--id", "team/hopper/replay-v1")
    assert f"MINARI_DATASETS_PATH={out}" in res.output
    meta = json.loads((out / "team/hopper/replay-v1/data/metadata.json").read_text())
    assert json.loads(meta["env_spec"])["id"] == "Hopper-v4"  # D4RL's data: the v2-era model
    runner.invoke(app, ["data", "export", task, "--format", "minari", "--source", "d4rl"])
    assert load_dataset(DataSpec(task="mujoco/hopper/medium-replay-d4rl-v0", source="minari")).fingerprint \
        == src.fingerprint
    assert task_hparams("mujoco/hopper/medium-replay-d4rl-v0").source_task == task  # its own OfflineRL-Kit row


@pytest.mark.parametrize("args, needle", [
    ([TASK, "--format", "parquet"], "--format must be minari"),
    ([TASK, "--format", "minari", "--id", "no id"], "is not a Minari dataset id"),
    (["mujoco/hopper/absent-v0", "--format", "minari"], "unknown Minari dataset id"),
])
def test_bad_export_input(home, args, needle):
    res = runner.invoke(app, ["data", "export", *args])
    assert res.exit_code == 2 and needle in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert not home.exists() or not any(home.rglob("metadata.json"))


def test_export_refuses_an_existing_target(home):
    _export(TASK, "--source", "builtin", "--size", "500")
    res = runner.invoke(app, ["data", "export", TASK, "--format", "minari", "--source", "builtin", "--size", "500"])
    assert res.exit_code == 2 and "already exists" in res.output


@pytest.mark.slow
def test_a_run_on_the_export_is_bit_identical(home, tmp_path):
    _export(TASK, "--source", "builtin", "--size", str(SIZE))
    base = RunSpec(data=DataSpec(task=TASK, source="builtin", size=SIZE), dynamics=DynamicsConfig(max_epochs=2),
                   agent=AgentConfig(rollout_batch_size=400, rollout_freq=100), profile="test", suite="test",
                   total_steps=200, eval_every=100, eval_episodes=2, final_eval_episodes=2)
    on_export = replace(base, data=DataSpec(task=EXPORT, source="minari"))
    a, b = run(base, tmp_path / "a"), run(on_export, tmp_path / "b")
    differ = {"run_id", "task", "config_hash", "data_source", "wall_time_s", "score_reference"}
    cols = [c for c in a.columns if c not in differ]
    pd.testing.assert_frame_equal(a[cols], b[cols])
    assert set(a["score_reference"]) == {"d4rl"} and set(b["score_reference"]) == {"minari"}
    assert (a["score_ref_min"] == b["score_ref_min"]).all() and (a["score_ref_max"] == b["score_ref_max"]).all()


def test_an_export_names_the_mujoco_that_made_its_data_and_a_reader_under_another_says_so(home, capsys):
    import mujoco

    pytest.importorskip("minari")
    _export(TASK, "--source", "builtin", "--size", str(SIZE))
    meta_path = home / EXPORT / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    assert meta["ocean_bench"]["mujoco"] == mujoco.__version__ and meta["ocean_bench"]["numerics"] == PORTABLE_LABEL
    capsys.readouterr()
    assert load_dataset(DataSpec(task=EXPORT, source="minari")).meta["mujoco"] == mujoco.__version__
    assert "MuJoCo" not in capsys.readouterr().err
    meta["ocean_bench"]["mujoco"] = "3.1.0"
    meta_path.write_text(json.dumps(meta))
    load_dataset(DataSpec(task=EXPORT, source="minari"))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"generated with MuJoCo 3.1.0, this is MuJoCo {mujoco.__version__}" in err[0]
    info = runner.invoke(app, ["data", "info", TASK, "--source", "builtin", "--size", str(SIZE)])
    assert f"mujoco: {mujoco.__version__}" in info.output and "numerics: portable" in info.output
