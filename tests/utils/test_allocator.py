"""``keep_freed_memory``: freed big blocks are reused instead of page-faulting again."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from equievo.utils.allocator import keep_freed_memory

# A 48 MiB block is above glibc's largest dynamic mmap threshold (32 MiB): by default every
# allocation is a fresh mmap that faults on each of its ~12k pages when written.
_PROBE = textwrap.dedent(
    """
    import resource, sys, torch
    from equievo.utils.allocator import keep_freed_memory
    if sys.argv[1] == "keep":
        assert keep_freed_memory()
    for _ in range(3):  # warm-up: the heap's first growth faults either way
        x = torch.ones(12 << 20)
        del x
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(5):
        x = torch.ones(12 << 20)
        del x
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    """
)


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc only")
def test_freed_big_blocks_are_reused_without_page_faults():
    default, kept = _faults("default"), _faults("keep")
    assert default > 5 * 10_000  # 5 x 48 MiB of fresh pages (4 KiB each): the control
    assert kept < 1_000


def test_a_threshold_out_of_range_is_refused_with_its_value():
    with pytest.raises(ValueError, match=r"0 < threshold <= 2\^31 - 1 bytes, got 0"):
        keep_freed_memory(0)
    with pytest.raises(ValueError, match="got 4294967296"):
        keep_freed_memory(1 << 32)
