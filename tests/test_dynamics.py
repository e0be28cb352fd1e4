import numpy as np
import pytest
import torch

from ocean_bench.config import DynamicsConfig
from ocean_bench.data.dataset import Dataset
from ocean_bench.dynamics.ensemble import DynamicsModel, EnsembleDynamics
from ocean_bench.dynamics.train import get_ensemble, load_ensemble, save_ensemble, train_ensemble
from ocean_bench.envs import termination_fn

SMALL = DynamicsConfig(num_members=4, num_elites=2, hidden=(32, 32), weight_decay=(2.5e-5, 5e-5, 1e-4),
                       max_epochs=30, batch_size=64)


def _linear_dataset(n=2000, obs_dim=3, act_dim=2, seed=0):
    """s' = s + 0.1 * A a + small noise, r = sum(a): learnable in a few epochs."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(act_dim, obs_dim))
    s = rng.normal(size=(n, obs_dim)).astype(np.float32)
    a = rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
    s2 = (s + 0.1 * a @ A + 0.01 * rng.normal(size=(n, obs_dim))).astype(np.float32)
    r = a.sum(1).astype(np.float32)
    z = np.zeros(n, bool)
    return Dataset("hopper-random-v2", "test", s, a, r, s2, z, z.copy())


def test_batched_forward_equals_per_member_loop():
    torch.manual_seed(0)
    m = EnsembleDynamics(3, 2, SMALL)
    x = torch.randn(10, 5)
    mean, logvar = m(x)
    for e in range(SMALL.num_members):
        h = (x - m.input_mean) / m.input_std
        for i, layer in enumerate(m.net.layers):
            h = h @ layer.weight[e] + layer.bias[e, 0]
            if i < len(m.net.layers) - 1:
                h = torch.nn.functional.silu(h)
        mu, lv = h.chunk(2, -1)
        torch.testing.assert_close(mean[e], mu)
        assert (logvar[e] <= m.max_logvar[0, 0] + 1e-6).all() and (logvar[e] >= m.min_logvar[0, 0] - 1e-6).all()
    # a member subset gathers the same rows
    sub_mean, _ = m(x, torch.tensor([2, 0]))
    torch.testing.assert_close(sub_mean, mean[[2, 0]])


def test_training_learns_and_picks_elites():
    ds = _linear_dataset()
    model, record = train_ensemble(ds, SMALL, seed=0, obs_dim=3, act_dim=2)
    assert record["epochs"] <= SMALL.max_epochs
    assert len(record["elites"]) == SMALL.num_elites
    mse = np.array(record["holdout_mse"])
    assert set(record["elites"]) == set(np.argsort(mse)[:SMALL.num_elites].tolist())
    assert mse.max() < 0.05, mse  # targets have variance ~1: the model has really learned
    # standardised inputs
    torch.testing.assert_close(model.input_mean[:3], torch.as_tensor(ds.observations).mean(0), atol=0.1, rtol=0)


def test_save_load_roundtrip_weights_only(tmp_path):
    ds = _linear_dataset(n=500)
    cfg = DynamicsConfig(**{**SMALL.__dict__, "max_epochs": 2})
    model, record = train_ensemble(ds, cfg, 0, 3, 2)
    save_ensemble(model, record, tmp_path / "m.pt")
    loaded, rec2 = load_ensemble(tmp_path / "m.pt", 3, 2, cfg)
    x = torch.randn(7, 5)
    torch.testing.assert_close(loaded(x)[0], model(x)[0])
    assert rec2["elites"] == record["elites"] and loaded.elites.tolist() == record["elites"]
    # the cache: trained once, loaded the second time, same numbers
    m1, r1 = get_ensemble(ds, cfg, 0, 3, 2)
    m2, r2 = get_ensemble(ds, cfg, 0, 3, 2)
    assert not r1["cached"] and r2["cached"]
    assert r1["cache_key"] == r2["cache_key"]  # every run's manifest names the model it used, cached or not
    torch.testing.assert_close(m1(x)[0], m2(x)[0])


def test_model_step_uses_the_requested_member():
    torch.manual_seed(0)
    ens = EnsembleDynamics(11, 3, SMALL)
    ens.elites.copy_(torch.tensor([1, 3]))
    with torch.no_grad():
        ens.max_logvar.fill_(-30.0)  # (nearly) deterministic samples
        ens.min_logvar.fill_(-40.0)
    model = DynamicsModel(ens, termination_fn("hopper"), chunk_size=4)
    obs, act = torch.randn(9, 11), torch.rand(9, 3)
    member = torch.tensor([0, 1, 1, 0, 0, 1, 0, 1, 1])
    st = model.step(obs, act, member, ("max_aleatoric", "max_pairwise_diff"), torch.randn(9, 12))
    mean, _ = ens(torch.cat([obs, act], 1))
    want = mean[ens.elites[member], torch.arange(9)]
    torch.testing.assert_close(st.next_obs, obs + want[:, :-1], atol=1e-4, rtol=0)
    torch.testing.assert_close(st.rewards, want[:, -1], atol=1e-4, rtol=0)
    assert st.terminals.dtype == torch.bool and st.uncertainty["max_pairwise_diff"].shape == (9,)
    torch.testing.assert_close(model.uncertainty(obs, act, "max_pairwise_diff"), st.uncertainty["max_pairwise_diff"])


def test_bf16_model_step_is_close_to_fp32_and_deterministic():
    torch.manual_seed(0)
    ens = EnsembleDynamics(11, 3, SMALL)
    obs, act = torch.randn(300, 11), torch.rand(300, 3) * 2 - 1
    member = torch.randint(SMALL.num_elites, (300,))
    fp32 = DynamicsModel(ens, termination_fn("hopper"))
    bf16 = DynamicsModel(ens, termination_fn("hopper"), precision="bf16")
    noise = torch.randn(300, 12, generator=torch.Generator().manual_seed(1))
    a = fp32.step(obs, act, member, ("max_aleatoric",), noise)
    b = bf16.step(obs, act, member, ("max_aleatoric",), noise)
    c = bf16.step(obs, act, member, ("max_aleatoric",), noise)
    assert b.next_obs.dtype == torch.float32
    torch.testing.assert_close(b.next_obs, a.next_obs, atol=0.1, rtol=0.05)
    torch.testing.assert_close(b.uncertainty["max_aleatoric"], a.uncertainty["max_aleatoric"], atol=0.0, rtol=0.05)
    assert not torch.equal(a.next_obs, b.next_obs)  # it is a real change of numerics
    assert torch.equal(b.next_obs, c.next_obs)


def test_bf16_training_learns_like_fp32_with_fp32_state():
    """dynamics.precision = bf16: only the matmuls change; parameters, gradients and the learned
    model stay fp32, training is deterministic, and the model learns the same linear dynamics."""
    from dataclasses import replace

    ds = _linear_dataset()
    bf16_cfg = replace(SMALL, precision="bf16")
    fp32_model, fp32_rec = train_ensemble(ds, SMALL, seed=0, obs_dim=3, act_dim=2)
    model, rec = train_ensemble(ds, bf16_cfg, seed=0, obs_dim=3, act_dim=2)
    again, _ = train_ensemble(ds, bf16_cfg, seed=0, obs_dim=3, act_dim=2)
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), again.state_dict().values()))
    assert not torch.equal(model.net.out.weight, fp32_model.net.out.weight)
    assert max(rec["holdout_mse"]) < 0.05, rec  # as in the fp32 test above
    # and it is no worse than fp32 by more than bf16's rounding of the outputs
    assert np.mean(rec["holdout_mse"]) < 2 * np.mean(fp32_rec["holdout_mse"]) + 1e-3


def test_dynamics_precision_is_validated_and_fp32_keeps_old_hashes():
    import dataclasses

    import pytest

    from ocean_bench import OceanBenchError
    from ocean_bench.config import NOT_HASHED, RunSpec
    from ocean_bench.dynamics.train import dynamics_cache_key

    with pytest.raises(OceanBenchError, match="dynamics precision"):
        DynamicsConfig(precision="fp16")
    # the option at fp32 is left out of both hashes (run ids made before it existed stay valid) ...
    spec = RunSpec()
    d = spec.to_dict()
    for key in NOT_HASHED:
        d.pop(key)
    from ocean_bench.config import HASHED_IF_CHANGED

    assert "dynamics.precision" in HASHED_IF_CHANGED
    for key in HASHED_IF_CHANGED:  # agent.precision (tests/test_sac.py), the model-free baselines' fields
        section, name = key.split(".")
        d[section].pop(name)
    import hashlib
    import json

    legacy = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]
    assert spec.config_hash == legacy
    # ... and bf16 changes them
    bf16 = dataclasses.replace(spec, dynamics=DynamicsConfig(precision="bf16"))
    assert bf16.config_hash != spec.config_hash
    assert dynamics_cache_key("f", bf16.dynamics, 0) != dynamics_cache_key("f", spec.dynamics, 0)


ODD = DynamicsConfig(num_members=5, num_elites=3, hidden=(24, 20), weight_decay=(0.0, 0.0, 0.0))  # blocks with a tail


@pytest.mark.parametrize("cfg", [SMALL, ODD])
def test_model_step_samples_with_the_given_noise_row_by_row(cfg):
    """[s' - s, r] = mu + sigma * noise of the row's elite; a row's numbers do not depend on its chunk
    (what lets a seed roll the same in any population)."""
    torch.manual_seed(0)
    ens = EnsembleDynamics(11, 3, cfg)
    obs, act = torch.randn(37, 11), torch.rand(37, 3) * 2 - 1
    member, noise = torch.randint(cfg.num_elites, (37,)), torch.randn(37, 12)
    st = DynamicsModel(ens, termination_fn("hopper"), chunk_size=5).step(obs, act, member, ("max_aleatoric",), noise)
    mean, logvar = ens(torch.cat([obs, act], 1))
    k, rows = ens.elites[member], torch.arange(37)
    want = mean[k, rows] + (0.5 * logvar[k, rows]).exp() * noise
    torch.testing.assert_close(st.next_obs, obs + want[:, :-1])
    torch.testing.assert_close(st.rewards, want[:, -1])
    whole = DynamicsModel(ens, termination_fn("hopper")).step(obs, act, member, ("max_aleatoric",), noise)
    assert torch.equal(whole.next_obs, st.next_obs)
    assert torch.equal(whole.uncertainty["max_aleatoric"], st.uncertainty["max_aleatoric"])


def test_an_interrupted_training_resumes_from_its_checkpoint_to_the_same_model(tmp_path, monkeypatch):
    """Killed after its epoch-4 checkpoint (at epoch 5), the training resumes at epoch 5 and ends with the
    model and record an uninterrupted training gives, bit for bit; an unreadable checkpoint starts over."""
    from ocean_bench.dynamics import train as dyn_train

    monkeypatch.setattr(dyn_train, "CHECKPOINT_EPOCHS", 2)
    ds = _linear_dataset(n=600)
    cfg = DynamicsConfig(**{**SMALL.__dict__, "max_epochs": 9, "patience": 100})
    whole, whole_rec = train_ensemble(ds, cfg, 0, 3, 2)

    class Killed(Exception):
        pass

    def kill_at_5(epoch, _mse):
        if epoch == 5:
            raise Killed

    ckpt = tmp_path / "m.partial.pt"
    with pytest.raises(Killed):
        train_ensemble(ds, cfg, 0, 3, 2, progress=kill_at_5, checkpoint=ckpt)
    assert ckpt.exists()
    epochs = []
    resumed, resumed_rec = train_ensemble(ds, cfg, 0, 3, 2, progress=lambda e, m: epochs.append(e), checkpoint=ckpt)
    assert epochs == [5, 6, 7, 8, 9]  # from the epoch-4 checkpoint
    assert resumed_rec == whole_rec
    for k, v in whole.state_dict().items():
        assert torch.equal(resumed.state_dict()[k], v), k

    ckpt.write_bytes(b"torn")
    again, again_rec = train_ensemble(ds, cfg, 0, 3, 2, checkpoint=ckpt)
    assert again_rec == whole_rec and (tmp_path / "m.partial.pt.unreadable").exists()


def test_get_ensemble_removes_its_checkpoint_once_the_model_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))
    ds = _linear_dataset(n=400)
    cfg = DynamicsConfig(**{**SMALL.__dict__, "max_epochs": 6, "patience": 100})
    get_ensemble(ds, cfg, 0, 3, 2)
    files = sorted(p.name for p in (tmp_path / "dynamics").iterdir() if not p.name.endswith(".lock"))
    assert len(files) == 1 and files[0].endswith(".pt") and ".partial" not in files[0]
