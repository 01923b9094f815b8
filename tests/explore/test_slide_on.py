"""atlas-slide's slide on from a root solution (``Roots.slide_on_m``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from gpatlas.actions import Poke, Slide
from gpatlas.atlas.planner import AtlasParams
from gpatlas.explore.strategies import SLIDE_ON_SPACING_M, AtlasSlide, slide_on
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.shape import ShapeModel

RADIUS = 0.05
CENTRE = np.array([0.3, -0.1, 0.2])
PROJECTION = AtlasParams().projection


@pytest.fixture(scope="module")
def cap_model():
    d = fibonacci_sphere(400)
    return ShapeModel().fit(CENTRE + RADIUS * d[d[:, 2] > 0.3])


def target_below(model, z=-0.2):
    """A point of the predicted surface below the seen cap (on the ray from the centre)."""
    d = np.array([np.sqrt(1 - z * z), 0.0, z])
    r = np.linspace(0.5, 2.0, 400) * RADIUS
    f = model.value(CENTRE + r[:, None] * d)
    return CENTRE + r[np.argmin(np.abs(f))] * d


def nearest_datum(model, point):
    data = model.surface_points_
    return data[np.argmin(np.linalg.norm(data - point, axis=1))]


def test_slide_on_walks_on_the_predicted_surface_away_from_the_data(cap_model):
    target = target_below(cap_model)
    datum = nearest_datum(cap_model, target)
    points, normals = slide_on(cap_model, target, 0.03, PROJECTION)
    assert len(points) == 3  # every centimetre, the target excluded
    # on f = 0, with outward unit normals
    gradient = np.linalg.norm(cap_model.gradient(points), axis=1)
    assert np.max(np.abs(cap_model.value(points)) / gradient) < 1e-4
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    radial = (points - CENTRE) / np.linalg.norm(points - CENTRE, axis=1)[:, None]
    assert np.min(np.sum(normals * radial, axis=1)) > 0.8
    # on from the target, away from the datum, with every waypoint
    from_target = np.linalg.norm(points - target, axis=1)
    from_datum = np.linalg.norm(points - datum, axis=1)
    assert np.all(np.diff(from_target) > 0) and from_target[0] < 1.5 * SLIDE_ON_SPACING_M
    assert np.all(np.diff(from_datum) > 0)
    assert from_datum[0] > np.linalg.norm(target - datum)
    # downhill, into the unseen lower half
    assert np.all(np.diff(points[:, 2]) < 0)


def test_a_root_millimetres_from_the_data_slides_on_too(cap_model):
    # most roots that atlas-slide poked with a minimum of 1 cm lay 5-10 mm from a datum
    target = target_below(cap_model, z=0.25)
    datum = nearest_datum(cap_model, target)
    minimum = AtlasParams().roots.slide_on_min_m
    assert minimum < np.linalg.norm(target - datum) < 0.01
    points, _ = slide_on(cap_model, target, 0.05, PROJECTION, min_distance_m=minimum)
    assert len(points) >= 2
    assert np.all(np.diff(np.linalg.norm(points - datum, axis=1)) > 0)
    assert np.all(np.diff(points[:, 2]) < 0)
    # atlas-slide slides there by default, and pokes with the minimum of before
    normal = (target - CENTRE) / np.linalg.norm(target - CENTRE)
    root_plan = SimpleNamespace(path_points=target[None], path_normals=normal[None])
    assert isinstance(AtlasSlide(AtlasParams())._action(root_plan, cap_model), Slide)
    before = AtlasParams().with_(**{"roots.slide_on_min_m": 0.01})
    assert isinstance(AtlasSlide(before)._action(root_plan, cap_model), Poke)


def test_nothing_to_slide_on_to(cap_model):
    assert slide_on(cap_model, target_below(cap_model), 0.0, PROJECTION) is None
    # the nearest datum at the target: no direction away from it
    assert slide_on(cap_model, cap_model.surface_points_[0], 0.05, PROJECTION) is None


def test_atlas_slide_slides_on_from_a_root_solution_and_pokes_without(cap_model):
    target = target_below(cap_model)
    normal = (target - CENTRE) / np.linalg.norm(target - CENTRE)
    root_plan = SimpleNamespace(path_points=target[None], path_normals=normal[None])
    on = AtlasParams().with_(**{"roots.slide_on_m": 0.05})
    action = AtlasSlide(on)._action(root_plan, cap_model)
    on_points, _ = slide_on(cap_model, target, 0.05, PROJECTION)
    assert isinstance(action, Slide) and len(on_points) >= 2
    np.testing.assert_allclose(action.waypoints, np.vstack([target, on_points]))
    np.testing.assert_allclose(action.directions[0], -normal)
    off = AtlasParams().with_(**{"roots.slide_on_m": 0.0})
    poke = AtlasSlide(off)._action(root_plan, cap_model)
    assert isinstance(poke, Poke)
    np.testing.assert_allclose(poke.target, target)
