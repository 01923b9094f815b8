"""Tests for gpatlas.geometry and the shared validators."""

import numpy as np
import pytest

from gpatlas._validate import integer_at_least
from gpatlas.geometry import ellipsoid_view, fibonacci_sphere
from gpatlas.sim.camera import CameraParams


def test_ellipsoid_view_is_one_side_of_the_ellipsoid():
    rng = np.random.default_rng(3)
    axes = np.array([0.12, 0.08, 0.06])
    pts = ellipsoid_view(rng, 300, axes, noise=0.0)
    assert pts.shape == (300, 3)
    r = np.linalg.norm(pts, axis=1)  # centred ellipsoid: radii between the semi-axes
    assert r.min() >= axes.min() - 1e-12 and r.max() <= axes.max() + 1e-12
    # one side only: the centroid is far off the centre (a full sampling averages to ~0)
    assert np.linalg.norm(pts.mean(axis=0)) > 0.02
    shifted = ellipsoid_view(np.random.default_rng(3), 300, axes, noise=0.0, max_offset=0.5)
    offset = shifted - pts
    np.testing.assert_allclose(offset, np.broadcast_to(offset[0], offset.shape), atol=1e-12)
    assert np.all(np.abs(offset[0]) <= 0.5)


def test_fibonacci_sphere_is_unit_and_spread():
    d = fibonacci_sphere(500)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.linalg.norm(d.mean(axis=0)) < 0.01


def test_integer_validator_names_the_bad_value():
    assert integer_at_least(np.int64(3), "n", 1) == 3 and integer_at_least(4.0, "n", 1) == 4
    for bad in (0, 2.5, True, None, "3", float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"n must be an integer >= 1, got"):
            integer_at_least(bad, "n", 1)
    assert CameraParams(width=np.int32(64)).width == 64
    with pytest.raises(ValueError, match=r"CameraParams.max_voxel_iterations .* got -1"):
        CameraParams(max_voxel_iterations=-1)
