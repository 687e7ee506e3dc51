"""Method and frame names are declared once (``equievo.methods``): the configs, the network
factories and the analysis read them from there."""

from __future__ import annotations

import dataclasses

from equievo import methods
from equievo.analysis import names
from equievo.analysis.figures import METHOD_COLORS
from equievo.configs import MethodConfig, SelfPlayConfig
from equievo.configs.groups import register_configs
from equievo.modules import factories


def _choices(cls, field):
    return tuple(next(f for f in dataclasses.fields(cls) if f.name == field).metadata["choices"])


def test_every_reader_takes_the_one_declaration():
    assert methods.METHOD_NAMES == ("plain", "equi", "evo", "equievo")
    assert methods.FRAMES == ("learned", "goal", "heading", "none")
    assert _choices(MethodConfig, "name") == methods.METHOD_NAMES
    assert _choices(MethodConfig, "frame") == methods.FRAMES
    assert _choices(SelfPlayConfig, "opponent_method") == ("", *methods.METHOD_NAMES)
    assert (factories.METHOD_NAMES, factories.FRAMES) == (methods.METHOD_NAMES, methods.FRAMES)
    assert tuple(methods.METHODS) == methods.METHOD_NAMES
    repo = register_configs().repo
    assert sorted(repo["method"]) == sorted(f"{m}.yaml" for m in methods.METHOD_NAMES)


def test_the_display_names_cover_the_declared_methods_and_frames():
    assert tuple(methods.METHOD_LABELS) == methods.METHOD_NAMES
    assert set(methods.FRAME_SUFFIXES) < set(methods.FRAMES)
    assert set(METHOD_COLORS) == set(methods.METHOD_LABELS.values())
    flat = {"method.name": "evo", "method.frame": "goal"}
    assert names.method_label(flat) == "Evo+DN"
    assert names.method_label({"method.name": "equievo", "method.frame": "learned"}) == "EquiEvo"
