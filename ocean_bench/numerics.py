"""The numeric path: which CPU code paths of MKL, ATen, OpenBLAS and oneDNN compute a run's numbers.

``default``: each library picks the fastest path for this CPU (AVX-512 where there is one), so the same
config, seed and thread count give other last bits on another CPU kind.

``portable`` (recorded as :data:`PORTABLE_LABEL`): every CPU-dependent path that can be chosen is pinned
before torch loads, the same on Intel and AMD, and the thread count is fixed (:data:`PORTABLE_THREADS`
unless asked). The same config, seed, thread count and library versions then give the same numbers, bit
for bit, on every x86-64 CPU with AVX2 and FMA (Intel since Haswell, 2013; AMD since Excavator, 2015,
and every Zen). Pinned (:data:`PORTABLE_ENV`, set over whatever the environment forces):

- fp32 and fp64 matrix products (``mm``, ``addmm``, ``bmm``, ``baddbmm``): numpy's OpenBLAS on its
  Haswell kernel at one thread (:mod:`ocean_bench.openblas`), ``OPENBLAS_CORETYPE=Haswell``,
  ``OPENBLAS_NUM_THREADS=1``; MKL picks its kernels by CPU vendor, so it computes none of them;
- MKL, for what still reaches it (its vector math functions: ``exp``, ``erf``, ...):
  ``MKL_CBWR=COMPATIBLE``, its one branch that is the same on both vendors;
- ATen's kernels, ``ATEN_CPU_CAPABILITY=avx2`` (element-wise ops, reductions, random sampling);
- oneDNN's ISA, ``ONEDNN_MAX_CPU_ISA=AVX2`` (bf16 matmuls).

Not pinned: glibc's libm (it picks its FMA variants on every CPU with AVX2 and FMA, so it is the same
on all the CPUs above), MuJoCo (its own compiled code, the same on every x86-64 CPU; another MuJoCo
version gives other numbers) and CUDA (a GPU is never portable: ``--device cuda`` with portable
numerics pins only the CPU side). ``tests/test_cross_cpu.py`` checks the pins under emulated Intel and
AMD CPUs.

Built-in data are always generated on the portable path (:func:`call_portable`), whatever a run's own
numerics: generation is cheap, and the data are then the same on every machine with the same MuJoCo.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import platform
import sys
import traceback
from collections.abc import Callable, Iterator
from functools import cache

from ocean_bench import OceanBenchError

NUMERICS = ("default", "portable")
PORTABLE_ENV = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2",
                "OPENBLAS_CORETYPE": "Haswell", "OPENBLAS_NUM_THREADS": "1"}
#: the portable path as records, cache files and cache keys name it; its version changes whenever a pin
#: does (version 1, unversioned ``portable``, ran the products on MKL's AVX2 branch, which differs
#: between Intel and AMD)
PORTABLE_LABEL = "portable-v2"
#: torch threads of a portable run unless the user asks for another count (a thread count changes how a
#: matrix product splits its sums; a count taken from the machine's cores would differ across machines)
PORTABLE_THREADS = 1
#: the CPU flags the portable path needs
PORTABLE_FLAGS = ("avx2", "fma")


def check_name(name: str) -> str:
    """``name`` if it is a numeric path, else a one-line error."""
    if name not in NUMERICS:
        raise OceanBenchError(f"unknown numerics {name!r}; allowed: {', '.join(NUMERICS)}")
    return name


@cache
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; elsewhere what ``platform`` knows)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith(("model name", "hardware", "cpu model")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def cpu_flags() -> set[str] | None:
    """The CPU's feature flags from ``/proc/cpuinfo`` (None where that cannot be read)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return None


def check_cpu() -> None:
    """A one-line refusal unless this CPU can run the portable path (x86-64 with AVX2 and FMA): a CPU
    without them would run another path, and so give other numbers, under the portable name."""
    machine = platform.machine().lower()
    if machine not in ("x86_64", "amd64"):
        raise OceanBenchError(f"numerics 'portable' is defined for x86-64 CPUs; this machine is {machine} "
                              f"({cpu_model()}): use --numerics default")
    flags = cpu_flags()
    missing = [f for f in PORTABLE_FLAGS if flags is None or f not in flags]
    if missing:
        need = " and ".join(f.upper() for f in PORTABLE_FLAGS)
        raise OceanBenchError(f"numerics 'portable' needs a CPU with {need}; "
                              f"{cpu_model()} has no {', '.join(missing).upper()}: use --numerics default")


def _aten_capability() -> str | None:
    """ATen's kernel capability in this process (None while torch is not loaded: it is read on first use)."""
    if "torch" not in sys.modules:
        return None
    return sys.modules["torch"].backends.cpu.get_cpu_capability()


def current() -> str:
    """The numeric path this process computes on: ``portable`` when every pinned variable holds its
    portable value, numpy (once loaded) runs OpenBLAS's Haswell kernels, and torch (once loaded) runs
    ATen's AVX2 kernels with the OpenBLAS products installed (:func:`apply` does it); else ``default``."""
    from ocean_bench import openblas

    if any(os.environ.get(k) != v for k, v in PORTABLE_ENV.items()):
        return "default"
    if "numpy" in sys.modules and not openblas.on_core():
        return "default"
    if "torch" not in sys.modules:
        return "portable"
    return "portable" if _aten_capability() == "AVX2" and openblas.installed() else "default"


def label(name: str) -> str:
    """What records, cache files and cache keys call the path ``name``: ``default``, or
    :data:`PORTABLE_LABEL` (the portable path's version)."""
    return PORTABLE_LABEL if check_name(name) == "portable" else name


def apply(name: str) -> None:
    """Make ``name`` this process's numeric path; for ``portable``, call it before torch computes
    anything (the CLI does, before it imports torch); it loads torch and installs the OpenBLAS products
    (:func:`ocean_bench.openblas.install`). ``default`` leaves the environment as it is. Raises one line
    when the CPU cannot run the portable path, or when numpy or torch has already chosen its kernels here."""
    check_name(name)
    if name == "default":
        return
    from ocean_bench import openblas

    check_cpu()
    if "numpy" in sys.modules:
        openblas.check()  # numpy read OPENBLAS_CORETYPE when it loaded
    os.environ.update(PORTABLE_ENV)
    import torch  # noqa: F401 - loads under the variables just set

    capability = _aten_capability()
    if capability != "AVX2":
        raise OceanBenchError(f"numerics 'portable' must be chosen before torch computes anything in the process; "
                              f"ATen already runs its {capability} kernels here")
    openblas.install()


@contextlib.contextmanager
def environment(name: str) -> Iterator[None]:
    """While the block runs, processes started from this one compute on ``name`` (``default``: the
    environment as it is); the variables are restored after."""
    check_name(name)
    if name == "default":
        yield
        return
    check_cpu()
    saved = {k: os.environ.get(k) for k in PORTABLE_ENV}
    os.environ.update(PORTABLE_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _child(fn, args, conn, ticks) -> None:
    try:
        apply("portable")
        import torch

        torch.set_num_threads(PORTABLE_THREADS)
        conn.send(("ok", fn(*args, progress=ticks.put)))
    except OceanBenchError as exc:
        conn.send(("error", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - sent to the parent whole
        conn.send(("crash", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


def call_portable(fn: Callable, *args, progress: Callable[[int], None] | None = None):
    """``fn(*args, progress=...)`` computed on the portable path at :data:`PORTABLE_THREADS` thread: here
    when this process is portable, else in a child process started under the portable environment
    (``fn`` and its result must pickle). ``progress(k)`` gets the child's progress ticks."""
    if current() == "portable":
        apply("portable")  # the products, when torch is not loaded yet
        torch = sys.modules["torch"]
        threads = torch.get_num_threads()
        torch.set_num_threads(PORTABLE_THREADS)
        try:
            return fn(*args, progress=progress)
        finally:
            torch.set_num_threads(threads)
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    ticks = ctx.Queue()
    with environment("portable"):
        proc = ctx.Process(target=_child, args=(fn, args, child, ticks), daemon=False)
        proc.start()
    child.close()
    try:
        while not parent.poll(0.2):
            _drain(ticks, progress)
            if not proc.is_alive() and not parent.poll(0.2):
                raise OceanBenchError(f"the portable-path process computing {fn.__name__} died "
                                      f"(exit code {proc.exitcode})")
        kind, value = parent.recv()
        proc.join(timeout=30)  # its last ticks are flushed as it exits
        _drain(ticks, progress)
    finally:
        proc.join(timeout=30)
        if proc.is_alive():
            proc.terminate()
    if kind == "ok":
        return value
    if kind == "error":
        raise OceanBenchError(value)
    raise RuntimeError(f"{fn.__name__} failed on the portable path: {value}")


def _drain(ticks, progress) -> None:
    import queue

    while True:
        try:
            k = ticks.get_nowait()
        except queue.Empty:
            return
        if progress is not None:
            progress(k)
