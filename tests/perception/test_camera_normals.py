"""Camera-cloud normals: the local plane, facing the camera."""

from __future__ import annotations

import numpy as np
import pytest

from gpatlas.geometry import fibonacci_sphere
from gpatlas.perception.normals import estimate_normals, estimate_normals_reference


def test_normals_of_a_plane_face_the_camera_on_either_side():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.1, 0.1, (200, 2)), np.zeros(200)])
    up = estimate_normals(pts, [0.0, 0.0, 0.5])
    down = estimate_normals(pts, [0.05, 0.0, -0.5])
    np.testing.assert_allclose(up, np.tile([0.0, 0.0, 1.0], (200, 1)), atol=1e-9)
    np.testing.assert_allclose(down, -up, atol=1e-9)


def test_normals_of_a_seen_sphere_are_radial_also_inside_a_bowl():
    d = fibonacci_sphere(2000)
    outer = d[d[:, 2] > 0.3] * 0.05  # a dome seen from above: normals point away from its centre
    inner = d[d[:, 2] < -0.3] * 0.05  # a bowl seen from above: normals point to the centre
    eye = np.array([0.0, 0.0, 0.4])
    n_outer = estimate_normals(outer, eye)
    n_inner = estimate_normals(inner, eye)
    assert np.min(np.einsum("ij,ij->i", n_outer, outer / 0.05)) > 0.99
    assert np.min(np.einsum("ij,ij->i", n_inner, -inner / 0.05)) > 0.99


def test_fast_and_reference_agree_on_a_noisy_cloud():
    rng = np.random.default_rng(3)
    d = fibonacci_sphere(600)
    pts = (d[d[:, 0] > 0] * 0.04) + rng.normal(0, 2e-4, (int(np.sum(d[:, 0] > 0)), 3))
    eye = [0.3, 0.05, 0.02]
    np.testing.assert_allclose(estimate_normals(pts, eye, 10),
                               estimate_normals_reference(pts, eye, 10), atol=1e-8)


def test_bad_input_is_named():
    pts = np.zeros((5, 3)) + np.arange(5)[:, None] * [1.0, 0.5, 0.0]
    with pytest.raises(ValueError, match="viewpoint"):
        estimate_normals(pts, [[0, 0, 1], [0, 0, 2]])
    with pytest.raises(ValueError, match="neighbours"):
        estimate_normals(pts, [0, 0, 1], neighbours=2)
    with pytest.raises(ValueError, match="points"):
        estimate_normals(pts[:2], [0, 0, 1])
    with pytest.raises(ValueError, match=r"NaN|finite"):
        estimate_normals(np.vstack([pts, [np.nan, 0, 0]]), [0, 0, 1])
