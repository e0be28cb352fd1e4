import numpy as np
import pytest

from ocean_bench import OceanBenchError
from ocean_bench.data.builtin import generate_random, load_builtin
from ocean_bench.data.dataset import Dataset, cache_dir
from ocean_bench.data.tasks import get_task, task_hparams


def test_random_dataset_is_deterministic_and_d4rl_shaped():
    a = generate_random("hopper-random-v2", 3000, seed=3)
    b = generate_random("hopper-random-v2", 3000, seed=3)
    c = generate_random("hopper-random-v2", 3000, seed=4)
    assert a.fingerprint == b.fingerprint != c.fingerprint
    assert a.observations.shape == (3000, 11) and a.actions.shape == (3000, 3)
    assert a.actions.min() >= -1 and a.actions.max() <= 1
    ends = a.terminals | a.timeouts
    assert a.terminals.sum() > 10  # random hopper falls quickly
    # inside an episode, s'_t is s_{t+1}; after an end, a fresh reset follows
    inside = ~ends[:-1]
    np.testing.assert_array_equal(a.next_observations[:-1][inside], a.observations[1:][inside])
    assert len(a.episode_returns()) == ends.sum() + (0 if ends[-1] else 1)


def test_halfcheetah_random_episodes_time_out_at_1000():
    ds = generate_random("halfcheetah-random-v2", 2500, seed=0)
    assert ds.terminals.sum() == 0
    assert np.flatnonzero(ds.timeouts).tolist() == [999, 1999]


def test_cache_roundtrip(tmp_path):
    ds = load_builtin("walker2d-random-v2", 1500, seed=0)
    path = cache_dir() / "datasets" / "builtin-walker2d-random-v2-n1500-s0.npz"
    assert path.exists()
    again = load_builtin("walker2d-random-v2", 1500, seed=0)
    assert again.fingerprint == ds.fingerprint
    assert isinstance(again, Dataset) and again.source == "builtin"


def test_corrupt_cache_is_a_clear_error():
    load_builtin("hopper-random-v2", 1200, seed=9)
    path = cache_dir() / "datasets" / "builtin-hopper-random-v2-n1200-s9.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(OceanBenchError, match="unreadable"):
        load_builtin("hopper-random-v2", 1200, seed=9)
    path.unlink()


def test_cached_file_whose_data_changed_is_a_clear_error():
    """The npz stores its fingerprint: an edited array that still unzips fine is caught on load."""
    load_builtin("hopper-random-v2", 1100, seed=9)
    path = cache_dir() / "datasets" / "builtin-hopper-random-v2-n1100-s9.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["rewards"][5] += 1.0
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(OceanBenchError, match=r"unreadable .*fingerprint .* not the " + str(arrays["fingerprint"])):
        load_builtin("hopper-random-v2", 1100, seed=9)
    path.unlink()


def test_generation_is_checked_against_the_recorded_fingerprint(tmp_path, monkeypatch, capsys):
    from ocean_bench.data.builtin import builtin_path, check_fingerprint, record_fingerprint, recorded_fingerprints

    monkeypatch.setenv("OCEAN_BENCH_BEHAVIOUR_DIR", str(tmp_path / "ship"))
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path / "a"))
    task, path = "walker2d-random-v2", builtin_path("walker2d-random-v2", 1300, seed=2)
    ds = load_builtin(task, 1300, seed=2)
    assert "(no record)" in capsys.readouterr().err
    entry = record_fingerprint(path, ds)
    assert entry["fingerprint"] == ds.fingerprint and entry["transitions"] == 1300
    assert recorded_fingerprints() == {path.name: entry}
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path / "b"))  # a fresh machine regenerates it
    again = load_builtin(task, 1300, seed=2)
    assert again.fingerprint == ds.fingerprint and "(as recorded)" in capsys.readouterr().err
    other = generate_random(task, 1300, seed=3)
    assert check_fingerprint(path, other) is False
    assert f"has fingerprint {other.fingerprint}, not the recorded {ds.fingerprint}" in capsys.readouterr().err
    (tmp_path / "ship" / "fingerprints.json").write_text('{"x": 1}')
    with pytest.raises(OceanBenchError, match=r"fingerprints\.json is malformed"):
        recorded_fingerprints()


def test_task_names_and_normalization():
    t = get_task("walker2d-medium-replay-v2")
    assert (t.env, t.kind, t.gym_id, t.obs_dim, t.act_dim) == ("walker2d", "medium-replay", "Walker2d-v5", 17, 6)
    assert t.normalize(t.ref_max) == pytest.approx(100.0) and t.normalize(t.ref_min) == pytest.approx(0.0)
    with pytest.raises(OceanBenchError, match="hopper-medium-v2"):
        get_task("hopper-medium-v9")


def test_per_task_hparams_from_offlinerl_kit_table():
    hp = task_hparams("walker2d-medium-replay-v2")
    assert (hp.mopo_rollout_length, hp.mopo_penalty_coef) == (1, 2.5)
    fallback = task_hparams("hopper-random-v2")
    assert fallback.source_task == "hopper-medium-v2" and fallback.mopo_penalty_coef == 5.0


def test_builtin_policy_kind_without_shipped_snapshots_is_clear(tmp_path, monkeypatch):
    monkeypatch.setenv("OCEAN_BENCH_BEHAVIOUR_DIR", str(tmp_path))
    with pytest.raises(OceanBenchError, match="train-behaviour hopper"):
        load_builtin("hopper-expert-v2", 100)


def test_every_shipped_builtin_set_has_a_recorded_fingerprint(monkeypatch):
    """The package's record is kept in step with its snapshots: each full-size set that the shipped
    behaviour files can generate (random: every env with files) has a fingerprint under its current
    cache name (which changes with the snapshots), so a re-export without re-recording fails here."""
    from ocean_bench.data.builtin import builtin_missing, builtin_path, recorded_fingerprints
    from ocean_bench.data.snapshots import behaviour_dir
    from ocean_bench.data.tasks import all_task_names, is_maze

    monkeypatch.delenv("OCEAN_BENCH_BEHAVIOUR_DIR", raising=False)
    shipped_envs = {p.parent.name for p in behaviour_dir().glob("*/behaviour.json")}
    assert "hopper" in shipped_envs
    recorded = recorded_fingerprints()
    expected = {builtin_path(t).name for t in all_task_names()
                if (get_task(t).env in shipped_envs or is_maze(t)) and builtin_missing(t) is None}
    assert {n for n in expected if n not in recorded} == set()
    # and the sets the committed evidence runs were trained on (a user's regeneration is checked against them)
    from ocean_bench.suites import load_suite

    evidence = {builtin_path(sp.data.task, sp.data.size, sp.data.seed).name for sp in load_suite("evidence").specs}
    assert set(recorded) - evidence == expected  # no entry for snapshots that are no longer shipped
