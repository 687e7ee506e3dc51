"""The TensorDict entries a design stage writes: owned nested writes and the batch shape of a key's group.

``set_owned`` writes a nested key of a TensorDict that ``Transform.inv`` shallow-copied
without touching the caller's sub-TensorDicts; ``group_shape`` gives the batch shape of
the group that holds a key (``[B]`` for a single-agent key, ``[B, M]`` under
``keys.AGENTS``), so a stage shapes its counter and stage per element or per agent.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite


def set_owned(td: TensorDictBase, key: NestedKey, value) -> None:
    """Sets ``key`` after replacing every sub-TensorDict on its path by a shallow copy.

    ``Transform.inv`` only shallow-copies the root, so setting a nested key in place
    would also change the caller's TensorDict.
    """
    if isinstance(key, tuple) and len(key) > 1:
        child = td.get(key[0], None)
        child = td.empty() if child is None else child.clone(recurse=False)
        set_owned(child, key[1:] if len(key) > 2 else key[1], value)
        td.set(key[0], child)
    else:
        td.set(key, value)


def group_shape(container: TensorDictBase | Composite, key: NestedKey) -> torch.Size:
    """The batch shape of the group that holds ``key`` in ``container`` (its own shape without one).

    In TorchRL's multi-agent layout a per-agent key such as ``keys.AGENT_STAGE`` lives in
    a group of batch ``[B, M]``; a single-agent key's group has the root batch ``[B]``.
    """
    group = container.get(key[:-1], None) if isinstance(key, tuple) and len(key) > 1 else None
    return (group if group is not None else container).shape


__all__ = ["group_shape", "set_owned"]
