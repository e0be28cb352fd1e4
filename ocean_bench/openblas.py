"""The portable path's kernels: fp32 and fp64 ``mm``, ``addmm``, ``bmm`` and ``baddbmm`` of CPU tensors
computed by numpy's OpenBLAS with its kernel fixed (``OPENBLAS_CORETYPE=Haswell``) at one thread, and a
correctly rounded ``sqrt``.

MKL picks its kernel by CPU vendor as well as by ISA: under ``MKL_CBWR=AVX2`` an Intel CPU runs another
kernel than an AMD one, and every product with K >= 256 differs in its last bits. MKL's only setting that
is the same on both vendors, ``MKL_CBWR=COMPATIBLE``, halves a SAC update's speed. OpenBLAS chooses its
kernel by the core type it is told, so the same product gives the same bits on every CPU that can run the
Haswell kernel (AVX2 and FMA), Intel or AMD. Its result depends on its thread count (a product split over
two threads sums in another order), so it runs at one.

ATen's fp32 ``sqrt`` is not correctly rounded, and its bits were seen to change between an AVX-512 CPU
and AVX2 ones under ``ATEN_CPU_CAPABILITY=avx2`` (Adam's step takes one): numpy's ``np.sqrt`` is exact.

:func:`install` registers these as the CPU kernels of the ATen ops in this process; autograd's
backward formulas call the same ops, so gradients go through them too. Other dtypes (bf16, integers) and
every other op keep ATen's kernels (through the ops' ``out=`` variants, which are not replaced). An op
that still reaches MKL (none of ocean-bench's hot paths do) runs under ``MKL_CBWR=COMPATIBLE``, which is
vendor-independent too, only slower. ``baddbmm(c, a, b)`` is ``c + a @ b``, rounded after the product
and after the sum.
"""

from __future__ import annotations

from functools import cache

from ocean_bench import OceanBenchError

#: the core type whose kernel computes the products (``OPENBLAS_CORETYPE``)
CORE = "Haswell"
_LIB = None  # the torch.library.Library holding the kernels, once installed


@cache
def _openblas():
    """numpy's OpenBLAS as loaded in this process (a ``ctypes.CDLL``); one line when numpy's BLAS is another."""
    import ctypes

    import numpy as np

    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    with open("/proc/self/maps") as fh:
        libs = sorted({line.split()[-1] for line in fh if "openblas" in line.rsplit("/", 1)[-1].lower()})
    if "openblas" not in str(blas.get("name", "")).lower() or not libs:
        raise OceanBenchError(f"numerics 'portable' needs numpy built with OpenBLAS; this numpy {np.__version__} "
                              f"uses {blas.get('name')}: install numpy's PyPI wheel (constraints.txt)")
    return ctypes.CDLL(libs[0])


def _symbol(lib, name: str):
    for prefix, suffix in (("scipy_", "64_"), ("", "64_"), ("", "")):
        fn = getattr(lib, f"{prefix}{name}{suffix}", None)
        if fn is not None:
            return fn
    raise OceanBenchError(f"numpy's OpenBLAS has no {name}: numerics 'portable' cannot check its kernel")


@cache
def core() -> str:
    """The core type whose kernels numpy's OpenBLAS runs in this process (read when numpy loaded it)."""
    import ctypes

    fn = _symbol(_openblas(), "openblas_get_corename")
    fn.restype = ctypes.c_char_p
    return fn().decode()


def on_core() -> bool:
    """numpy's OpenBLAS runs the :data:`CORE` kernel (False when numpy's BLAS is not OpenBLAS)."""
    try:
        return core().lower() == CORE.lower()
    except OceanBenchError:
        return False


def check() -> None:
    """A one-line error unless numpy's OpenBLAS runs the :data:`CORE` kernel; its thread count is set to one."""
    if not on_core():
        raise OceanBenchError(f"numerics 'portable' needs numpy's OpenBLAS on its {CORE} kernel; numpy was loaded "
                              f"before the path was chosen and runs {core()}")
    _symbol(_openblas(), "openblas_set_num_threads")(1)


def _kernels(torch, np) -> dict:
    """The CPU kernels, by ATen op name."""
    floats = (torch.float32, torch.float64)

    def ours(*ts) -> bool:  # all fp32, or all fp64
        return ts[0].dtype in floats and all(t.dtype == ts[0].dtype for t in ts)

    def product(aten):
        """``aten`` (``torch.mm`` or ``torch.bmm``): (n, k) @ (k, m) -> (n, m), or (e, n, k) @ (e, k, m) ->
        (e, n, m)."""
        def kernel(a, b):
            out = a.new_empty((*a.shape[:-1], b.shape[-1]))
            if not ours(a, b):
                return aten(a, b, out=out)
            np.matmul(a.detach().numpy(), b.detach().numpy(), out=out.numpy())
            return out
        return kernel

    def scaled(aten, prod):
        """``aten`` (``torch.addmm`` or ``torch.baddbmm``): beta * c + alpha * prod(a, b), c broadcast."""
        def kernel(c, a, b, *, beta=1, alpha=1):
            if not ours(c, a, b):
                return aten(c, a, b, beta=beta, alpha=alpha, out=a.new_empty((*a.shape[:-1], b.shape[-1])))
            out = prod(a, b)
            if alpha != 1:
                out.mul_(alpha)
            if beta == 0:  # c is ignored, NaN included, as ATen does
                return out
            return out.add_(c if beta == 1 else c * beta)
        return kernel

    mm, bmm = product(torch.mm), product(torch.bmm)

    def sqrt(a):
        """Correctly rounded (numpy's: one ``sqrtps`` per element)."""
        if a.dtype not in floats:
            dtype = a.dtype if a.is_floating_point() else torch.get_default_dtype()
            return torch.sqrt(a, out=torch.empty_like(a, dtype=dtype))
        out = torch.empty_like(a)
        np.sqrt(a.detach().numpy(), out=out.numpy())
        return out

    def sqrt_(a):
        if a.dtype not in floats:
            return torch.sqrt(a, out=a)
        view = a.detach().numpy()
        np.sqrt(view, out=view)
        return a

    return {"mm": mm, "addmm": scaled(torch.addmm, mm), "bmm": bmm, "baddbmm": scaled(torch.baddbmm, bmm),
            "sqrt": sqrt, "sqrt_": sqrt_}


def installed() -> bool:
    return _LIB is not None


def install() -> None:
    """Make this process's CPU ``mm``, ``addmm``, ``bmm``, ``baddbmm``, ``sqrt`` and ``sqrt_`` the kernels
    above (once)."""
    import warnings

    import numpy as np
    import torch

    global _LIB
    if _LIB is not None:
        return
    check()
    lib = torch.library.Library("aten", "IMPL")
    with warnings.catch_warnings():  # torch warns that a registered kernel is replaced: that is the point
        warnings.simplefilter("ignore")
        for name, fn in _kernels(torch, np).items():
            lib.impl(name, fn, "CPU")
    _LIB = lib
