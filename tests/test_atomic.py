"""ocean_bench.write_atomic: a failed write leaves the old file whole and no temporary file behind."""

from __future__ import annotations

import pytest
import torch

from ocean_bench import torch_save_atomic, write_atomic


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    path = tmp_path / "sub" / "f.txt"
    write_atomic(path, lambda tmp: tmp.write_text("old"))

    def half_then_fail(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomic(path, half_then_fail)
    assert path.read_text() == "old"
    assert sorted(p.name for p in path.parent.iterdir()) == ["f.txt"]


def test_torch_save_atomic_round_trips(tmp_path):
    torch_save_atomic({"w": torch.arange(3)}, tmp_path / "m.pt")
    assert torch.equal(torch.load(tmp_path / "m.pt", weights_only=True)["w"], torch.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]
