"""keep_freed_memory: a large block freed and allocated again is reused, not mapped and faulted anew."""

import resource
import sys

import pytest
import torch

from ocean_bench.allocator import keep_freed_memory


def _faults_of_cycles(n: int = 8, mib: int = 48) -> int:
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(n):
        torch.empty(mib << 18).fill_(1.0)  # mib MiB of float32, touched, then freed
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_freed_large_block_is_reused_without_page_faults():
    pages = (48 << 20) // resource.getpagesize()
    assert _faults_of_cycles() > 4 * pages  # glibc's default: every cycle maps and faults its pages anew
    assert keep_freed_memory()
    _faults_of_cycles()  # the heap grows to its steady size first (a few blocks are faulted in once)
    assert _faults_of_cycles() <= 2 * pages  # at most 2 of 8 blocks faulted in, against all 8 by default
