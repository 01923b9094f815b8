"""Tests for gpatlas.gp.surface: marching-cubes extraction of the GP zero level set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from gpatlas._validate import NumericalWarning
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.kernels import SquaredExponential
from gpatlas.gp.regression import ExactGP
from gpatlas.gp.shape import Frame, ShapeModel
from gpatlas.gp.surface import SurfaceParams, extract_surface, grid_values, zero_level_points

SCANNED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "scanned"
CENTRE = np.array([-0.21, 0.08, 0.33])
RADIUS = 0.05


@pytest.fixture(scope="module")
def sphere_model():
    return ShapeModel().fit(CENTRE + RADIUS * fibonacci_sphere(400), "camera")


@pytest.fixture(scope="module")
def sphere_mesh(sphere_model):
    return extract_surface(sphere_model, SurfaceParams(resolution=48))


def test_sphere_surface_within_a_millimetre(sphere_mesh):
    mesh = sphere_mesh
    assert len(mesh.faces) > 1000
    err = np.abs(np.linalg.norm(mesh.vertices - CENTRE, axis=1) - RADIUS)
    assert err.max() < 1e-3
    # closed surface around the whole sphere: vertices in every direction
    dirs = (mesh.vertices - CENTRE) / RADIUS
    assert dirs.min(axis=0) == pytest.approx(-1, abs=0.05)
    assert dirs.max(axis=0) == pytest.approx(1, abs=0.05)
    assert mesh.area == pytest.approx(4 * np.pi * RADIUS**2, rel=0.03)


def test_faces_point_outwards(sphere_mesh):
    radial = sphere_mesh.triangles_center - CENTRE
    dots = np.einsum("ij,ij->i", sphere_mesh.face_normals, radial / RADIUS)
    assert np.mean(dots > 0.9) > 0.99


def test_winding_is_fixed_when_marching_cubes_faces_inwards(sphere_model, monkeypatch):
    """scikit-image already orients faces outwards here; force the other winding."""
    import gpatlas.gp.surface as surface

    real = surface.marching_cubes

    def flipped(*args, **kwargs):
        verts, faces, normals, values = real(*args, **kwargs)
        return verts, faces[:, ::-1].copy(), normals, values

    monkeypatch.setattr(surface, "marching_cubes", flipped)
    mesh = extract_surface(sphere_model, SurfaceParams(resolution=16))
    radial = (mesh.triangles_center - CENTRE) / RADIUS
    assert np.mean(np.einsum("ij,ij->i", mesh.face_normals, radial) > 0.8) > 0.95


def test_vertex_variance_is_the_gp_variance(sphere_model, sphere_mesh):
    var = sphere_mesh.vertex_attributes["variance"]
    assert var.shape == (len(sphere_mesh.vertices),)
    np.testing.assert_allclose(var, sphere_model.variance(sphere_mesh.vertices), rtol=1e-9,
                               atol=1e-12)
    assert np.all(var > 0)


def test_grid_values_are_the_model_mean(sphere_model):
    params = SurfaceParams(resolution=12, margin=0.1)
    values, axes = grid_values(sphere_model, params)
    assert values.shape == (12, 12, 12)
    assert len(axes) == 3 and all(a.shape == (12,) for a in axes)
    u = sphere_model.frame_.to_normalised(sphere_model.surface_points_)
    span = u.max(axis=0) - u.min(axis=0)
    for i in range(3):  # the data box enlarged by the margin on every side
        assert axes[i][0] == pytest.approx(u[:, i].min() - 0.1 * span.max())
        assert axes[i][-1] == pytest.approx(u[:, i].max() + 0.1 * span.max())
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(values.reshape(-1),
                               sphere_model.value(sphere_model.frame_.to_metres(grid)),
                               rtol=1e-10, atol=1e-12)
    _, axes = grid_values(sphere_model, SurfaceParams(resolution=8, margin=5.0,
                                                      max_half_width=1.5))
    assert axes[0][0] == pytest.approx(-1.5) and axes[0][-1] == pytest.approx(1.5)


def test_zero_level_points(sphere_model):
    params = SurfaceParams(resolution=40)
    pts = zero_level_points(sphere_model, params, tol=0.02)
    assert len(pts) > 50
    assert np.abs(sphere_model.value(pts)).max() <= 0.02 + 1e-12
    err = np.abs(np.linalg.norm(pts - CENTRE, axis=1) - RADIUS)
    assert err.max() < 0.1 * RADIUS
    assert len(zero_level_points(sphere_model, params, tol=0.002)) < len(pts)
    with pytest.raises(ValueError, match="tol"):
        zero_level_points(sphere_model, params, tol=0.0)


class _PositiveModel:
    """Duck-typed stand-in for a ShapeModel whose mean is > 0 everywhere on the grid."""

    def __init__(self):
        X = fibonacci_sphere(30) * 0.5
        self.frame_ = Frame(np.zeros(3), 1.0)
        self.surface_points_ = X
        self.gp_ = ExactGP(SquaredExponential(length_scale=2.0)).fit(X, np.ones(30), 1e-2)

    def value(self, points):
        return self.gp_.predict(points, return_variance=False)


def test_no_zero_crossing_gives_empty_mesh_with_warning():
    model = _PositiveModel()
    params = SurfaceParams(resolution=10)
    assert grid_values(model, params)[0].min() > 0
    with pytest.warns(NumericalWarning, match="does not cross 0"):
        mesh = extract_surface(model, params)
    assert len(mesh.faces) == 0 and len(mesh.vertices) == 0


@pytest.mark.parametrize("kwargs", [{"resolution": 7}, {"resolution": 513},
                                    {"resolution": 10.5}, {"margin": -0.1},
                                    {"max_half_width": 0.0}])
def test_surface_params_validation(kwargs):
    with pytest.raises(ValueError, match="SurfaceParams"):
        SurfaceParams(**kwargs)


@pytest.mark.skipif(not SCANNED.is_dir(), reason="scanned meshes not available")
def test_real_scanned_mesh_reconstruction():
    path = SCANNED / "citrus_juicer.stl"
    if not path.is_file():
        pytest.skip(f"{path} not available")
    true_mesh = trimesh.load(path, force="mesh")
    true_mesh.apply_scale(1e-3)  # millimetres → metres
    data, _ = trimesh.sample.sample_surface(true_mesh, 600, seed=3)
    dense, _ = trimesh.sample.sample_surface(true_mesh, 200_000, seed=4)
    model = ShapeModel().fit(data, "camera")
    rec = extract_surface(model, SurfaceParams(resolution=48))
    assert len(rec.faces) > 500
    near = cKDTree(data).query(rec.vertices)[0] < 0.01
    assert near.mean() > 0.5
    d = cKDTree(dense).query(rec.vertices[near])[0]
    assert np.median(d) < 3e-3
    assert np.abs(model.value(data)).max() < 0.05


def test_thin_plate_mean_matches_the_kernel_sum():
    from gpatlas.gp.kernels import ThinPlate
    from gpatlas.gp.thin_plate import mean_function, thin_plate_mean, thin_plate_mean_reference

    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, size=(300, 3))
    alpha = rng.normal(size=300)
    Xq = np.vstack([rng.uniform(-1.5, 1.5, size=(700, 3)), X[:5]])  # and at training points
    fast = thin_plate_mean(X, alpha, 3.5, Xq)
    slow = thin_plate_mean_reference(X, alpha, 3.5, Xq)
    np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-10 * np.abs(slow).max())
    assert thin_plate_mean(X, alpha, 3.5, np.zeros((0, 3))).shape == (0,)
    for kernel in (ThinPlate(R=3.5), SquaredExponential(length_scale=0.4)):
        gp = ExactGP(kernel).fit(X, np.sin(X[:, 0]), 0.01).set_amplitude(3.0)
        np.testing.assert_allclose(mean_function(gp)(Xq), gp.predict(Xq, False),
                                   rtol=1e-9, atol=1e-11)


def _shell_model():
    """A 5 mm thin wall: points on two concentric spheres (the level set has two sheets
    closer than the coarse pass's cells)."""
    outer = CENTRE + RADIUS * fibonacci_sphere(500)
    inner = CENTRE + (RADIUS - 0.005) * fibonacci_sphere(400)
    return ShapeModel().fit(np.vstack([outer, inner]), "camera")


@pytest.mark.parametrize("case", ["sphere", "shell"])
def test_narrow_band_gives_the_full_grid_mesh(case, sphere_model):
    from gpatlas.gp.surface import band_values, mean_level_set

    model = sphere_model if case == "sphere" else _shell_model()
    params = SurfaceParams(resolution=48)
    full_v, full_f = mean_level_set(model, params)
    band_v, band_f = mean_level_set(model, params, band=True)
    np.testing.assert_array_equal(band_f, full_f)
    # The fast mean's rounding (~1e-12) moves a vertex where f is nearly flat along an edge
    # by up to ~1e-7 normalised units (~10 nm here).
    np.testing.assert_allclose(band_v, full_v, atol=1e-6)
    values, _, exact = band_values(model, params)
    assert exact.mean() < 0.6  # the band skipped most of the grid
    full, _ = grid_values(model, params)
    # the fast mean's moments round differently: ~1e-11 where f is near 0
    np.testing.assert_allclose(values[exact], full[exact], rtol=1e-9, atol=1e-10)
    assert np.all(np.sign(values[~exact]) == np.sign(full[~exact]))
    if case == "shell":  # both sheets were found
        r = np.linalg.norm(model.frame_.to_metres(band_v) - CENTRE, axis=1)
        assert r.min() < RADIUS - 0.004 and r.max() > RADIUS - 0.001


def test_vertex_variance_on_a_subsample(sphere_model):
    from gpatlas.gp.surface import vertex_variance

    params = SurfaceParams(resolution=32)
    full = extract_surface(sphere_model, params)
    some = extract_surface(sphere_model, params, variance=50)
    none = extract_surface(sphere_model, params, variance=False)
    np.testing.assert_array_equal(some.vertices, full.vertices)
    np.testing.assert_array_equal(none.faces, full.faces)
    assert "variance" not in none.vertex_attributes
    exact, sampled = full.vertex_attributes["variance"], some.vertex_attributes["variance"]
    # the variance is the prior's minus a product of like size: rounding is relative to it
    hit = np.isclose(sampled, exact, rtol=0, atol=1e-9 * sphere_model.prior_variance_)
    assert 50 <= hit.sum() < len(exact)  # exact at the 50 picked vertices, not everywhere
    u = sphere_model.frame_.to_normalised(full.vertices)
    assert len(np.unique(vertex_variance(sphere_model, u, 50))) <= 50
    # a neighbour's variance: of the same size (50 picks are sparser than the 400 training
    # points, so not equal; measured within a factor 2.5, typically 16 % off)
    ratio = sampled / exact
    assert np.all((ratio > 0.4) & (ratio < 2.5)) and np.median(np.abs(np.log(ratio))) < 0.3
    for bad in (0, -3, 2.5, "all"):
        with pytest.raises(ValueError, match="variance must be"):
            extract_surface(sphere_model, params, variance=bad)
