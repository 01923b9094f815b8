"""The goal of a solve (gpatlas.atlas.goal): a variance target relative to the GP's
amplitude, or a tolerance in metres; the planner and the strategies under a tolerance."""

from __future__ import annotations

import numpy as np
import pytest

from gpatlas.atlas.goal import Goal, as_goal
from gpatlas.atlas.planner import AtlasRRT
from gpatlas.atlas.sanity import sanity_check
from gpatlas.explore.strategies import band_poke
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.band import band_check, surface_sigma
from gpatlas.gp.shape import ShapeModel

CENTRE = np.array([0.3, -0.1, 0.2])
RADIUS = 0.08


@pytest.fixture(scope="module")
def half_sphere():
    pts = fibonacci_sphere(400)
    return ShapeModel().fit(CENTRE + RADIUS * pts[pts[:, 0] > 0.2])


def test_a_tolerance_is_the_surface_uncertainty_in_metres(half_sphere):
    goal = Goal(tolerance_m=0.004)
    assert goal.is_tolerance and goal.describe() == "tolerance 4 mm"
    pts = CENTRE + RADIUS * fibonacci_sphere(200)
    _, var = half_sphere.value_and_variance(pts)
    g = np.linalg.norm(half_sphere.gradient(pts), axis=1)
    # variance above the threshold exactly where 1.96 sigma_s exceeds the tolerance
    np.testing.assert_array_equal(goal.exceeds(var, g),
                                  goal.z * surface_sigma(half_sphere, pts) > 0.004)


def test_a_variance_target_is_relative_to_the_amplitude():
    goal = as_goal(0.1)
    assert not goal.is_tolerance and goal.describe() == "variance target 0.1"
    np.testing.assert_array_equal(goal.exceeds([0.05, 0.2], [1, 1]), [False, True])
    np.testing.assert_array_equal(goal.exceeds([0.05, 0.2], [1, 1], amplitude=1e-3),
                                  [True, True])
    np.testing.assert_array_equal(goal.exceeds([5e-5, 2e-4], [1, 1], amplitude=1e-3),
                                  [False, True])
    with pytest.raises(ValueError, match="variance_target must be > 0"):
        as_goal(0.0)


@pytest.mark.parametrize("tolerance", [0.002, 0.02])
def test_planner_under_a_tolerance_keeps_every_invariant(half_sphere, tolerance):
    for seed in range(3):
        plan = AtlasRRT().solve(half_sphere, np.random.default_rng(seed),
                                Goal(tolerance_m=tolerance))
        assert plan.goal.tolerance_m == tolerance
        assert sanity_check(half_sphere, plan) == [], plan.message
        if plan.status == "solution":
            leaf = plan.leaf
            sigma_s = np.sqrt(leaf.variance) / (leaf.gradient_norm / half_sphere.frame_.scale)
            assert plan.goal.z * sigma_s > tolerance


def test_band_poke_goes_through_the_far_band_towards_the_prediction(half_sphere):
    check = band_check(half_sphere)
    poke = band_poke(half_sphere, Goal(tolerance_m=0.005), np.argmax)
    assert poke is not None
    i = int(np.argmin(np.linalg.norm(check.boundary - poke.target, axis=1)))
    assert check.distance_m[i] == pytest.approx(check.distance_m.max())
    # the probe comes from outside: it heads into the predicted object (mu decreases)
    ahead = poke.target + 0.5 * check.distance_m[i] * poke.direction
    assert half_sphere.value(ahead[None])[0] < half_sphere.value(poke.target[None])[0]
    assert band_poke(half_sphere, Goal(tolerance_m=10.0), np.argmax) is None  # within
    assert band_poke(half_sphere, Goal(variance_target=0.1), np.argmax) is None
