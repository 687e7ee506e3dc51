"""intra_op_threads sets torch's intra-op threads for a block and restores them."""

from __future__ import annotations

import pytest
import torch

from equievo.utils.threads import intra_op_threads


def test_sets_and_restores_the_thread_count():
    before = torch.get_num_threads()
    target = 2 if before != 2 else 1
    with intra_op_threads(target):
        assert torch.get_num_threads() == target
    assert torch.get_num_threads() == before


def test_restores_after_an_error():
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError, match="inside"):
        with intra_op_threads(2 if before != 2 else 1):
            raise RuntimeError("inside")
    assert torch.get_num_threads() == before


def test_refuses_a_count_below_one():
    with pytest.raises(ValueError, match="expected a thread count >= 1, got 0"):
        with intra_op_threads(0):
            pass
