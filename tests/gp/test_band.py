"""Surface uncertainty in metres and the 95 % band (gpatlas.gp.band)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp import band
from gpatlas.gp.band import BandParams, band_check, surface_sigma
from gpatlas.gp.shape import GPParams, ShapeModel

CENTRE = np.array([0.3, -0.1, 0.2])
RADIUS = 0.08


def _sphere_model(n=400, half=False) -> ShapeModel:
    pts = fibonacci_sphere(n)
    if half:
        pts = pts[pts[:, 0] > 0.2]
    return ShapeModel(GPParams.paper()).fit(CENTRE + RADIUS * pts)


def test_surface_sigma_is_how_far_the_zero_level_set_moves():
    model = _sphere_model(half=True)
    rng = np.random.default_rng(0)
    dirs = fibonacci_sphere(50)[rng.choice(50, 8, replace=False)]
    def along(origin, direction, shift=0.0):
        return lambda s: model.value(origin + s * direction)[0] + shift

    for d in dirs:
        # the predicted surface along this ray from the centre
        p = CENTRE + brentq(along(CENTRE, d), 0.2 * RADIUS, 3 * RADIUS) * d
        normal = model.gradient(p)[0]
        normal /= np.linalg.norm(normal)
        sigma_f = np.sqrt(model.variance(p)[0])
        for delta in (1e-3, -1e-3):  # the mean shifted by delta standard deviations
            t = brentq(along(p, normal, delta * sigma_f), -0.5 * RADIUS, 0.5 * RADIUS)
            assert abs(t) / abs(delta) == pytest.approx(surface_sigma(model, p)[0], rel=2e-3)


def _ml_sphere_check(n: int, half: bool):
    pts = fibonacci_sphere(n)
    if half:
        pts = pts[pts[:, 0] > 0.2]
    model = ShapeModel().fit(CENTRE + RADIUS * pts)  # the default preset: estimated amplitude
    return band_check(model, BandParams(resolution=40))


def test_band_of_a_well_seen_sphere_is_thin_and_attached():
    check = _ml_sphere_check(800, half=False)
    assert len(check.surface) > 100 and len(check.boundary) > 100
    r = np.linalg.norm(check.surface - CENTRE, axis=1)
    assert np.all(np.abs(r - RADIUS) < 0.02 * RADIUS)
    assert check.within(1e-3)  # 8 cm sphere seen from everywhere: known to a millimetre


def test_band_of_a_half_seen_sphere_reaches_far_from_the_prediction_on_the_unseen_side():
    check = _ml_sphere_check(400, half=True)
    far = check.distance_m > 5e-3
    assert far.any() and not check.within(5e-3)
    # the far boundary is on the unseen side (x below the seen cap's edge)
    assert np.median(check.boundary[far, 0] - CENTRE[0]) < 0.2 * RADIUS
    # approach directions are unit vectors towards the prediction
    norms = np.linalg.norm(check.approach, axis=1)
    assert np.allclose(norms[norms > 0], 1.0)
    assert check.within(np.inf) and not check.within(0.0)


@pytest.mark.parametrize("half", [False, True])
@pytest.mark.parametrize("rows", [20, 100, 10_000])  # 10,000 > n: the prior's bound
def test_band_check_with_a_bounded_variance_gives_the_boundary_of_the_exact_one(half, rows):
    pts = fibonacci_sphere(400)
    model = ShapeModel().fit(CENTRE + RADIUS * (pts[pts[:, 0] > 0.2] if half else pts))
    params = BandParams(resolution=24, bound_rows=rows)
    fast = band_check(model, params)
    exact = band.band_check_everywhere(model, params)
    assert len(exact.boundary) > 100
    np.testing.assert_allclose(fast.boundary, exact.boundary, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.distance_m, exact.distance_m, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(fast.surface, exact.surface)


def test_the_variance_bound_is_a_bound_and_leaves_little_to_evaluate():
    pts = fibonacci_sphere(600)
    model = ShapeModel().fit(CENTRE + RADIUS * pts[pts[:, 0] > -0.5])
    grid, _ = band._grid(BandParams(resolution=20))
    exact = np.sqrt(np.maximum(model.gp_.predict(grid)[1], 0.0))
    bound = band._sd_bound(model, grid, 50)
    assert np.all(bound >= exact * (1 - 1e-9))
    mu = model.gp_.predict(grid, return_variance=False)
    z = band.Z95
    prior = np.sqrt(model.prior_variance_)
    assert np.mean(np.abs(mu) <= z * bound) < 0.5 * np.mean(np.abs(mu) <= z * prior)
