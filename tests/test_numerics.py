"""The portable numeric path (ocean_bench/numerics.py): ocean-bench's setting wins over whatever path the
environment forces, for built-in data and for training; the record names the path; bad values and CPUs
that cannot run it are refused in one line before any work."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ocean_bench import OceanBenchError, numerics
from ocean_bench.cli import app
from ocean_bench.config import RunSpec
from ocean_bench.record import differences, distinct, same_numbers_expected
from ocean_bench.schedule import plan_threads

runner = CliRunner()

#: paths an environment may force before the CLI starts (the CPU's own AVX-512 paths where it has them)
FORCED = [{}, {"MKL_CBWR": "AUTO"},
          {"MKL_CBWR": "AVX2", "ATEN_CPU_CAPABILITY": "default", "OPENBLAS_CORETYPE": "Sandybridge",
           "OPENBLAS_NUM_THREADS": "2"},
          {"MKL_CBWR": "AVX512", "ATEN_CPU_CAPABILITY": "avx512"}, {"ATEN_CPU_CAPABILITY": "avx2"}]


def _cli(args: list[str], cache: Path, forced: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV}
    env.update(forced, OCEAN_BENCH_CACHE=str(cache), COLUMNS="200", OMP_NUM_THREADS="1")  # one thread on either path
    return subprocess.run([sys.executable, "-m", "ocean_bench.cli", *args], env=env, capture_output=True, text=True,
                          timeout=600)


def _fingerprint(out: subprocess.CompletedProcess) -> str:
    assert out.returncode == 0, out.stderr
    return out.stdout.split("fingerprint ")[1].split()[0]


def _scores(results: Path) -> list[float]:
    (f,) = (results / "single" / "runs").glob("*.parquet")
    return pd.read_parquet(f)["normalized_score_mean"].tolist()


def test_built_in_data_are_the_same_whatever_path_the_environment_forces(tmp_path):
    """Generation always runs on the portable path, in a child process when the CLI's own is another."""
    prints = {_fingerprint(_cli(["data", "generate", "hopper-medium-replay-v2", "--size", "2000"],
                                tmp_path / f"c{i}", forced)) for i, forced in enumerate(FORCED)}
    assert len(prints) == 1


def _portable_run(tmp_path: Path, name: str, forced: dict, path: str = "portable") -> list[float]:
    res = tmp_path / name
    out = _cli(["run", "single", "--task", "hopper-random-v2", "--profile", "test", "--numerics", path,
                "--results", str(res)], tmp_path / f"cache-{name}", forced)
    assert out.returncode == 0, out.stderr
    man = json.loads(next((res / "single" / "_manifests").glob("*.json")).read_text())
    assert man["record"]["numerics"] == numerics.label(path) and man["config"]["numerics"] == path
    return _scores(res)


def test_a_portable_run_gives_the_same_numbers_whatever_path_the_environment_forces(tmp_path):
    """Data, dynamics model and agent from an empty cache under two opposite forced paths: equal to the
    last bit. The default path under one of them differs, so the comparison can fail."""
    a = _portable_run(tmp_path, "a", FORCED[3])
    b = _portable_run(tmp_path, "b", FORCED[2])
    assert a == b
    assert _portable_run(tmp_path, "c", FORCED[2], path="default") != a


@pytest.mark.slow
def test_every_forced_path_gives_the_portable_numbers(tmp_path):
    runs = [_portable_run(tmp_path, f"r{i}", forced) for i, forced in enumerate(FORCED)]
    assert all(r == runs[0] for r in runs)


def test_an_unknown_numerics_value_is_one_line_and_exit_2(tmp_path):
    res = tmp_path / "res"
    for args in (["run", "single", "--numerics", "fast"], ["run", "suite", "smoke", "--numerics", "avx2"],
                 ["bench", "--numerics", "x"]):
        out = runner.invoke(app, [*args, "--results", str(res)] if args[0] == "run" else args)
        assert out.exit_code == 2, out.output
        assert "unknown numerics" in out.output and "allowed: default, portable" in out.output
    assert not res.exists()
    with pytest.raises(OceanBenchError, match="unknown numerics"):
        RunSpec(numerics="avx512")


def test_a_cpu_without_avx2_is_refused_before_any_work(tmp_path, monkeypatch):
    monkeypatch.setattr(numerics, "cpu_flags", lambda: {"sse2", "avx"})
    res = tmp_path / "res"
    for args in (["run", "single", "--numerics", "portable", "--results", str(res)],
                 ["run", "suite", "ci", "--results", str(res)]):  # the ci suite is portable by its defaults
        out = runner.invoke(app, args)
        assert out.exit_code == 2, out.output
        assert "needs a CPU with AVX2 and FMA" in out.output and "no AVX2, FMA" in out.output
        assert len(out.output.strip().splitlines()) == 1
    assert not res.exists()
    with pytest.raises(OceanBenchError, match="needs a CPU"):
        numerics.apply("portable")


def test_environment_sets_the_pinned_variables_for_children_and_restores_them(monkeypatch):
    monkeypatch.setenv("MKL_CBWR", "AVX512")
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    with numerics.environment("portable"):
        assert all(os.environ[k] == v for k, v in numerics.PORTABLE_ENV.items())
    assert os.environ["MKL_CBWR"] == "AVX512" and "ONEDNN_MAX_CPU_ISA" not in os.environ
    with numerics.environment("default"):
        assert os.environ["MKL_CBWR"] == "AVX512"


def test_this_test_process_is_not_portable_once_torch_has_chosen_its_kernels(monkeypatch):
    """ATen reads its capability once: a process that computed before choosing the path cannot become
    portable, and says so instead of computing under the portable name."""
    import torch

    torch.ones(2) + 1
    if torch.backends.cpu.get_cpu_capability() == "AVX2":
        pytest.skip("ATen already runs its AVX2 kernels here")
    for k in numerics.PORTABLE_ENV:
        monkeypatch.delenv(k, raising=False)
    assert numerics.current() == "default"
    with pytest.raises(OceanBenchError, match="before torch computes anything"):
        numerics.apply("portable")


def test_portable_records_compare_without_the_cpu_model():
    base = {"torch_threads": 1, "torch": "2", "numpy": "2", "gymnasium": "1", "mujoco": "4", "device_name": "cpu"}
    a = {**base, "numerics": numerics.PORTABLE_LABEL, "cpu_model": "AMD EPYC"}
    b = {**base, "numerics": numerics.PORTABLE_LABEL, "cpu_model": "Intel Xeon"}
    assert same_numbers_expected(a, b) and not differences(a, b) and not distinct([a, b])
    a_v1, b_v1 = {**a, "numerics": "portable"}, {**b, "numerics": "portable"}  # the path of before: vendor-dependent
    assert not same_numbers_expected(a_v1, b_v1) and differences(a_v1, b_v1) == ["cpu_model AMD EPYC -> Intel Xeon"]
    assert not same_numbers_expected(a_v1, a)
    assert differences(a_v1, a) == [f"numerics portable -> {numerics.PORTABLE_LABEL}"]
    a_def, b_def = {**a, "numerics": "default"}, {**b, "numerics": "default"}
    assert not same_numbers_expected(a_def, b_def) and differences(a_def, b_def) == ["cpu_model AMD EPYC -> Intel Xeon"]
    assert not same_numbers_expected(a, {**b, "torch_threads": 2})
    assert not same_numbers_expected(a, {k: v for k, v in b.items() if k != "mujoco"})  # a key not recorded
    assert same_numbers_expected({**a, "torch_threads": 1.0}, b)  # read back from a Parquet column with gaps


def test_a_portable_population_trains_at_one_thread_unless_asked(tmp_path):
    from ocean_bench.config import override

    portable = [override(RunSpec(), suite="t", numerics="portable")]
    default = [override(RunSpec(), suite="t", seed=1)]
    assert plan_threads(tmp_path, [portable, default], None, 2)[0] == [numerics.PORTABLE_THREADS, 2]
    assert plan_threads(tmp_path, [portable], 3, 2)[0] == [3]


def test_numerics_is_recorded_not_hashed():
    a, b = RunSpec(), RunSpec(numerics="portable")
    assert a.run_id == b.run_id


def test_call_portable_computes_in_a_portable_child_and_passes_errors_back():
    assert numerics.current() == "default"
    assert numerics.call_portable(_path_here) == "portable"
    with pytest.raises(OceanBenchError, match="bad input"):
        numerics.call_portable(_raises)
    ticks = []
    assert numerics.call_portable(_ticks, 3, progress=ticks.append) is None
    assert sum(ticks) == 3


def _path_here(progress=None) -> str:
    import torch

    torch.ones(3) * 2  # ATen chooses its kernels here
    assert torch.get_num_threads() == numerics.PORTABLE_THREADS
    return numerics.current()


def _raises(progress=None):
    raise OceanBenchError("bad input")


def _ticks(k, progress=None):
    for _ in range(k):
        progress(1)


def test_a_cached_dataset_from_the_old_path_is_set_aside_and_made_again(tmp_path, monkeypatch, capsys):
    from ocean_bench.data import builtin

    monkeypatch.setenv("OCEAN_BENCH_CACHE", str(tmp_path))
    ds = builtin.load_builtin("hopper-random-v2", 1500)
    path = builtin.builtin_path("hopper-random-v2", 1500)
    assert builtin.read_made_with(path) == builtin.made_with()
    ds.save_npz(path)  # as written before files said what made them
    capsys.readouterr()
    again = builtin.load_builtin("hopper-random-v2", 1500)
    assert "generated on an unrecorded numeric path" in capsys.readouterr().err
    assert path.with_name(path.name + ".unportable").exists() and again.fingerprint == ds.fingerprint
    ds.save_npz(path, extra={"made_with": json.dumps({"numerics": "portable", "mujoco": builtin.mujoco_version()})})
    builtin.load_builtin("hopper-random-v2", 1500)  # the portable path of before (MKL's products) is set aside too
    assert f"generated on numeric path portable, not {numerics.PORTABLE_LABEL}" in capsys.readouterr().err
    assert builtin.read_made_with(path) == builtin.made_with()
    ds.save_npz(path, extra={"made_with": json.dumps({"numerics": numerics.PORTABLE_LABEL, "mujoco": "3.1.0"})})
    builtin.load_builtin("hopper-random-v2", 1500)
    err = capsys.readouterr().err
    assert "generated with MuJoCo 3.1.0" in err and len(err.strip().splitlines()) == 1
    np.testing.assert_array_equal(builtin.load_builtin("hopper-random-v2", 1500).observations, ds.observations)


def _kernels_here(progress=None) -> dict:
    """In a portable child: the products and sqrt against numpy's, bit for bit; other dtypes still work."""
    import torch

    torch.manual_seed(0)
    a, b = torch.randn(3, 40, 300), torch.randn(3, 300, 7, requires_grad=True)
    c = torch.randn(3, 1, 7)
    y = torch.baddbmm(c, a, b)
    y.square().sum().backward()
    want_y = np.matmul(a.numpy(), b.detach().numpy()) + c.numpy()
    want_grad = np.matmul(a.numpy().transpose(0, 2, 1), 2 * y.detach().numpy())
    lin = torch.nn.Linear(300, 5)
    x = torch.randn(8, 300)
    v = torch.rand(1000) * 9
    inplace = v.clone().sqrt_()
    return {"baddbmm": bool(np.array_equal(y.detach().numpy(), want_y)),
            "grad": bool(np.array_equal(b.grad.numpy(), want_grad)),
            "addmm": bool(np.array_equal(lin(x).detach().numpy(), np.matmul(x.numpy(), lin.weight.detach().numpy().T)
                                         + lin.bias.detach().numpy())),
            "sqrt": bool(np.array_equal(torch.sqrt(v).numpy(), np.sqrt(v.numpy())))
            and bool(np.array_equal(inplace.numpy(), np.sqrt(v.numpy()))),
            "bf16": torch.mm(x.bfloat16(), x.bfloat16().T).dtype == torch.bfloat16,
            "int": torch.mm(torch.ones(2, 3, dtype=torch.int64), torch.ones(3, 2, dtype=torch.int64)).tolist(),
            "int_sqrt": torch.sqrt(torch.tensor([4, 9])).tolist(),
            "path": numerics.current()}


def test_the_portable_products_and_sqrt_are_numpys_openblas_bit_for_bit():
    got = numerics.call_portable(_kernels_here)
    assert got == {"baddbmm": True, "grad": True, "addmm": True, "sqrt": True, "bf16": True, "int": [[3, 3], [3, 3]],
                   "int_sqrt": [2.0, 3.0], "path": "portable"}


def test_numpy_loaded_on_another_openblas_kernel_is_refused_in_one_line():
    """numpy reads OPENBLAS_CORETYPE once, when it loads: a process whose numpy chose another kernel cannot
    become portable, and says so instead of computing under the portable name."""
    env = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV}
    env["OPENBLAS_CORETYPE"] = "Sandybridge"
    code = ("import numpy\nfrom ocean_bench import OceanBenchError, numerics\ntry:\n    numerics.apply('portable')\n"
            "except OceanBenchError as e:\n    print(e)\nprint(numerics.current())")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["numerics 'portable' needs numpy's OpenBLAS on its Haswell kernel; numpy was "
                                       "loaded before the path was chosen and runs Sandybridge", "default"]
