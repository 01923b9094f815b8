"""Tests for gpatlas.eval.metrics, each metric against a brute-force reference twin."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gpatlas.eval.metrics import (
    PAPER_LEVEL,
    PAPER_PITCH,
    SurfaceMetrics,
    ci95_coverage,
    ci_coverage,
    distances,
    ground_truth_points,
    paper_reconstruction,
    paper_reconstruction_reference,
    paper_rmse,
    reconstruction_points,
    sample_surface,
    spatial_order,
    surface_metrics,
    view_distance_to_mesh,
    warn_if_view_off_mesh,
    z_rms,
)
from gpatlas.geometry import fibonacci_sphere

SYMMETRIC = ("mean_nn_m", "rmse_m", "chamfer_m", "chamfer_l2_m2", "hausdorff_m",
             "fscore_1mm", "fscore_5mm")


def brute_metrics(rec: np.ndarray, gt: np.ndarray, taus=(0.001, 0.005)) -> dict[str, float]:
    """Slow reference twin: full pairwise distance matrix and explicit formulas."""
    dmat = np.sqrt(((rec[:, None, :] - gt[None, :, :]) ** 2).sum(axis=2))
    d_ab = np.array([min(row) for row in dmat])
    d_ba = np.array([min(col) for col in dmat.T])
    out = {
        "mean_nn_m": 0.5 * (d_ab.mean() + d_ba.mean()),
        "rmse_m": math.sqrt(0.5 * ((d_ab**2).mean() + (d_ba**2).mean())),
        "chamfer_m": d_ab.mean() + d_ba.mean(),
        "chamfer_l2_m2": (d_ab**2).mean() + (d_ba**2).mean(),
        "hausdorff_m": max(d_ab.max(), d_ba.max()),
        "within_tolerance": sum(d <= 0.003 for d in d_ba) / len(d_ba),
    }
    for tau, name in zip(taus, ("1mm", "5mm"), strict=True):
        p = sum(d < tau for d in d_ab) / len(d_ab)
        r = sum(d < tau for d in d_ba) / len(d_ba)
        out[f"precision_{name}"], out[f"recall_{name}"] = p, r
        out[f"fscore_{name}"] = 2 * p * r / (p + r) if p + r else 0.0
    return out


def random_cloud(rng, n, scale=0.01):
    return rng.uniform(-scale, scale, size=(n, 3))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_metrics_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    rec, gt = random_cloud(rng, 40), random_cloud(rng, 55)
    got = surface_metrics(rec, gt).to_dict()
    for key, want in brute_metrics(rec, gt).items():
        assert got[key] == pytest.approx(want, rel=1e-12, abs=1e-15), key
    assert (got["n_reconstruction"], got["n_ground_truth"]) == (40, 55)


def test_distances_match_brute_force():
    rng = np.random.default_rng(3)
    a, b = random_cloud(rng, 30), random_cloud(rng, 20)
    d_ab, d_ba = distances(a, b)
    dmat = np.linalg.norm(a[:, None] - b[None], axis=2)
    np.testing.assert_allclose(d_ab, dmat.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(d_ba, dmat.min(axis=0), rtol=1e-12)


def test_set_against_itself_is_zero():
    pts = random_cloud(np.random.default_rng(4), 200)
    m = surface_metrics(pts, pts)
    assert m.mean_nn_m == m.rmse_m == m.chamfer_m == m.chamfer_l2_m2 == m.hausdorff_m == 0
    assert m.fscore_1mm == m.fscore_5mm == 1.0


def test_concentric_spheres_give_offset():
    r, delta = 0.03, 0.002
    gt = r * fibonacci_sphere(20000)
    rec = (r + delta) * fibonacci_sphere(15000)
    m = surface_metrics(rec, gt)
    assert delta <= m.mean_nn_m < 1.03 * delta
    assert delta <= m.rmse_m < 1.03 * delta
    assert delta <= m.hausdorff_m < 1.06 * delta
    assert m.chamfer_m == pytest.approx(2 * m.mean_nn_m)
    assert m.fscore_1mm == 0.0
    assert m.fscore_5mm == 1.0


def test_concentric_spheres_through_mesh_sampling():
    r, delta = 0.03, 0.002
    rng = np.random.default_rng(5)
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r + delta)
    rec = reconstruction_points(sphere, 20000, rng)
    gt = ground_truth_points(r * fibonacci_sphere(20000))
    m = surface_metrics(rec, gt)
    # faceting (< 0.03 mm here) and random sampling holes loosen the analytic value slightly
    assert m.mean_nn_m == pytest.approx(delta, rel=0.06)
    assert m.fscore_1mm == 0.0 and m.fscore_5mm == 1.0


def test_subset_reconstruction_has_full_precision_partial_recall():
    rng = np.random.default_rng(6)
    gt = rng.uniform(-0.1, 0.1, size=(1000, 3))
    m = surface_metrics(gt[:300], gt)
    assert m.precision_1mm == m.precision_5mm == 1.0
    assert m.recall_1mm < 1.0 and m.recall_5mm < 1.0
    assert m.fscore_1mm == pytest.approx(2 * m.recall_1mm / (1 + m.recall_1mm))


@settings(max_examples=40, deadline=None)
@given(
    a=arrays(float, st.tuples(st.integers(1, 12), st.just(3)), elements=st.floats(-0.01, 0.01)),
    b=arrays(float, st.tuples(st.integers(1, 12), st.just(3)), elements=st.floats(-0.01, 0.01)),
)
def test_swapping_arguments_keeps_symmetric_metrics(a, b):
    ab, ba = surface_metrics(a, b), surface_metrics(b, a)
    for key in SYMMETRIC:
        assert getattr(ab, key) == pytest.approx(getattr(ba, key), rel=1e-12, abs=1e-18), key
    assert (ab.precision_1mm, ab.recall_1mm) == (ba.recall_1mm, ba.precision_1mm)


def test_extra_thresholds_and_to_dict():
    rng = np.random.default_rng(7)
    rec, gt = random_cloud(rng, 50), random_cloud(rng, 60)
    m = surface_metrics(rec, gt, thresholds=(0.001, 0.002))
    d = m.to_dict()
    want = brute_metrics(rec, gt, taus=(0.002, 0.005))
    assert d["fscore_2mm"] == pytest.approx(want["fscore_1mm"])
    assert d["fscore_1mm"] == m.fscore_1mm and "fscores" not in d
    assert {"mean_nn_m", "rmse_m", "chamfer_m", "fscore_1mm", "fscore_5mm"} <= set(d)
    assert isinstance(m, SurfaceMetrics)
    with pytest.raises(AttributeError):
        m.rmse_m = 0.0  # frozen


def test_empty_reconstruction_warns_and_scores_zero():
    gt = random_cloud(np.random.default_rng(8), 20)
    with pytest.warns(UserWarning, match="empty reconstruction"):
        m = surface_metrics(np.zeros((0, 3)), gt)
    assert math.isinf(m.mean_nn_m) and math.isinf(m.hausdorff_m) and math.isinf(m.rmse_m)
    assert m.fscore_1mm == m.fscore_5mm == m.recall_5mm == 0.0
    assert m.n_reconstruction == 0


def test_bad_inputs_raise():
    gt = random_cloud(np.random.default_rng(9), 10)
    bad = gt.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        surface_metrics(bad, gt)
    with pytest.raises(ValueError, match="NaN"):
        surface_metrics(gt, bad)
    with pytest.raises(ValueError, match="shape"):
        surface_metrics(gt[:, :2], gt)
    with pytest.raises(ValueError, match="at least"):
        surface_metrics(gt, np.zeros((0, 3)))
    with pytest.raises(ValueError, match="thresholds"):
        surface_metrics(gt, gt, thresholds=(0.001, -1.0))


def brute_coverage(mean, std, z):
    return sum(m - z * s <= 0 <= m + z * s for m, s in zip(mean, std, strict=True)) / len(mean)


def test_ci95_coverage_on_calibrated_gaussian():
    rng = np.random.default_rng(10)
    std = rng.uniform(0.01, 0.5, 20000)
    mean = rng.normal(0.0, std)
    cov = ci95_coverage(mean, std)
    assert cov == pytest.approx(0.95, abs=0.01)
    assert cov == pytest.approx(brute_coverage(mean, std, 1.959963984540054))
    assert ci_coverage(mean, std, 1.0) == pytest.approx(0.6827, abs=0.01)
    # overconfident model (sigma reported 4x too small) covers far less
    assert ci95_coverage(mean, std / 4) < 0.5


def brute_z_rms(mean, std):
    return (sum((m / s) ** 2 for m, s in zip(mean, std, strict=True)) / len(mean)) ** 0.5


def test_z_rms_is_one_when_calibrated_and_tracks_the_scale_of_sigma():
    rng = np.random.default_rng(11)
    std = rng.uniform(0.01, 0.5, 20000)
    mean = rng.normal(0.0, std)
    assert z_rms(mean, std) == pytest.approx(1.0, abs=0.02)
    assert z_rms(mean, std) == pytest.approx(brute_z_rms(mean, std), rel=1e-12)
    # sigma 4x too wide: coverage saturates at 1, z_rms reads 1/4
    assert ci95_coverage(mean, 4 * std) == 1.0
    assert z_rms(mean, 4 * std) == pytest.approx(0.25, abs=0.01)
    assert z_rms(mean, std / 4) == pytest.approx(4.0, abs=0.1)
    # sigma = 0 (a variance rounded to 0) is left out; nothing left -> nan
    assert z_rms(np.array([0.5, 3.0]), np.array([1.0, 0.0])) == pytest.approx(0.5)
    assert np.isnan(z_rms(np.zeros(2), np.zeros(2)))
    with pytest.raises(ValueError, match=">= 0"):
        z_rms(np.zeros(2), np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match="equal length"):
        z_rms(np.zeros(3), np.ones(2))


def test_ci_coverage_bad_inputs():
    with pytest.raises(ValueError, match="equal length"):
        ci95_coverage(np.zeros(3), np.ones(4))
    with pytest.raises(ValueError, match="equal length"):
        ci95_coverage(np.zeros(0), np.ones(0))
    with pytest.raises(ValueError, match="NaN"):
        ci95_coverage(np.array([0.0, np.nan]), np.ones(2))
    with pytest.raises(ValueError, match=">= 0"):
        ci95_coverage(np.zeros(2), np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match="z must"):
        ci_coverage(np.zeros(2), np.ones(2), 0.0)


def test_sample_surface_uniform_and_seeded():
    cube = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    pts = sample_surface(cube, 12000, np.random.default_rng(11))
    assert pts.shape == (12000, 3)
    assert np.allclose(np.abs(pts).max(axis=1), 0.01)  # every point lies on a face
    axis = np.argmax(np.abs(pts), axis=1)
    face = 2 * axis + (pts[np.arange(len(pts)), axis] > 0)
    share = np.bincount(face, minlength=6) / len(pts)
    np.testing.assert_allclose(share, 1 / 6, atol=0.015)  # area-weighted: equal faces
    again = sample_surface(cube, 12000, np.random.default_rng(11))
    np.testing.assert_array_equal(pts, again)


def test_ground_truth_points_mesh_and_cloud():
    cloud = random_cloud(np.random.default_rng(12), 30)
    assert np.array_equal(ground_truth_points(cloud), cloud)
    assert np.array_equal(ground_truth_points(trimesh.PointCloud(cloud)), cloud)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    pts = ground_truth_points(sphere, n=500, rng=np.random.default_rng(13))
    assert pts.shape == (500, 3)
    assert np.all(np.abs(sphere.nearest.signed_distance(pts)) < 1e-9)
    with pytest.raises(ValueError, match="rng"):
        ground_truth_points(sphere)
    with pytest.raises(ValueError, match="at least"):
        ground_truth_points(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="positive integer"):
        ground_truth_points(sphere, n=0, rng=np.random.default_rng(0))


def test_reconstruction_points_empty_mesh():
    empty = trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=int))
    assert reconstruction_points(empty, 100, np.random.default_rng(0)).shape == (0, 3)
    with pytest.raises(ValueError, match="Trimesh"):
        reconstruction_points(np.zeros((4, 3)), 100, np.random.default_rng(0))


# --------------------------------------------------------------------------- the paper's metric
def _spheres(*centres_radii):
    def value(p):
        p = np.atleast_2d(p)
        return np.min([np.linalg.norm(p - c, axis=1) - r for c, r in centres_radii], axis=0)
    return value


# Centres off the lattice, so that no lattice point lies exactly on the band's edge (where
# the last bit of a coordinate would decide).
_ONE = _spheres((np.array([0.0513, -0.0217, 0.0131]), 0.5))
_TWO = _spheres((np.array([-0.5213, 0.0117, 0.0331]), 0.3),
                (np.array([0.5417, 0.0219, -0.0113]), 0.3))


@pytest.mark.parametrize("value", [_ONE, _TWO], ids=["one sphere", "two spheres"])
def test_paper_reconstruction_matches_its_slow_reference_twin(value):
    fast = paper_reconstruction(value)
    slow = paper_reconstruction_reference(value)
    assert len(fast) > 1000
    assert {tuple(np.round(p, 9)) for p in fast} == {tuple(np.round(p, 9)) for p in slow}
    assert len({tuple(np.round(p, 9)) for p in fast}) == len(fast)  # shared points kept once


def test_paper_reconstruction_is_the_band_of_one_connected_piece():
    pts = paper_reconstruction(_TWO)
    assert np.all(np.abs(_TWO(pts)) <= PAPER_LEVEL)
    # the flood fill starts at the first seed point in x-major order: the sphere at x < 0
    assert np.all(pts[:, 0] < 0)
    # on a lattice of pitch 0.02 the band |f| <= 0.01 of a sphere (|grad f| = 1) is dense
    left = pts - [-0.5213, 0.0117, 0.0331]
    area_per_point = 4 * np.pi * 0.3**2 / len(pts)
    assert 0.5 * PAPER_PITCH**2 < area_per_point < 2 * PAPER_PITCH**2
    assert np.all(np.abs(np.linalg.norm(left, axis=1) - 0.3) <= PAPER_LEVEL + 1e-12)


def test_paper_reconstruction_empty_without_a_seed_point():
    assert paper_reconstruction(lambda p: np.ones(len(np.atleast_2d(p)))).shape == (0, 3)


def test_paper_rmse_is_the_pooled_mean_of_both_directions():
    rng = np.random.default_rng(4)
    rec, gt = rng.normal(size=(7, 3)), rng.normal(size=(19, 3))
    # brute force: every pairwise distance, the nearest of each point summed over both sets
    d = np.array([[np.linalg.norm(r - g) for g in gt] for r in rec])
    expected = (d.min(axis=1).sum() + d.min(axis=0).sum()) / (len(rec) + len(gt))
    assert paper_rmse(rec, gt) == pytest.approx(expected, rel=1e-12)
    assert paper_rmse(np.zeros((0, 3)), gt) == np.inf
    # pooled, not the symmetric mean of the two directional means
    assert paper_rmse(rec, gt) != pytest.approx(0.5 * (d.min(axis=1).mean()
                                                       + d.min(axis=0).mean()), rel=1e-6)


def spatial_order_reference(points: np.ndarray) -> np.ndarray:
    """Slow twin of :func:`spatial_order`: each point's 10-bit grid cell per axis, its bits
    interleaved one by one (x lowest) into a Morton code, points sorted by it."""
    lo, span = points.min(axis=0), np.ptp(points, axis=0)
    codes = []
    for p in points:
        cell = [int((p[a] - lo[a]) * (1023 / span[a] if span[a] > 0 else 1023))
                for a in range(3)]
        codes.append(sum(((cell[a] >> b) & 1) << (3 * b + a)
                         for b in range(10) for a in range(3)))
    return np.array(sorted(range(len(points)), key=lambda i: codes[i]))


def test_spatial_order_matches_its_slow_reference_twin():
    rng = np.random.default_rng(4)
    points = rng.normal(size=(500, 3)) * [1.0, 0.01, 30.0]
    np.testing.assert_array_equal(spatial_order(points), spatial_order_reference(points))
    flat = points.copy()
    flat[:, 1] = 2.0  # a zero extent along one axis
    np.testing.assert_array_equal(spatial_order(flat), spatial_order_reference(flat))
    assert spatial_order(np.zeros((0, 3))).shape == (0,)


def test_spatial_order_keeps_consecutive_points_close():
    points = fibonacci_sphere(4000)
    steps = np.linalg.norm(np.diff(points[spatial_order(points)], axis=0), axis=1)
    random_steps = np.linalg.norm(np.diff(points, axis=0), axis=1)  # golden-angle order
    assert np.median(steps) < 0.2 * np.median(random_steps)


# ----------------------------------------------------------------------------- a given view


def test_a_views_distance_to_the_mesh_is_its_offset_from_the_surface():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    d = np.random.default_rng(0).normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for offset in (0.0, 0.004, 0.02):
        distance = view_distance_to_mesh((0.05 + offset) * d, sphere)
        # samples ~1.25 mm apart on this sphere add about half of that (0.6 mm) to the median
        assert offset <= distance + 1e-4 <= offset + 0.0008, (offset, distance)


def test_a_view_off_the_mesh_is_warned_about_and_a_registered_one_is_not():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    view = sphere.vertices[sphere.vertices[:, 2] > 0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_if_view_off_mesh(view + np.array([0.0, 0.0, 0.003]), sphere, "v") < 0.004
    with pytest.warns(UserWarning, match=r"v: the initial view lies a median \d+\.\d mm from "
                                         r"the object's surface .*frame and units"):
        warn_if_view_off_mesh(view + np.array([0.1, 0.0, 0.0]), sphere, "v")
