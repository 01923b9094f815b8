"""The preset registry (gpatlas.presets): one meaning of "default", JSON round trips."""

from __future__ import annotations

import json

import pytest

from gpatlas.atlas.params import AtlasParams
from gpatlas.explore.loop import ExplorerParams, StopCriteria
from gpatlas.gp.shape import GPParams
from gpatlas.gp.surface import SurfaceParams
from gpatlas.presets import PRESETS, Preset, get_preset
from gpatlas.sim.camera import CameraParams
from gpatlas.sim.probe import ProbeParams


def test_the_default_preset_is_every_stage_class_default():
    default = get_preset("default")
    assert default == Preset()
    assert AtlasParams() == default.atlas
    assert (default.gp, default.stop, default.explorer, default.probe, default.camera,
            default.surface) == (GPParams(), StopCriteria(), ExplorerParams(), ProbeParams(),
                                 CameraParams(), SurfaceParams())
    assert default.stop.variance_target == 0.1 and default.stop.schedule_start is None
    assert default.atlas.limits.max_trees == 8  # the forest


def test_the_default_preset_keeps_its_gp_values():
    gp = get_preset("default").gp
    assert (gp.noise_camera, gp.noise_touch, gp.frame_scale_factor) == (0.001, 0.0005, 1.3)
    assert gp.hyper_every == 10


def test_the_paper_preset_is_the_original():
    paper = get_preset("paper")
    assert paper.atlas == AtlasParams.paper()
    assert paper.atlas.limits.max_trees == 1 and paper.atlas.sampling.sample_variance == "tangent"
    assert paper.stop.targets() == [0.2, 0.1]
    assert paper.gp == GPParams.paper() and paper.probe == ProbeParams.paper()


@pytest.mark.parametrize("name", list(PRESETS))
def test_a_preset_round_trips_through_json(name):
    preset = get_preset(name)
    data = json.loads(json.dumps(preset.to_dict()))
    assert set(data) == {"name", "gp", "atlas", "stop", "explorer", "probe", "camera",
                         "surface", "history_resolution"}
    assert set(data["atlas"]) == {"radius", "sampling", "projection", "limits", "roots"}
    back = Preset.from_dict(data)
    assert back == preset and back.to_dict() == preset.to_dict()


def test_presets_change_by_dotted_names_and_refuse_bad_values():
    p = get_preset("default").with_(**{"atlas.limits.max_charts": 40, "history_resolution": 0,
                                       "name": "quick"})
    assert p.atlas.limits.max_charts == 40 and p.history_resolution == 0 and p.name == "quick"
    assert p.atlas.limits.max_iterations == get_preset("default").atlas.limits.max_iterations
    with pytest.raises(ValueError, match=r"Preset.name must be a string matching"):
        Preset(name="my preset/1")  # it goes into run ids and folder names
    with pytest.raises(ValueError, match=r"Limits needs max_charts <= max_iterations"):
        Preset.from_dict({"atlas": {"limits": {"max_charts": 5000}}})
    with pytest.raises(ValueError, match=r"StopCriteria has no parameter 'max_variance'"):
        Preset.from_dict({"stop": {"max_variance": 0.1}})
    with pytest.raises(ValueError, match="unknown preset 'fast'; choose one of paper, default"):
        get_preset("fast")
