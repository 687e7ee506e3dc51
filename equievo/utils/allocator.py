"""Keeps freed heap memory in the process for reuse (glibc ``malloc``), so big tensors stop page-faulting.

A PPO step of the graph networks allocates and frees hundreds of tensors of 1-25 MB
(per-edge activations and their gradients, ``[E, 256]`` with ``E`` ~ 20k). glibc serves
blocks above its ``mmap`` threshold (128 KiB, raised on the fly up to 32 MiB) with fresh
``mmap`` calls and returns freed heap tops to the kernel above the trim threshold, so
every such tensor is zero-filled by the kernel page by page on its first write: about
20-30k minor page faults per 2048-sample equievo step (issue 17's profile, ``copy_`` of a
``linear`` bias into a fresh ``[E, 256]`` output among the slowest ops).
``keep_freed_memory`` raises both thresholds, so large blocks come from the heap and
freed ones stay there for the next allocation of the step (no fault after the first
step). Values are untouched; the cost is that the process keeps its peak heap resident.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

logger = logging.getLogger(__name__)

#: ``mallopt`` parameters (glibc ``malloc.h``).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: Default threshold: blocks up to 1 GiB come from the heap; heap tops up to 1 GiB are kept.
DEFAULT_THRESHOLD = 1 << 30


def keep_freed_memory(threshold: int = DEFAULT_THRESHOLD) -> bool:
    """Raises glibc's ``mmap`` and trim thresholds to ``threshold`` bytes for this process.

    Args:
        threshold: allocations up to this size come from the heap, and up to this much
            free memory at the heap's top is kept (``> 0``, at most 2^31 - 1 on glibc's
            ``int`` interface).

    Returns:
        ``True`` when both settings were applied; ``False`` (logged once per call) when
        the C library is not glibc or refused a setting (nothing else changes then).

    Raises:
        ValueError: ``threshold`` is not in ``(0, 2^31 - 1]``.
    """
    if not 0 < threshold <= 2**31 - 1:
        raise ValueError(f"keep_freed_memory: expected 0 < threshold <= 2^31 - 1 bytes, got {threshold}.")
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError) as error:
        logger.warning("keep_freed_memory: no glibc mallopt in %s (%s); allocator left as it is", name, error)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    # The trim threshold first: setting the mmap threshold also fixes it, and both stay fixed.
    applied = mallopt(M_TRIM_THRESHOLD, threshold) == 1 and mallopt(M_MMAP_THRESHOLD, threshold) == 1
    if not applied:
        logger.warning("keep_freed_memory: mallopt refused a threshold of %d bytes; allocator unchanged", threshold)
    return applied
