"""Test helpers for users of equievo, as TorchRL ships its mock envs.

* O_g(3) checks (``equievo.testing.og3``): ``random_graph_batch`` builds padded graph
  observations that follow docs/design.md §1-§3; ``random_og3_element`` draws a
  rotation about gravity (optionally with a reflection) and a horizontal translation;
  ``apply_og3`` transforms an observation; ``assert_invariant`` and
  ``assert_equivariant`` check a function against such a transformation.
* ``StageContractEnv`` (``equievo.testing.stage_contract``): a physics-free task env
  that keeps the design-stage contract, to test a design stage of your own. It loads
  on first access, so importing ``equievo.testing`` for the O_g(3) checks does not load
  MuJoCo.
"""

from __future__ import annotations

import importlib

from equievo.testing.og3 import (
    VECTOR_KEYS,
    apply_og3,
    assert_equivariant,
    assert_invariant,
    default_atol,
    max_abs_difference,
    random_graph_batch,
    random_og3_element,
    random_parents,
    rotate,
    rotation_x,
    rotation_z,
)

_LAZY = {"StageContractEnv": "equievo.testing.stage_contract"}

__all__ = [
    "StageContractEnv",
    "VECTOR_KEYS",
    "apply_og3",
    "assert_equivariant",
    "assert_invariant",
    "default_atol",
    "max_abs_difference",
    "random_graph_batch",
    "random_og3_element",
    "random_parents",
    "rotate",
    "rotation_x",
    "rotation_z",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'equievo.testing' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
