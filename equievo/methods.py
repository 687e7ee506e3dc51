"""The methods of the paper's comparison and the frames the networks canonicalise by, declared once.

``METHODS`` gives what each method sets: whether the design stages run (``evolve``) and
the frame of its networks (``frame``; ``none``: no canonicalisation, the plain GNN). The
configs (``method=<name>``) and the network factories (``equievo.modules``) both read
these names from here.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, Literal, get_args

Method = Literal["plain", "equi", "evo", "equievo"]
Frame = Literal["learned", "goal", "heading", "none"]
#: The method names, in the paper's order of Fig. 4.
METHOD_NAMES: tuple[str, ...] = get_args(Method)
#: The frames of the networks: the learned LRF, the goal direction, the heading, none.
FRAMES: tuple[str, ...] = get_args(Frame)
#: Method name -> the method fields it sets (the ablation switches stay user-settable).
METHODS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    "plain": MappingProxyType({"name": "plain", "evolve": False, "frame": "none"}),
    "equi": MappingProxyType({"name": "equi", "evolve": False, "frame": "learned"}),
    "evo": MappingProxyType({"name": "evo", "evolve": True, "frame": "none"}),
    "equievo": MappingProxyType({"name": "equievo", "evolve": True, "frame": "learned"}),
})  # fmt: skip

__all__ = ["FRAMES", "METHODS", "METHOD_NAMES", "Frame", "Method"]
