"""What a run's numbers depend on beyond its config: the compute record.

The same code, config and seed give bit-identical numbers only under the same torch thread count,
CPU kind, device and library versions (the thread count changes how a matrix product splits its
sums, and so its last bits). Each run's manifest and each of its result rows carry this record, each
cached dynamics model carries it too, and ``status`` / ``report`` flag a cell whose runs differ in it.
"""

from __future__ import annotations

import platform
from functools import cache

#: the record's keys that the numbers depend on (a difference in any of them is another sample);
#: ``torch_interop_threads`` is recorded but does not change a single-process run's numbers
DEPENDS_ON = ("torch_threads", "cpu_model", "device_name", "torch", "numpy", "gymnasium", "mujoco")
KEYS = ("torch_threads", "torch_interop_threads", "cpu_model", "device_name", "torch", "numpy", "gymnasium",
        "mujoco")
#: the Parquet column of each key (``record_`` keeps them apart from the run's other columns)
COLUMNS = {k: f"record_{k}" for k in KEYS}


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


def device_name(device: str) -> str:
    """``cpu``, or the GPU's name for a CUDA device (``cuda:0 NVIDIA H100 80GB HBM3``)."""
    import torch

    if not str(device).startswith("cuda") or not torch.cuda.is_available():
        return "cpu"
    return f"{device} {torch.cuda.get_device_name(torch.device(device))}"


def compute_record(device: str = "cpu") -> dict:
    """This process's record, now: torch intra-op / inter-op threads, CPU model, device, versions."""
    import gymnasium
    import mujoco
    import numpy
    import torch

    return {"torch_threads": torch.get_num_threads(), "torch_interop_threads": torch.get_num_interop_threads(),
            "cpu_model": cpu_model(), "device_name": device_name(device), "torch": torch.__version__,
            "numpy": numpy.__version__, "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}


def differences(before: dict | None, now: dict | None) -> list[str]:
    """The :data:`DEPENDS_ON` keys whose values differ, as ``key a -> b``; keys either side lacks are
    not compared (a record written before the key existed)."""
    if not before or not now:
        return []
    return [f"{k} {before[k]} -> {now[k]}" for k in DEPENDS_ON
            if k in before and k in now and before[k] != now[k]]


def distinct(records: list[dict]) -> dict[str, list]:
    """``{key: sorted distinct values}`` for the :data:`DEPENDS_ON` keys on which ``records`` disagree
    (missing values are not counted)."""
    def plain(v):  # a thread count read back from a Parquet column with gaps is a float
        return int(v) if isinstance(v, float) and v.is_integer() else v

    out = {}
    for k in DEPENDS_ON:
        values = {plain(r[k]) for r in records if r.get(k) is not None and r.get(k) == r.get(k)}
        if len(values) > 1:
            out[k] = sorted(values, key=str)
    return out


def describe_mixed(mixed: dict[str, list]) -> str:
    """``torch_threads 1 / 2, cpu_model A / B``."""
    return ", ".join(f"{k} {' / '.join(map(str, v))}" for k, v in mixed.items())
