"""TorchRL's GAE with one value pass: the next observation's value reused where it is the next root.

In a collected ``[*B, T]`` batch the ``"next"`` observation of step ``t`` is the root
observation of step ``t + 1`` unless the episode was reset in between. TorchRL's GAE
calls the value network on both (two passes over the batch); :class:`ReusedValueGAE`
calls it on the roots, compares every value-network input of ``next[t]`` with
``root[t + 1]`` (exact equality, so a reset, a truncation or anything else that
differs is caught without reading ``done``) and calls the network again only on the
``next`` observations that differ, plus the last step of each trajectory. With a
row-wise value network the values are the same as two passes.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives.value import GAE


def next_equals_root(data: TensorDictBase, in_keys: list[NestedKey]) -> torch.Tensor | None:
    """Where ``data["next"][..., t]`` equals ``data[..., t + 1]`` in every key of ``in_keys``.

    Args:
        data: ``[*B, T]`` batch (time last) with a ``"next"`` sub-TensorDict.
        in_keys: the keys to compare.

    Returns:
        ``[*B, T - 1]`` bool, or ``None`` if a key is missing from the roots or from ``"next"``.
    """
    nxt = data.get("next")
    same = torch.ones(data.shape[:-1] + (data.shape[-1] - 1,), dtype=torch.bool, device=data.device)
    for key in in_keys:
        root_value, next_value = data.get(key, None), nxt.get(key, None)
        if root_value is None or next_value is None or root_value.shape != next_value.shape:
            return None
        time, steps = data.ndim - 1, data.shape[-1] - 1
        a, b = root_value.narrow(time, 1, steps), next_value.narrow(time, 0, steps)
        equal = a == b
        if equal.ndim > same.ndim:
            equal = equal.flatten(same.ndim).all(-1)
        same &= equal
    return same


class ReusedValueGAE(GAE):
    """``torchrl.objectives.value.GAE`` whose value pass over ``"next"`` reuses the roots' values.

    Same arguments as ``GAE``. The reuse applies when no functional parameters are
    passed (``params is None``) and the batch has a time dimension (the last); other
    calls are GAE's own.
    """

    def _call_value_nets(
        self,
        data: TensorDictBase,
        params: TensorDictBase,
        next_params: TensorDictBase,
        single_call: bool,
        value_key: NestedKey,
        detach_next: bool,
        vmap_randomness: str = "error",
        *,
        value_net: TensorDictModuleBase | None = None,
    ):
        value_net = self.value_network if value_net is None else value_net
        in_keys = list(value_net.in_keys)
        same = None
        if params is None and next_params is None and not single_call and data.ndim >= 1 and data.shape[-1] > 1:
            data = self._sanitize_next_obs_nan(data, in_keys)
            same = next_equals_root(data, in_keys)
        if same is None:
            return super()._call_value_nets(
                data, params, next_params, single_call, value_key, detach_next, vmap_randomness, value_net=value_net
            )
        value = value_net(data.select(*in_keys, strict=False)).get(value_key)
        time, steps = data.ndim - 1, data.shape[-1] - 1
        need = torch.cat([~same, same.new_ones(*same.shape[:-1], 1)], dim=-1)  # [*B, T]
        value_ = torch.empty_like(value)  # [*B, T, ...]
        value_.narrow(time, 0, steps)[same] = value.narrow(time, 1, steps)[same]
        if bool(need.any()):
            rest = data.get("next").select(*in_keys, strict=False)[need]
            value_[need] = value_net(rest).get(value_key)
        data.set(value_key, value)
        data.set(("next", value_key), value_)
        if detach_next:
            value_ = value_.detach()
        return value, value_, None
