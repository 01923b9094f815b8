"""Measured normals in the shape model (issue #15, part 2): ShapeModel.add_normals and the
camera normals of fit."""

from __future__ import annotations

import numpy as np
import pytest

from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.shape import SOURCES, GPParams, ShapeModel

CENTRE = np.array([0.31, -0.12, 0.47])
RADIUS = 0.05
NORMAL = SOURCES.index("normal")


def cap(n=300, max_polar_deg=60.0):
    """Points of the sphere's upper cap (the side a camera above it sees)."""
    d = fibonacci_sphere(4 * n)
    d = d[d[:, 2] >= np.cos(np.radians(max_polar_deg))]
    return CENTRE + RADIUS * d


def direction(model, point) -> np.ndarray:
    n, _ = model.normal(np.atleast_2d(point))
    return n[0]


def angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def test_a_normal_turns_the_predicted_surface_towards_it():
    model = ShapeModel(GPParams(normal_noise=0.03)).fit(cap())
    p = CENTRE + RADIUS * np.array([0.0, 1.0, 0.0])  # on the unseen equator
    before = direction(model, p)
    tilted = before + 0.6 * np.cross(before, [1.0, 0.0, 0.0])
    tilted /= np.linalg.norm(tilted)
    assert model.add_normals(p[None], tilted[None]) == 1
    after = direction(model, p)
    assert angle_deg(after, tilted) < 0.5 * angle_deg(before, tilted)
    counts = model.counts_()
    assert counts["normal"] == 3  # three derivative rows per normal


def test_a_normal_agreeing_with_the_model_keeps_its_gradient():
    """The magnitude is the model's own: a normal along the predicted one changes little."""
    model = ShapeModel().fit(cap())
    p = CENTRE + RADIUS * np.array([0.0, 0.0, 1.0])
    n0, g0 = model.normal(p[None])
    model.add_normals(p[None], n0)
    n1, g1 = model.normal(p[None])
    assert angle_deg(n0[0], n1[0]) < 1.0
    assert g1[0] == pytest.approx(g0[0], rel=0.05)


def test_normals_survive_renormalise_in_metres():
    model = ShapeModel(GPParams(R=6.0)).fit(cap())
    p = CENTRE + RADIUS * np.array([0.0, np.sin(0.9), np.cos(0.9)])
    n = np.array([0.0, np.sin(0.5), np.cos(0.5)])
    model.add_normals(p[None], n[None])
    model.add_surface(CENTRE + RADIUS * fibonacci_sphere(40)[:20], "touch")
    before = direction(model, p)
    model.renormalise()
    assert model.counts_()["normal"] == 3
    assert angle_deg(direction(model, p), before) < 3.0
    rows = model.sources_ == NORMAL
    np.testing.assert_allclose(model.frame_.to_metres(model.gp_.X_[rows]), np.repeat(p[None], 3, 0))


def test_camera_normals_are_added_at_fit_and_estimation_ignores_them():
    pts = cap()
    normals = (pts - CENTRE) / RADIUS
    model = ShapeModel(GPParams(camera_normals=25, hyper_every=1)).fit(pts, normals=normals)
    assert model.counts_()["normal"] == 3 * 25
    assert model.hyperparameters_["estimates"] == 1  # at fit, from the points alone
    model.add_surface(CENTRE + RADIUS * np.array([[0.0, 0.0, -1.0]]), "touch")
    assert model.hyperparameters_["estimates"] == 2
    assert model.counts_()["normal"] == 3 * 25  # the refit keeps them
    plain = ShapeModel(GPParams(camera_normals=0)).fit(pts, normals=normals)
    assert plain.counts_()["normal"] == 0


def test_bad_normals_are_refused():
    model = ShapeModel().fit(cap())
    p = cap()[:2]
    with pytest.raises(ValueError, match="shape of points"):
        model.add_normals(p, np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"normals\[1\].*no direction"):
        model.add_normals(p, [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"NaN|finite"):
        model.add_normals(p, [[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0]])
    with pytest.raises(ValueError, match="shape of points"):
        ShapeModel().fit(p.repeat(3, axis=0), normals=np.ones((2, 3)))
    assert model.add_normals(np.zeros((0, 3)), np.zeros((0, 3))) == 0
