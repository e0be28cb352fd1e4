"""Minari dataset ids as tasks (issue 31): ids, run ids, per-task settings, Minari's reference scores,
data list/info, bad input, and a run on a dataset recorded by Minari's own DataCollector."""

import json

import numpy as np
import pandas as pd
import pytest
from h5_fixtures import minari_episodes, write_minari
from minari_fixtures import REF_MAX, REF_MIN, record_hopper
from report_fixtures import write_synthetic_run
from typer.testing import CliRunner

from ocean_bench import OceanBenchError
from ocean_bench.cli import app
from ocean_bench.config import DataSpec, RunSpec
from ocean_bench.data import load_dataset
from ocean_bench.data.tasks import MINARI_PUBLISHED, get_task, task_hparams
from ocean_bench.report.results import load_results, reference_label
from ocean_bench.report.tables import build_tables
from ocean_bench.store import read_manifest
from ocean_bench.suites import load_suite

runner = CliRunner()
DID = "mujoco/hopper/tiny-v0"


@pytest.fixture
def home(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    monkeypatch.setenv("COLUMNS", "200")
    return root


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A dataset recorded by minari.DataCollector (300 random steps on Hopper-v5, ref scores in its metadata)."""
    root = tmp_path_factory.mktemp("recorded")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    with pytest.warns(UserWarning):  # minari: eval_env not given
        record_hopper(DID)
    mp.undo()
    return root


def _one_line(res, needle):
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], res.output


def test_published_ids_are_tasks_without_data(home):
    for did in MINARI_PUBLISHED:
        info = get_task(did)
        assert info.name == did and info.env == did.split("/")[1] and info.kind == did.split("/")[2][:-3]
    spec = RunSpec(data=DataSpec(task="mujoco/hopper/simple-v0", source="minari"))
    assert spec.run_id.startswith("mujoco-hopper-simple-v0-mopo-mbpo-s0-")
    hp = task_hparams("mujoco/walker2d/expert-v0")
    assert hp.source_task == "walker2d-medium-v2" and hp == task_hparams("walker2d-medium-v2")
    with pytest.raises(OceanBenchError, match="must be minari"):
        DataSpec(task="mujoco/hopper/simple-v0", source="builtin")
    # D4RL names, today's run ids and the ci baseline's stay as they were
    base = pd.read_parquet("baselines/ci.parquet")
    assert sorted(s.run_id for s in load_suite("ci").specs) == sorted(set(base["run_id"]))
    assert RunSpec(data=DataSpec(task="hopper-medium-replay-v2")).run_id.startswith("hopper-medium-replay-mopo-")


@pytest.mark.parametrize("task, needle", [
    ("mujoco/ant/medium-v0", "supported envs: halfcheetah"),
    ("mujoco/hopper/nothing-v0", "unknown Minari dataset id"),
    ("not/an id", "not a Minari dataset id"),
])
def test_unknown_or_unsupported_ids_are_refused(home, tmp_path, task, needle):
    res = runner.invoke(app, ["run", "single", "--task", task, "--profile", "test", "--results", str(tmp_path / "r")])
    _one_line(res, needle)
    assert not (tmp_path / "r").exists()


def test_a_local_dataset_of_another_env_is_refused(home, tmp_path):
    write_minari(home, "someone/ant-v0", minari_episodes(obs_dim=27, act_dim=8),
                 meta_overrides={"env_spec": json.dumps({"id": "Ant-v5"})})
    res = runner.invoke(app, ["run", "single", "--task", "someone/ant-v0", "--results", str(tmp_path / "r")])
    _one_line(res, "env Ant-v5 is not supported; supported envs: halfcheetah")


def test_a_local_dataset_in_any_namespace_is_a_task(home):
    write_minari(home, "team/walker-converted-v1", minari_episodes(obs_dim=17, act_dim=6),
                 meta_overrides={"env_spec": json.dumps({"id": "Walker2d-v4"})})
    assert get_task("team/walker-converted-v1").env == "walker2d"
    ds = load_dataset(DataSpec(task="team/walker-converted-v1", source="auto"))
    assert ds.source == "minari" and ds.meta["score_reference"] is None


@pytest.mark.parametrize("meta, needle", [
    ({"ref_min_score": 1.0}, "has ref_min_score but no ref_max_score"),
    ({"ref_max_score": 1.0}, "has ref_max_score but no ref_min_score"),
    ({"ref_min_score": 0.0, "ref_max_score": float("inf")}, "ref_max_score must be a finite number"),
    ({"ref_min_score": "low", "ref_max_score": 5.0}, "ref_min_score must be a finite number"),
    ({"ref_min_score": 5.0, "ref_max_score": 5.0}, "must be > ref_min_score"),
    ({"env_spec": "{not json"}, "does not parse as a Gymnasium env spec"),
    ({"env_spec": json.dumps({"id": "Hopper-v1"})}, "allowed: Hopper-v2 .. Hopper-v5"),
])
def test_bad_metadata_is_one_line_and_nothing_written(home, tmp_path, meta, needle):
    write_minari(home, DID, minari_episodes(), meta_overrides=meta)
    res = runner.invoke(app, ["run", "single", "--task", DID, "--profile", "test", "--results", str(tmp_path / "r")])
    _one_line(res, needle)
    assert not (tmp_path / "r").exists()


def test_unreadable_metadata_and_wrong_dims_are_refused(home, tmp_path):
    data = write_minari(home, DID, minari_episodes())
    (data / "metadata.json").write_text("{torn")
    _one_line(runner.invoke(app, ["run", "single", "--task", DID, "--results", str(tmp_path / "r")]),
              "unreadable JSON")
    write_minari(home, "mujoco/hopper/wide-v0", minari_episodes(obs_dim=12))
    _one_line(runner.invoke(app, ["run", "single", "--task", "mujoco/hopper/wide-v0", "--results",
                                  str(tmp_path / "r")]), "shape mismatch: observations has shape (7, 12)")
    _one_line(runner.invoke(app, ["run", "single", "--task", "mujoco/hopper/simple-v0", "--results",
                                  str(tmp_path / "r")]), "data fetch mujoco/hopper/simple-v0")
    assert not (tmp_path / "r").exists()


def test_data_info_warns_of_a_bad_env_spec(home):
    write_minari(home, DID, minari_episodes(), meta_overrides={"env_spec": "{not json"})
    res = runner.invoke(app, ["data", "info", DID])
    assert res.exit_code == 0, res.output
    assert "warning:" in res.output and "does not parse" in res.output and "run on it is refused" in res.output
    res = runner.invoke(app, ["data", "list"])
    assert res.exit_code == 0 and DID in res.output and "does not parse" in res.output


def test_collected_dataset_in_list_info_run_and_report(recorded, monkeypatch, tmp_path):
    """The issue's "Done when": list, info, a run normalized with the metadata's refs, the report's label."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(recorded))
    monkeypatch.setenv("COLUMNS", "200")
    res = runner.invoke(app, ["data", "list"])
    assert res.exit_code == 0, res.output
    row = next(ln for ln in res.output.splitlines() if ln.strip().startswith(DID))
    episodes = json.loads((recorded / DID / "data" / "metadata.json").read_text())["total_episodes"]
    assert row.split()[1:5] == ["Hopper-v5", "300", str(episodes), f"[{REF_MIN:g},"]
    assert row.split()[5:7] == [f"{REF_MAX:g}]", "Hopper-v5"]  # ref scores, eval env
    res = runner.invoke(app, ["data", "info", DID])
    assert res.exit_code == 0, res.output
    assert '"id": "Hopper-v5"' in res.output and "Minari ref_min_score/ref_max_score -10 / 390" in res.output
    assert "eval env Hopper-v5 (hopper.xml)" in res.output
    assert "warning" not in res.output
    results = tmp_path / "results"
    res = runner.invoke(app, ["run", "single", "--task", DID, "--profile", "test", "--steps", "200",
                              "--results", str(results)])
    assert res.exit_code == 0, res.output
    assert "mujoco-hopper-tiny-v0-mopo-mbpo-s0-" in res.output
    assert "(OfflineRL-Kit's hopper-medium-v2 row)" in res.output
    run_id = next(p.stem for p in (results / "single" / "runs").glob("*.parquet"))
    man = read_manifest(results, "single", run_id)
    assert man["settings"]["hparams_from"] == "hopper-medium-v2" and man["settings"]["penalty_coef"] == 5.0
    assert man["score_reference"] == {"reference": "minari", "min": REF_MIN, "max": REF_MAX}
    df = pd.read_parquet(results / "single" / "runs" / f"{run_id}.parquet")
    assert set(df["score_reference"]) == {"minari"} and set(df["score_ref_min"]) == {REF_MIN}
    assert set(df["eval_env_id"]) == {"Hopper-v5"} and set(df["data_source"]) == {"minari"}
    np.testing.assert_allclose(df["normalized_score_mean"],
                               100 * (df["return_mean"] - REF_MIN) / (REF_MAX - REF_MIN), rtol=1e-9)
    assert not np.allclose(df["normalized_score_mean"], get_task("hopper-random-v2").normalize(df["return_mean"]))
    (table,) = build_tables(load_results(results, "single"))
    assert f"the dataset's Minari ref scores [{REF_MIN:g}, {REF_MAX:g}] for {DID}" in table.caption


def test_old_rows_read_as_d4rl_and_averages_never_mix_references(tmp_path):
    assert reference_label({"task": "hopper-random-v2"}) == "D4RL's constants [-20.2723, 3234.3]"
    for seed in range(2):
        write_synthetic_run(tmp_path, "mix", "hopper-random-v2", "mopo", "mbpo", seed, [10.0, 20.0], source="builtin")
        write_synthetic_run(tmp_path, "mix", "mujoco/hopper/simple-v0", "mopo", "mbpo", seed, [30.0, 40.0],
                            source="minari", reference=("minari", -5.0, 100.0))
    res = load_results(tmp_path, "mix")
    (table,) = build_tables(res)
    avg = table.rows[-1]
    assert avg.label == "Average" and avg.cells[0].mean is None
    assert "Average of MOPO: not computed" in table.caption and "different references" in table.caption
    assert "D4RL's constants [-20.2723, 3234.3] for hopper-random-v2" in table.caption
    assert sorted(res.scores(k)[0] for k in res.keys()) == [20.0, 40.0]


def test_fetch_passes_the_id_and_root_to_minari(home, monkeypatch):
    minari = pytest.importorskip("minari")
    calls = []

    def download(dataset_id, force_download=False):
        import os

        calls.append((dataset_id, os.environ["MINARI_DATASETS_PATH"]))
        write_minari(home, dataset_id, minari_episodes())

    monkeypatch.setattr(minari, "download_dataset", download)
    res = runner.invoke(app, ["data", "fetch", "mujoco/hopper/simple-v0"])
    assert res.exit_code == 0, res.output
    assert calls == [("mujoco/hopper/simple-v0", str(home))] and "done:" in res.output
    res = runner.invoke(app, ["data", "fetch", "mujoco/hopper/simple-v0"])  # present: not downloaded again
    assert res.exit_code == 0 and len(calls) == 1


def test_fetch_offline_says_how_to_get_the_dataset(home, monkeypatch):
    minari = pytest.importorskip("minari")

    def offline(dataset_id, force_download=False):
        raise ConnectionError("Failed to resolve 'huggingface.co'")

    monkeypatch.setattr(minari, "download_dataset", offline)
    res = runner.invoke(app, ["data", "fetch", "mujoco/walker2d/expert-v0"])
    _one_line(res, "cannot download mujoco/walker2d/expert-v0 (ConnectionError")
    assert "minari download mujoco/walker2d/expert-v0" in res.output
    assert str(home / "mujoco/walker2d/expert-v0") in res.output
    assert not (home / "mujoco" / "walker2d").exists()
    monkeypatch.setitem(__import__("sys").modules, "minari", None)  # the extra not installed
    _one_line(runner.invoke(app, ["data", "fetch", "mujoco/walker2d/expert-v0"]), "pip install 'ocean-bench[minari]'")
    _one_line(runner.invoke(app, ["data", "fetch", "mujoco/ant/expert-v0"]), "supported envs")


def test_minari_suite_dry_run_without_the_data_lists_fetch_commands(home, tmp_path, monkeypatch):
    import collections

    from ocean_bench import estimate

    # the matrix and the missing datasets are under test, not the measured rates (test_suites measures those)
    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: collections.defaultdict(lambda: 100.0))
    s = load_suite("minari")
    assert s.profile == "paper" and s.seeds == tuple(range(8)) and len(s.specs) == 9 * 2 * 8
    assert {sp.data.task for sp in s.specs} == set(MINARI_PUBLISHED) and {sp.agent.algo for sp in s.specs} == {"mopo"}
    assert {sp.rollout.strategy for sp in s.specs} == {"mbpo", "ocean"} and {sp.data.source for sp in s.specs} == {
        "minari"}
    write_minari(home, "mujoco/hopper/medium-v0", minari_episodes())  # one of them is here
    res = runner.invoke(app, ["run", "suite", "minari", "--dry-run", "--results", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    assert "missing Minari datasets (8," in res.output
    for did in MINARI_PUBLISHED:
        assert (f"ocean-bench data fetch {did}" in res.output) == (did != "mujoco/hopper/medium-v0")
    assert "mujoco/hopper/simple-v0 mopo: rollout_length 5, penalty_coef 5.0 (OfflineRL-Kit's hopper-medium-v2 row)" \
        in res.output
    assert not (tmp_path / "r").exists()
