"""What a run's numbers depend on beyond its config: the compute record.

The same code, config and seed give bit-identical numbers only under the same torch thread count,
CPU kind, device and library versions (the thread count changes how a matrix product splits its
sums, and so its last bits). Each run's manifest and each of its result rows carry this record, each
cached dynamics model carries it too, and ``status`` / ``report`` flag a cell whose runs differ in it.
"""

from __future__ import annotations

import os

from ocean_bench.numerics import PORTABLE_LABEL, cpu_model, current, label

#: the record's keys that the numbers depend on (a difference in any of them is another sample);
#: ``torch_interop_threads`` is recorded but does not change a single-process run's numbers
DEPENDS_ON = ("numerics", "torch_threads", "cpu_model", "device_name", "torch", "numpy", "gymnasium", "mujoco")
KEYS = ("numerics", "torch_threads", "torch_interop_threads", "cpu_model", "device_name", "torch", "numpy", "gymnasium",
        "mujoco")
#: the Parquet column of each key (``record_`` keeps them apart from the run's other columns)
COLUMNS = {k: f"record_{k}" for k in KEYS}


def device_name(device: str) -> str:
    """``cpu``, or the GPU's name for a CUDA device (``cuda:0 NVIDIA H100 80GB HBM3``)."""
    import torch

    if not str(device).startswith("cuda") or not torch.cuda.is_available():
        return "cpu"
    return f"{device} {torch.cuda.get_device_name(torch.device(device))}"


def compute_record(device: str = "cpu") -> dict:
    """This process's record, now: numeric path, torch intra-op / inter-op threads, CPU model, device,
    versions."""
    import gymnasium
    import mujoco
    import numpy
    import torch

    rec = {"numerics": label(current()), "torch_threads": torch.get_num_threads(),
           "torch_interop_threads": torch.get_num_interop_threads(),
           "cpu_model": cpu_model(), "device_name": device_name(device), "torch": torch.__version__,
           "numpy": numpy.__version__, "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}
    if str(device).startswith("cuda"):  # which physical GPU "cuda:0" is, under Ray (or any scheduler)
        rec["cuda_visible_devices"] = os.environ.get("CUDA_VISIBLE_DEVICES")
    return rec


def depends_on(records: list[dict]) -> tuple[str, ...]:
    """The :data:`DEPENDS_ON` keys that ``records``' numbers depend on: all of them, less ``cpu_model``
    when every record is on the portable numeric path of this version, :data:`PORTABLE_LABEL` (its numbers are
    the same on every x86-64 CPU; the unversioned ``portable`` of before differs between Intel and AMD)."""
    if records and all(r.get("numerics") == PORTABLE_LABEL for r in records):
        return tuple(k for k in DEPENDS_ON if k != "cpu_model")
    return DEPENDS_ON


def differences(before: dict | None, now: dict | None) -> list[str]:
    """The :func:`depends_on` keys whose values differ, as ``key a -> b``; keys either side lacks are
    not compared (a record written before the key existed)."""
    if not before or not now:
        return []
    return [f"{k} {before[k]} -> {now[k]}" for k in depends_on([before, now])
            if k in before and k in now and before[k] != now[k]]


def same_numbers_expected(a: dict | None, b: dict | None) -> bool:
    """True when two runs of one config and seed under records ``a`` and ``b`` must give equal numbers:
    both records have every :func:`depends_on` key, with equal values."""
    if not a or not b:
        return False
    keys = depends_on([a, b])
    return all(k in a and k in b and _plain(a[k]) == _plain(b[k]) for k in keys)


def _plain(v):  # a thread count read back from a Parquet column with gaps is a float
    return int(v) if isinstance(v, float) and v.is_integer() else v


def distinct(records: list[dict]) -> dict[str, list]:
    """``{key: sorted distinct values}`` for the :func:`depends_on` keys on which ``records`` disagree
    (missing values are not counted)."""
    out = {}
    for k in depends_on(records):
        values = {_plain(r[k]) for r in records if r.get(k) is not None and r.get(k) == r.get(k)}
        if len(values) > 1:
            out[k] = sorted(values, key=str)
    return out


def describe_mixed(mixed: dict[str, list]) -> str:
    """``torch_threads 1 / 2, cpu_model A / B``."""
    return ", ".join(f"{k} {' / '.join(map(str, v))}" for k, v in mixed.items())
