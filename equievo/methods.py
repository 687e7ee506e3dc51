"""The methods of the paper's comparison and the frames the networks canonicalise by, declared once.

``METHODS`` gives what each method sets: whether the design stages run (``evolve``) and
the frame of its networks (``frame``; ``none``: no canonicalisation, the plain GNN);
``METHOD_LABELS`` and ``FRAME_SUFFIXES`` how figures and tables name them. The configs
(``method=<name>``, ``selfplay.opponent_method``), the network factories
(``equievo.modules``) and the analysis (``equievo.analysis.names``) all read these names
from here.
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
METHODS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "plain": MappingProxyType({"name": "plain", "evolve": False, "frame": "none"}),
        "equi": MappingProxyType({"name": "equi", "evolve": False, "frame": "learned"}),
        "evo": MappingProxyType({"name": "evo", "evolve": True, "frame": "none"}),
        "equievo": MappingProxyType({"name": "equievo", "evolve": True, "frame": "learned"}),
    }
)
#: Method name -> its display name in figures and tables (the paper's EquiEvo, Evo, Equi;
#: ``plain``, the fixed body without subequivariance, is the paper's "Ant" / "Humanoid").
METHOD_LABELS: Mapping[str, str] = MappingProxyType(
    dict(zip(METHOD_NAMES, ("Plain", "Equi", "Evo", "EquiEvo"), strict=True))
)
#: The hand-crafted frames (paper Fig. 7) -> the suffix of a method's display name (Evo+DN,
#: Evo+HN); the learned frame is the method's own and ``none`` the default, without one.
FRAME_SUFFIXES: Mapping[str, str] = MappingProxyType({"goal": "+DN", "heading": "+HN"})

__all__ = ["FRAMES", "FRAME_SUFFIXES", "METHODS", "METHOD_LABELS", "METHOD_NAMES", "Frame", "Method"]
