"""Behaviour-policy actor snapshots: small fp16 files, and the shipped per-env records.

A snapshot is the actor of the project's SAC (:class:`~ocean_bench.nn.TanhGaussianActor`)
only, its weights stored as float16 (a hidden [256, 256] actor is ~145 kB). It is written with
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

from ocean_bench import OceanBenchError
from ocean_bench.nn import TanhGaussianActor

FORMAT = "ocean-bench-actor-v1"
RECORD = "behaviour.json"


def behaviour_dir() -> Path:
    """Root of the shipped behaviour files: ``$OCEAN_BENCH_BEHAVIOUR_DIR`` or ``ocean_bench/behaviour``."""
    if os.environ.get("OCEAN_BENCH_BEHAVIOUR_DIR"):
        return Path(os.environ["OCEAN_BENCH_BEHAVIOUR_DIR"]).expanduser()
    return Path(__file__).resolve().parent.parent / "behaviour"


def snapshot_state(actor: TanhGaussianActor, env: str, step: int, hidden: tuple[int, ...]) -> dict:
    """The fp16 snapshot of ``actor`` as a plain dict (tensors, ints, strs: ``weights_only``-safe)."""
    obs_dim = actor.trunk[0].in_features if len(actor.trunk) else actor.head.in_features
    act_dim = actor.head.out_features // 2
    return {"format": FORMAT, "env": env, "step": int(step), "obs_dim": int(obs_dim), "act_dim": int(act_dim),
            "hidden": [int(h) for h in hidden],
            "state_dict": {k: v.detach().to("cpu", torch.float16).clone() for k, v in actor.state_dict().items()}}


def actor_from_state(state: dict) -> TanhGaussianActor:
    """A float32 CPU actor with the snapshot's weights (fp16 -> fp32, exact). Leaves the global
    torch RNG untouched (the layers' random init is discarded anyway)."""
    with torch.random.fork_rng(devices=[]):
        actor = TanhGaussianActor(state["obs_dim"], state["act_dim"], tuple(state["hidden"]))
    actor.load_state_dict({k: v.float() for k, v in state["state_dict"].items()})
    return actor.requires_grad_(False).eval()


def save_snapshot(state: dict, path: Path) -> None:
    """Write atomically (temp file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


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
