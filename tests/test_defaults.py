"""One meaning of "default": every stage's parameter class constructed without arguments is the
``default`` preset's stage, and ``paper()`` spells out the original's values (issue #11)."""

from __future__ import annotations

from dataclasses import fields

import pytest

from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.presets import get_preset
from gpatlas.sim.probe import ProbeParams

#: The stages of a preset whose class defaults are the default preset's.
STAGES = ("gp", "stop", "explorer", "probe", "camera", "surface")


@pytest.mark.parametrize("stage", STAGES)
def test_class_defaults_are_the_default_preset(stage):
    preset_value = getattr(get_preset("default"), stage)
    assert type(preset_value)() == preset_value


def test_a_shape_model_without_parameters_models_with_the_default_preset():
    assert ShapeModel().params_ == get_preset("default").gp


def test_paper_classmethods_are_the_paper_preset():
    paper = get_preset("paper")
    assert GPParams.paper() == paper.gp
    assert ProbeParams.paper() == paper.probe
    assert ProbeParams.paper(tip_radius=0.01) == paper.probe.with_(tip_radius=0.01)


def test_the_paper_gp_is_the_originals():
    p = GPParams.paper()
    assert (p.noise_camera, p.noise_touch, p.noise_free, p.noise_prior) == (0.05,) * 4
    assert p.frame_scale_factor == 1.0
    assert p.prior_ring_z == (-2 / 3, 0.0, 2 / 3) and p.prior_azimuths == 5
    assert p != GPParams()


@pytest.mark.parametrize("cls", [GPParams, ProbeParams], ids=lambda c: c.__name__)
def test_paper_spells_out_every_value(cls):
    # paper() passes every field to the constructor, so a changed default cannot change it:
    # called with ``dict`` for the class, it returns exactly the values it passes.
    spelled_out = cls.paper.__func__(dict)
    assert set(spelled_out) == {f.name for f in fields(cls)}
    assert cls(**spelled_out) == cls.paper()
