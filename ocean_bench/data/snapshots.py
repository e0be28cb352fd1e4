"""Behaviour-policy actor snapshots: small fp16 files, and the shipped per-env records.

A snapshot is one member of the project's SAC actor (a population's
:class:`~ocean_bench.nn.EnsembleTanhGaussianActor`) kept as a single
:class:`~ocean_bench.nn.TanhGaussianActor` (``nn.Linear`` layout, see :func:`single_actor_state`),
its weights stored as float16 (a hidden [256, 256] actor is ~145 kB). It is written with
``torch.save`` and read with ``weights_only=True``; the weights are cast back to float32 on load,
so a loaded snapshot is exactly the policy that was evaluated when the snapshot was taken
(:mod:`ocean_bench.behaviour_policy` evaluates the fp16 round trip, not the fp32 training actor).

Shipped files live in ``ocean_bench/behaviour/<env>/`` (or ``$OCEAN_BENCH_BEHAVIOUR_DIR/<env>/``):

- ``medium.pt``, ``expert.pt``: the snapshots that generate the medium and expert datasets;
- ``replay_<step>.pt``: the few snapshots medium-replay is rolled out with (the last is medium's step);
- ``behaviour.json``: the training record (see :func:`read_record`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from ocean_bench import OceanBenchError, torch_save_atomic
from ocean_bench.nn import EnsembleTanhGaussianActor, TanhGaussianActor

FORMAT = "ocean-bench-actor-v1"
RECORD = "behaviour.json"


def behaviour_dir() -> Path:
    """Root of the shipped behaviour files: ``$OCEAN_BENCH_BEHAVIOUR_DIR`` or ``ocean_bench/behaviour``."""
    if os.environ.get("OCEAN_BENCH_BEHAVIOUR_DIR"):
        return Path(os.environ["OCEAN_BENCH_BEHAVIOUR_DIR"]).expanduser()
    return Path(__file__).resolve().parent.parent / "behaviour"


def single_actor_state(actor: EnsembleTanhGaussianActor, member: int = 0) -> dict[str, torch.Tensor]:
    """Member ``member`` of a population actor as a :class:`~ocean_bench.nn.TanhGaussianActor` state
    dict: hidden layer i's EnsembleLinear weight (E, in, out) and bias (E, 1, out) become
    ``trunk.{2i}.weight`` (out, in) and ``trunk.{2i}.bias`` (out,), the output layer ``head.weight``,
    ``head.bias`` (the same [mean | log-std] order of the outputs)."""
    layers = actor.net.layers
    names = [f"trunk.{2 * i}" for i in range(len(layers) - 1)] + ["head"]
    state = {}
    for name, layer in zip(names, layers):
        state[f"{name}.weight"] = layer.weight.detach()[member].t()
        state[f"{name}.bias"] = layer.bias.detach()[member, 0]
    return state


def snapshot_state(actor: EnsembleTanhGaussianActor, env: str, step: int, hidden: tuple[int, ...],
                   member: int = 0) -> dict:
    """The fp16 snapshot of member ``member`` of ``actor`` (SAC's population actor) as a plain dict
    (tensors, ints, strs: ``weights_only``-safe) in the single actor's layout (:func:`single_actor_state`)."""
    weights = single_actor_state(actor, member)
    obs_dim = weights["trunk.0.weight" if "trunk.0.weight" in weights else "head.weight"].shape[1]
    act_dim = weights["head.weight"].shape[0] // 2
    return {"format": FORMAT, "env": env, "step": int(step), "obs_dim": int(obs_dim), "act_dim": int(act_dim),
            "hidden": [int(h) for h in hidden],
            "state_dict": {k: v.to("cpu", torch.float16).contiguous().clone() for k, v in weights.items()}}


def actor_from_state(state: dict) -> TanhGaussianActor:
    """A float32 CPU actor with the snapshot's weights (fp16 -> fp32, exact). Leaves the global
    torch RNG untouched (the layers' random init is discarded anyway)."""
    with torch.random.fork_rng(devices=[]):
        actor = TanhGaussianActor(state["obs_dim"], state["act_dim"], tuple(state["hidden"]))
    actor.load_state_dict({k: v.float() for k, v in state["state_dict"].items()})
    return actor.requires_grad_(False).eval()


def save_snapshot(state: dict, path: Path) -> None:
    """Write atomically (temp file, then rename)."""
    torch_save_atomic(state, path)


def load_snapshot(path: Path) -> dict:
    """Read a snapshot file with ``weights_only=True``; a clear error when it is missing or foreign."""
    if not path.exists():
        raise OceanBenchError(f"behaviour snapshot {path} is missing")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise OceanBenchError(f"behaviour snapshot {path} is unreadable ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise OceanBenchError(f"behaviour snapshot {path} is not an {FORMAT} file")
    return state


def load_actor(path: Path) -> TanhGaussianActor:
    return actor_from_state(load_snapshot(path))


def env_dir(env: str) -> Path:
    return behaviour_dir() / env


def read_record(env: str) -> dict:
    """The shipped ``behaviour.json`` of ``env``: keys ``env``, ``seed``, ``steps_trained``,
    ``snapshots`` (list of {step, normalized, return_mean, ...}), ``medium``, ``expert``
    ({step, file, normalized}), ``replay`` (list of {policy: "uniform" | file, steps}), ``config``."""
    path = env_dir(env) / RECORD
    if not path.exists():
        raise OceanBenchError(
            f"built-in {env} datasets need the behaviour record {path}, which is missing; train one with "
            f"`ocean-bench data train-behaviour {env}` then `ocean-bench data export-behaviour {env}`")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise OceanBenchError(f"behaviour record {path} is unreadable ({exc})") from exc


def shipped_files(env: str, kind: str) -> list[Path]:
    """The shipped snapshot files dataset ``kind`` of ``env`` is generated from (absent ones included)."""
    d = env_dir(env)
    if kind in ("medium", "expert"):
        return [d / f"{kind}.pt"]
    if kind == "medium-expert":
        return [d / "medium.pt", d / "expert.pt"]
    if kind == "medium-replay":
        if not (d / RECORD).exists():
            return [d / RECORD]
        return [d / RECORD] + [d / seg["policy"] for seg in read_record(env)["replay"] if seg["policy"] != "uniform"]
    return []


def require_shipped(env: str, kind: str) -> None:
    """Raise a one-line :class:`OceanBenchError` naming the first missing file and the command that makes it."""
    for path in [env_dir(env) / RECORD, *shipped_files(env, kind)]:
        if not path.exists():
            raise OceanBenchError(
                f"built-in {env}-{kind}-v2 needs the behaviour file {path}, which is missing; train it with "
                f"`ocean-bench data train-behaviour {env}` then `ocean-bench data export-behaviour {env}`")


def shipped_available(env: str, kind: str) -> bool:
    try:
        require_shipped(env, kind)
    except OceanBenchError:
        return False
    return True
