"""Tests for gpatlas.geometry and the shared validators."""

import itertools
import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from gpatlas._validate import integer_at_least
from gpatlas.geometry import OrientedBox, distance_to_polyline, ellipsoid_view, fibonacci_sphere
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


# --------------------------------------------------------------------------- OrientedBox


def test_contains_matches_trimesh_box_mesh():
    rng = np.random.default_rng(0)
    rot = Rotation.random(random_state=1).as_matrix()
    box = OrientedBox([0.1, -0.2, 0.3], [0.04, 0.1, 0.02], rot)
    pts = box.center + rng.uniform(-0.05, 0.05, (3000, 3))
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rot, box.center
    for inflate in (1.0, 1.3):
        mesh = trimesh.creation.box(extents=box.size * inflate, transform=transform)
        got = box.contains(pts, inflate)
        assert 100 < got.sum() < len(pts)
        np.testing.assert_array_equal(got, mesh.contains(pts))


def test_inflate_scales_about_center_along_each_axis():
    rot = Rotation.from_euler("zyx", [30, 10, -40], degrees=True).as_matrix()
    box = OrientedBox([1.0, 2.0, 3.0], [0.2, 0.4, 0.6], rot)
    # 1.05 × half-size along each box axis: outside the box, inside it inflated by 1.1
    pts = box.center + (1.05 * 0.5 * box.size)[:, None] * rot.T
    assert not box.contains(pts).any()
    assert box.contains(pts, inflate=1.1).all()


def test_box_dict_round_trip_and_default_rotation():
    box = OrientedBox([0, 1, 2], [1, 2, 3], Rotation.random(random_state=3).as_matrix())
    assert OrientedBox.from_dict(json.loads(json.dumps(box.to_dict()))) == box
    plain = OrientedBox.from_dict({"center": [0, 0, 0], "size": [1, 1, 1]})
    np.testing.assert_array_equal(plain.rotation, np.eye(3))
    assert hash(plain) == hash(OrientedBox([0, 0, 0], [1, 1, 1]))


@pytest.mark.parametrize(("n", "limit"), [(20000, 11985), (100000, 11985), (20000, 3000)])
def test_voxel_downsample_to_lands_just_below_the_cap(n, limit):
    """The old growth loop overshot (20k points -> 9,735, 100k -> 8,394 for a cap of 11,985);
    the bisection lands within 5 % below the cap (it aims at 1 %)."""
    from scipy.spatial import cKDTree

    from gpatlas.geometry import voxel_downsample, voxel_downsample_to

    rng = np.random.default_rng(n + limit)
    d = rng.normal(size=(n, 3))
    pts = 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True) * np.array([1.0, 0.7, 1.4])
    out, voxel = voxel_downsample_to(pts, limit)
    assert 0.95 * limit <= len(out) <= limit
    np.testing.assert_array_equal(out, voxel_downsample(pts, voxel))
    # every output point is the centroid of input points of one voxel
    assert cKDTree(pts).query(out)[0].max() <= voxel * np.sqrt(3)


def test_voxel_downsample_to_small_inputs_and_bad_limits():
    from gpatlas.geometry import voxel_downsample_to

    pts = np.random.default_rng(1).uniform(size=(50, 3))
    out, voxel = voxel_downsample_to(pts, 50)
    assert voxel == 0.0 and np.array_equal(out, pts)
    assert len(voxel_downsample_to(np.zeros((10, 3)), 3)[0]) == 1  # all in one place
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="limit"):
            voxel_downsample_to(pts, bad)


def _distance_to_polyline_reference(points, vertices, samples=20001):
    """Brute force: the nearest of many points on each segment."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    dense = np.vstack([a + t * (b - a) for a, b in itertools.pairwise(vertices)]
                      or [vertices])
    return np.array([np.min(np.linalg.norm(dense - p, axis=1)) for p in points])


@pytest.mark.parametrize("seed", range(4))
def test_distance_to_polyline_matches_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    vertices = rng.uniform(-0.1, 0.1, (int(rng.integers(1, 6)), 3))
    if len(vertices) > 2:
        vertices[2] = vertices[1]  # a zero-length segment
    points = rng.uniform(-0.2, 0.2, (30, 3))
    np.testing.assert_allclose(distance_to_polyline(points, vertices),
                               _distance_to_polyline_reference(points, vertices), atol=2e-5)


def test_distance_to_polyline_at_the_ends_and_beside_a_segment():
    line = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    points = np.array([[0.5, 0.3, 0.0], [-0.4, 0.0, 0.3], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(distance_to_polyline(points, line), [0.3, 0.5, 0.0])
