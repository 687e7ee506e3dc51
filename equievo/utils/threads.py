"""Torch intra-op threads for one phase of training (collection on one, the update on all)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def intra_op_threads(count: int) -> Iterator[None]:
    """Runs the block on ``count`` torch intra-op threads, then restores the previous count.

    Training collects on few threads (the physics keeps its own pool, and a policy call's
    tensors are small) and updates on all cores (minibatches of thousands of samples).

    Args:
        count: threads for the block (``>= 1``).

    Raises:
        ValueError: ``count`` is below 1.
    """
    if count < 1:
        raise ValueError(f"intra_op_threads: expected a thread count >= 1, got {count}.")
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
