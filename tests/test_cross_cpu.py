"""The portable path across CPU vendors: ``python -m ocean_bench.numerics_check`` (SAC and ensemble
updates, an OCEAN model rollout, built-in policy data, the maze generator, products and ATen's kernels)
gives one fingerprint natively and under emulated Intel and AMD CPUs (``qemu-x86_64 -cpu MODEL``,
Debian's ``qemu-user``; ``.ci/run`` installs it). The path of before (products on MKL under
``MKL_CBWR=AVX2``) gives other products under an emulated Intel CPU than under an emulated AMD one,
so the comparison can fail. Without qemu, or with a qemu that lacks a model, the tests skip with the reason."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

#: emulated CPUs: two Intel models and one AMD model, each with AVX2 and FMA
INTEL = ("Skylake-Client", "Haswell-v4")
AMD = ("EPYC-Rome",)
#: the portable path of before: products on MKL's AVX2 branch (its products only)
BEFORE = ["--set", "MKL_CBWR=AVX2", "--mkl-products", "--only", "products", "--only", "maze"]
TIMEOUT = 1200


def _qemu() -> str:
    qemu = shutil.which("qemu-x86_64")
    if qemu is None:
        pytest.skip("qemu-x86_64 is not installed (Debian: apt-get install qemu-user); .ci/run installs it")
    known = subprocess.run([qemu, "-cpu", "help"], capture_output=True, text=True, timeout=60).stdout.split()
    missing = [m for m in (*INTEL, *AMD) if m not in known]
    if missing:
        pytest.skip(f"this qemu ({qemu}) does not know the CPU model(s) {', '.join(missing)}")
    return qemu


def _start(cpu: str | None, extra: list[str], qemu: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "ocean_bench.numerics_check", *extra]
    if cpu is not None:
        cmd = [qemu, "-cpu", cpu, *cmd]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen, what: str) -> dict:
    out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0, f"{what}: exit {proc.returncode}\n{err[-3000:]}"
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def fingerprints() -> dict[tuple[str, str], dict]:
    """(cpu, "now" | "before") -> numerics_check's output; every process started at once."""
    qemu = _qemu()
    jobs = {("native", "now"): _start(None, [], qemu)}
    for cpu in (*INTEL, *AMD):
        jobs[(cpu, "now")] = _start(cpu, [], qemu)
    for cpu in (INTEL[0], AMD[0]):
        jobs[(cpu, "before")] = _start(cpu, BEFORE, qemu)
    try:
        return {key: _result(proc, f"{key[0]} ({key[1]})") for key, proc in jobs.items()}
    finally:
        for proc in jobs.values():
            if proc.poll() is None:
                proc.kill()


def test_the_portable_path_gives_one_fingerprint_on_emulated_intel_and_amd_cpus_and_natively(fingerprints):
    native = fingerprints[("native", "now")]
    assert native["path"] == "portable" and native["aten"] == "AVX2"
    for cpu in (*INTEL, *AMD):
        got = fingerprints[(cpu, "now")]
        assert got["path"] == "portable" and not got["avx512f"]  # the emulated CPU's CPUID: no AVX-512
        differ = [k for k, v in native["components"].items() if got["components"][k] != v]
        assert not differ, f"emulated {cpu} differs from this CPU in {differ}"


def test_the_path_of_before_differs_between_emulated_intel_and_amd(fingerprints):
    """The test above can fail: MKL's AVX2 branch computes other products on an Intel CPU."""
    intel, amd = fingerprints[(INTEL[0], "before")], fingerprints[(AMD[0], "before")]
    assert intel["path"] == amd["path"] == "default"  # not the portable path: a pin is replaced
    assert intel["components"]["products"] != amd["components"]["products"]
    assert intel["components"]["maze"] == amd["components"]["maze"]  # no products: the same anyway
