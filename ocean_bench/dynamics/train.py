"""Training the dynamics ensemble (holdout, early stopping, elites) and caching it on disk."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict
from pathlib import Path

import torch

from ocean_bench import OceanBenchError, inside, torch_save_atomic
from ocean_bench.config import DynamicsConfig, drop_unchanged, resolve_dynamics
from ocean_bench.data.dataset import Dataset, cache_dir, read_cache
from ocean_bench.dynamics.ensemble import EnsembleDynamics
from ocean_bench.locks import file_lock
from ocean_bench.record import compute_record


def dataset_tensors(ds: Dataset, device: str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """-> inputs (N, obs+act) = [s, a], targets (N, obs+1) = [s' - s, r]."""
    obs = torch.as_tensor(ds.observations, dtype=torch.float32, device=device)
    act = torch.as_tensor(ds.actions, dtype=torch.float32, device=device)
    nxt = torch.as_tensor(ds.next_observations, dtype=torch.float32, device=device)
    rew = torch.as_tensor(ds.rewards, dtype=torch.float32, device=device)
    return torch.cat([obs, act], 1), torch.cat([nxt - obs, rew[:, None]], 1)


def ensemble_loss(model: EnsembleDynamics, inputs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Gaussian NLL (no constant) summed over members, + per-layer weight decay
    + ``logvar_loss_coef`` * (sum max_logvar - sum min_logvar).  inputs (E, B, in), targets (E, B, out).
    ``cfg.precision`` bf16: the ensemble's matmuls in bf16 (autocast), everything after them in fp32."""
    with torch.autocast(inputs.device.type, dtype=torch.bfloat16, enabled=model.cfg.precision == "bf16"):
        mean, logvar = model(inputs)
    inv_var = torch.exp(-logvar)
    nll = ((mean - targets).square() * inv_var).mean(dim=(1, 2)) + logvar.mean(dim=(1, 2))
    decay = sum(0.5 * wd * layer.weight.square().sum()
                for wd, layer in zip(model.cfg.weight_decay, model.net.layers))
    bounds = model.cfg.logvar_loss_coef * (model.max_logvar.sum() - model.min_logvar.sum())
    return nll.sum() + decay + bounds


def make_optimizer(model: EnsembleDynamics) -> torch.optim.Adam:
    """Adam at ``cfg.lr`` over every parameter; foreach (same numbers as the per-tensor loop, faster)."""
    return torch.optim.Adam(model.parameters(), lr=model.cfg.lr, foreach=True)


def train_step(model: EnsembleDynamics, opt: torch.optim.Optimizer, inputs: torch.Tensor,
               targets: torch.Tensor) -> torch.Tensor:
    """One gradient step on :func:`ensemble_loss`; inputs (E, B, in), targets (E, B, out). Returns the loss."""
    loss = ensemble_loss(model, inputs, targets)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return loss.detach()


@torch.no_grad()
def holdout_mse(model: EnsembleDynamics, inputs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(E,) mean squared error of each member's mean on the holdout set (in the model's target units)."""
    mean, _ = model(inputs)
    err = mean - targets
    if model.scaled:
        err = err / model.target_scale
    return err.square().mean(dim=(1, 2))


def member_indices(train_idx: torch.Tensor, num_members: int, bootstrap: bool,
                   generator: torch.Generator) -> torch.Tensor:
    """(n,) training-set indices -> (E, n): each member's training rows. ``bootstrap``: n draws with
    replacement per member (OfflineRL-Kit's ``randint(train_size, (E, train_size))``); else all rows."""
    n = len(train_idx)
    if not bootstrap:
        return train_idx.expand(num_members, n)
    return train_idx[torch.randint(n, (num_members, n), generator=generator).to(train_idx.device)]


#: epochs between two saves of an unfinished training (``train_ensemble``'s ``checkpoint``)
CHECKPOINT_EPOCHS = 5


def train_ensemble(ds: Dataset, cfg: DynamicsConfig, seed: int, obs_dim: int, act_dim: int,
                   device: str = "cpu", progress=None, checkpoint: Path | None = None) -> tuple[EnsembleDynamics, dict]:
    """Train until no member improves its holdout MSE by >1% for ``cfg.patience`` epochs
    (or ``cfg.max_epochs``). Each member keeps its best snapshot; the elites are the
    ``cfg.num_elites`` members with the lowest holdout MSE. With ``cfg.bootstrap`` each member trains
    on its own resample (with replacement, drawn once) of the training set, in a new order every
    epoch (OfflineRL-Kit); else on the whole set. Returns (model, training record).

    ``checkpoint``: a file that the unfinished training is saved to every ``CHECKPOINT_EPOCHS`` epochs
    and resumed from (to the same numbers as an uninterrupted training); an unreadable one is moved
    aside and training starts over. The caller deletes it once the model is stored."""
    cfg = resolve_dynamics(cfg)
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    inputs, targets = dataset_tensors(ds, device)
    n = len(inputs)
    holdout = min(int(n * cfg.holdout_ratio), cfg.max_holdout)
    perm = torch.randperm(n, generator=gen).to(device)
    train_idx, hold_idx = perm[holdout:], perm[:holdout]
    model = EnsembleDynamics(obs_dim, act_dim, cfg).to(device)
    model.set_input_scaler(inputs[train_idx])
    model.set_target_scale(inputs[:, :obs_dim])  # the whole dataset's observations, as OfflineRL-Kit's RAMBO
    opt = make_optimizer(model)
    E, bs = cfg.num_members, cfg.batch_size
    hold_in, hold_tg = inputs[hold_idx], targets[hold_idx]
    best = torch.full((E,), 1e10, device=device)  # as OfflineRL-Kit: the first epoch always counts as an improvement
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    epochs_since, epoch, steps = 0, 0, 0
    before, now = None, compute_record(device)  # a resumed training keeps the record of its first part
    n_train = len(train_idx)
    member_idx = member_indices(train_idx, E, cfg.bootstrap, gen)
    if checkpoint is not None and checkpoint.exists():
        saved = read_cache(checkpoint, lambda p: torch.load(p, map_location=device, weights_only=True), rebuild=True)
        if saved is not None:
            model.load_state_dict(saved["model"])
            opt.load_state_dict(saved["opt"])
            best, best_state = saved["best"], saved["best_state"]
            epochs_since, epoch, steps = saved["epochs_since"], saved["epoch"], saved["steps"]
            gen.set_state(saved["generator"])
            before = json.loads(saved["record"]) if "record" in saved else None
    while True:
        order = torch.stack([member_idx[i, torch.randperm(n_train, generator=gen).to(device)] for i in range(E)])
        for b in range(0, n_train, bs):
            idx = order[:, b:b + bs]  # (E, bs): each member its own shuffle
            train_step(model, opt, inputs[idx], targets[idx])
            steps += 1
        epoch += 1
        mse = holdout_mse(model, hold_in, hold_tg)
        improved = (best - mse) / best > 0.01
        if improved.any():
            state = model.state_dict()
            for name, value in state.items():
                if name.startswith("net.") and value.shape[0] == E:
                    best_state[name][improved] = value[improved]
            best = torch.where(improved, mse, best)
            epochs_since = 0
        else:
            epochs_since += 1
        if progress is not None:
            progress(epoch, float(mse.mean()))
        if epochs_since >= cfg.patience or (cfg.max_epochs is not None and epoch >= cfg.max_epochs):
            break
        if checkpoint is not None and epoch % CHECKPOINT_EPOCHS == 0:
            torch_save_atomic({"model": model.state_dict(), "opt": opt.state_dict(), "best": best,
                               "best_state": best_state, "epochs_since": epochs_since, "epoch": epoch,
                               "steps": steps, "generator": gen.get_state(),
                               "record": json.dumps(before or now)}, checkpoint)
    # restore each member's best snapshot; the shared logvar bounds and scaler stay as trained
    state = model.state_dict()
    for name, value in best_state.items():
        if name.startswith("net."):
            state[name] = value
    model.load_state_dict(state)
    final = holdout_mse(model, hold_in, hold_tg)
    model.elites.copy_(torch.argsort(final)[: cfg.num_elites].sort().values)
    record = {"epochs": epoch, "train_steps": steps, "holdout_mse": final.tolist(),
              "elites": model.elites.tolist(), "record": now}
    if before is not None and before != now:  # resumed under another thread count, CPU or version
        record["record_before_resume"] = before
    return model, record


def dynamics_cache_key(fingerprint: str, cfg: DynamicsConfig, seed: int) -> str:
    """Of the resolved config: MOPO and COMBO share a model, RAMBO's own settings give its own. A model
    trained on the portable numeric path (this process's, :func:`ocean_bench.numerics.current`) has keys
    of its own; the default path's keys are as they always were."""
    from ocean_bench.numerics import current, label

    d = drop_unchanged("dynamics", asdict(resolve_dynamics(cfg)))
    d.pop("share_across_seeds")
    key = {"data": fingerprint, "cfg": d, "seed": seed}
    if current() != "default":
        key["numerics"] = label(current())
    blob = json.dumps(key, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def ensemble_path(ds: Dataset, cfg: DynamicsConfig, seed: int) -> Path:
    """The cache file of the ensemble for (dataset fingerprint, cfg, seed)."""
    return inside(cache_dir() / "dynamics", f"{ds.task}-{dynamics_cache_key(ds.fingerprint, cfg, seed)}.pt")


def save_ensemble(model: EnsembleDynamics, record: dict, path: Path) -> None:
    torch_save_atomic({"state_dict": model.state_dict(), "record": json.dumps(record)}, path)


def load_ensemble(path: Path, obs_dim: int, act_dim: int, cfg: DynamicsConfig,
                  device: str = "cpu") -> tuple[EnsembleDynamics, dict]:
    blob = torch.load(path, map_location=device, weights_only=True)
    model = EnsembleDynamics(obs_dim, act_dim, cfg).to(device)
    model.load_state_dict(blob["state_dict"])
    return model, json.loads(blob["record"])


def get_ensemble(ds: Dataset, cfg: DynamicsConfig, seed: int, obs_dim: int, act_dim: int,
                 device: str = "cpu", progress=None) -> tuple[EnsembleDynamics, dict]:
    """The cached ensemble for (dataset fingerprint, cfg, seed), trained and cached if absent or unreadable
    (the unreadable file is moved aside); a model with a non-finite holdout error is refused, never cached."""
    key = dynamics_cache_key(ds.fingerprint, cfg, seed)
    path = ensemble_path(ds, cfg, seed)
    with file_lock(path):  # concurrent runs of one task wait for the first to train it
        if path.exists():
            cached = read_cache(path, lambda p: load_ensemble(p, obs_dim, act_dim, cfg, device), rebuild=True)
            if cached is not None:
                cached[1].update(cached=True, cache_key=key)
                return cached
        partial = path.with_name(path.stem + ".partial.pt")  # an interrupted training resumes from it
        model, record = train_ensemble(ds, cfg, seed, obs_dim, act_dim, device, progress, checkpoint=partial)
        if not all(math.isfinite(v) for v in record["holdout_mse"]):
            partial.unlink(missing_ok=True)
            raise OceanBenchError(f"the dynamics model of {ds.task} has a non-finite holdout error "
                                  f"({record['holdout_mse']}); not cached: check the dataset")
        save_ensemble(model, record, path)
        partial.unlink(missing_ok=True)
    record["cached"] = False
    record["cache_key"] = key
    return model, record


__all__ = ["train_ensemble", "get_ensemble", "ensemble_path", "load_ensemble", "save_ensemble", "dataset_tensors"]
