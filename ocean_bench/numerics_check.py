"""A fingerprint of the portable numeric path: the real code's numbers, hashed per component, small
enough to compute under an emulated CPU (``qemu-x86_64 -cpu MODEL``) in well under a minute.

``python -m ocean_bench.numerics_check [--set VAR=VALUE ...] [--mkl-products] [--only NAME ...]``
applies the portable path (then each ``--set`` over it; ``--mkl-products`` keeps MKL's products: a test
of the test puts back the path of before) and prints one JSON object,
``{"avx512f": ..., "aten": ..., "path": ..., "components": {name: sha1[:16]}}``.
``tests/test_cross_cpu.py`` requires one result natively and under emulated Intel and AMD models.
Components:

- ``products``: fp32 ``mm`` (5x11x256 ... 2048x512x300), ``bmm`` and its weight gradient, a
  ``Linear(256, 256)`` + SiLU forward and backward;
- ``aten``: element-wise ops (``exp``, ``log1p``, ``tanh``, ``erf``, ``softplus``, ...), reductions and
  random sampling (``rand``, ``randn``, ``randint``, ``multinomial``);
- ``sac``: three SAC population updates (2 seeds, batch 256, hopper's sizes); the parameters after;
- ``dynamics``: three training steps of the 7-member ensemble; the parameters after;
- ``ocean_rollout``: a 3-step OCEAN model rollout (n = 10) of SAC's policy on that ensemble;
- ``policy_data``: built-in ``hopper-medium-v2``'s first 300 transitions (the shipped medium snapshot,
  MuJoCo);
- ``maze``: the built-in ``maze2d-umaze-v1`` generator's first 300 steps (MuJoCo, numpy).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys


def _hash(*arrays) -> str:
    import numpy as np

    h = hashlib.sha1()
    for a in arrays:
        a = a.detach().cpu().numpy() if hasattr(a, "detach") else np.asarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def products() -> str:
    import torch

    torch.manual_seed(0)
    out = [torch.randn(m, k) @ torch.randn(k, n) for m, k, n in
           ((5, 11, 256), (256, 17, 256), (256, 256, 256), (256, 256, 6), (1000, 256, 1), (2048, 512, 300),
            (257, 333, 129))]
    x, w = torch.randn(7, 256, 14), torch.randn(7, 14, 200, requires_grad=True)
    y = torch.bmm(x, w)
    y.square().sum().backward()
    lin, inp = torch.nn.Linear(256, 256), torch.randn(256, 256, requires_grad=True)
    z = torch.nn.functional.silu(lin(inp))
    z.square().mean().backward()
    return _hash(*out, y, w.grad, z, lin.weight.grad, lin.bias.grad, inp.grad)


def aten() -> str:
    import torch

    torch.manual_seed(0)
    v = torch.randn(4096) * 3
    unary = [f(v) for f in (torch.exp, torch.tanh, torch.sigmoid, torch.erf, torch.sin, torch.nn.functional.softplus,
                            torch.nn.functional.silu)] + [torch.log1p(v.abs()), torch.sqrt(v.abs()), v.clamp(-1, 1)]
    m = v.view(64, 64)
    reductions = [v.sum(), v.mean(), v.std(), m.logsumexp(1), m.softmax(1), m.max(1).values, m.median(1).values,
                  m.cumsum(1), torch.linalg.vector_norm(m, dim=1)]
    g = torch.Generator().manual_seed(1)
    samples = [torch.rand(1000, generator=g), torch.randn(1000, generator=g),
               torch.randint(0, 100, (1000,), generator=g), torch.multinomial(m.softmax(1), 3, generator=g),
               torch.normal(torch.zeros(500), torch.ones(500))]
    return _hash(*unary, *reductions, *samples)


OBS, ACT = 11, 3


def _sac():
    from ocean_bench.agents.sac import SAC
    from ocean_bench.config import AgentConfig

    return SAC(AgentConfig(), OBS, ACT, "cpu", seeds=[0, 1])


def sac() -> str:
    import torch

    torch.manual_seed(0)
    P, b = 2, 256
    batch = {"observations": torch.randn(P, b, OBS), "actions": torch.rand(P, b, ACT) * 2 - 1,
             "rewards": torch.randn(P, b), "next_observations": torch.randn(P, b, OBS), "terminals": torch.zeros(P, b)}
    agent = _sac()
    for _ in range(3):
        agent.update(batch)
    return _hash(*_tensors(agent.state_dict()))


def _tensors(state):
    """The tensors of a nested state dict, in key order."""
    import torch

    if isinstance(state, torch.Tensor):
        yield state
    elif isinstance(state, dict):
        for k in sorted(state, key=str):
            yield from _tensors(state[k])
    elif isinstance(state, list | tuple):
        for v in state:
            yield from _tensors(v)


def _ensemble():
    import torch

    from ocean_bench.config import DynamicsConfig
    from ocean_bench.dynamics.ensemble import EnsembleDynamics
    from ocean_bench.dynamics.train import make_optimizer, train_step

    torch.manual_seed(0)
    cfg = DynamicsConfig()
    ens = EnsembleDynamics(OBS, ACT, cfg)
    opt = make_optimizer(ens)
    x, y = torch.randn(cfg.num_members, 256, OBS + ACT), torch.randn(cfg.num_members, 256, OBS + 1)
    for _ in range(3):
        train_step(ens, opt, x, y)
    return ens


def dynamics() -> str:
    return _hash(*_tensors(_ensemble().state_dict()))


def ocean_rollout() -> str:
    import torch

    from ocean_bench.config import RolloutConfig
    from ocean_bench.dynamics.ensemble import DynamicsModel
    from ocean_bench.envs import termination_fn
    from ocean_bench.rng import SeedGenerators
    from ocean_bench.rollout import make_rollout

    model = DynamicsModel(_ensemble(), termination_fn("hopper", "offlinerl_kit"))
    agent = _sac()
    torch.manual_seed(1)
    data_obs = 0.1 * torch.randn(400, OBS)
    data_obs[:, 0] += 1.2
    strategy = make_rollout(RolloutConfig(strategy="ocean"), 3, agent.penalty_estimator)
    with torch.no_grad():
        strategy.prepare(model, data_obs, torch.rand(400, ACT) * 2 - 1)
        trans, stats = strategy.rollout(data_obs[:128].view(2, 64, OBS), agent.rollout_policy, model,
                                        SeedGenerators([0, 1]))
    return _hash(*_tensors(trans), *_tensors(stats))


def policy_data() -> str:
    from ocean_bench.data.policy_data import generate_policy_data

    ds = generate_policy_data("hopper-medium-v2", 300, 0)
    return _hash(ds.observations, ds.actions, ds.rewards, ds.next_observations, ds.terminals)


def maze() -> str:
    from ocean_bench.maze import generate

    arrays = generate(300, 0)
    return _hash(*(arrays[k] for k in sorted(arrays)))


COMPONENTS = {f.__name__: f for f in (products, aten, sac, dynamics, ocean_rollout, policy_data, maze)}


def fingerprint(only: list[str] | None = None) -> dict[str, str]:
    """{component: hash} (of ``only``, else all) on this process's numeric path at one torch thread."""
    import torch

    torch.set_num_threads(1)
    return {name: fn() for name, fn in COMPONENTS.items() if not only or name in only}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ocean_bench.numerics_check", description=__doc__.split("\n")[0])
    parser.add_argument("--set", action="append", default=[], metavar="VAR=VALUE",
                        help="a variable set over the portable pins (a test of the test)")
    parser.add_argument("--mkl-products", action="store_true",
                        help="leave the matrix products on MKL (with --set MKL_CBWR=AVX2: the portable path of before)")
    parser.add_argument("--only", action="append", choices=list(COMPONENTS), help="compute these components only")
    args = parser.parse_args(argv)
    from ocean_bench import OceanBenchError, numerics

    try:
        numerics.check_cpu()
        os.environ.update(numerics.PORTABLE_ENV)
        for item in args.set:
            var, sep, value = item.partition("=")
            if not sep or not var:
                raise OceanBenchError(f"--set {item!r}: expected VAR=VALUE")
            os.environ[var] = value
        import torch

        from ocean_bench import openblas

        if not args.mkl_products:
            openblas.install()
    except OceanBenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    from numpy._core._multiarray_umath import __cpu_features__ as features

    # under qemu-user /proc/cpuinfo is the host's; numpy's CPUID reading is the emulated CPU's
    out = {"avx512f": bool(features.get("AVX512F")), "aten": torch.backends.cpu.get_cpu_capability(),
           "path": numerics.current(), "components": fingerprint(args.only)}
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
