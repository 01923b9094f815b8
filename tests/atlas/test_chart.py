"""Tests for gpatlas.atlas.chart: tangent bases, the radius rule, Newton projection, charts."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from gpatlas.atlas.chart import (
    CONVERGED,
    DEGENERATE,
    LEFT_DOMAIN,
    MAX_ITERATIONS,
    STALLED,
    Chart,
    chart_radius,
    make_chart,
    project_to_surface,
    tangent_basis,
    value_and_gradient,
)
from gpatlas.atlas.params import AtlasParams, Projection, RadiusRule
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.shape import GPParams, ShapeModel

CENTRE_M = np.array([0.3, -0.1, 0.2])
RADIUS_M = 0.1


@pytest.fixture(scope="module")
def sphere():
    """Shape model of a sphere (radius 0.1 m): its normalised frame is ~ the unit sphere."""
    return ShapeModel(GPParams.paper()).fit(fibonacci_sphere(400) * RADIUS_M + CENTRE_M)


# --------------------------------------------------------------------------- tangent basis
def test_tangent_basis_orthonormal_for_random_and_axis_normals():
    rng = np.random.default_rng(0)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    near_axes = axes + 1e-12 * rng.normal(size=(6, 3))
    normals = np.vstack([rng.normal(size=(500, 3)), axes, near_axes,
                         [[1, 1, 0], [0, 1, 1], [1, 1, 1], [-1, 1e-9, 0]]])
    t1, t2 = tangent_basis(normals)
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    for a, b, expected in [(t1, t1, 1), (t2, t2, 1), (t1, t2, 0), (t1, n, 0), (t2, n, 0)]:
        np.testing.assert_allclose(np.einsum("ij,ij->i", a, b), expected, atol=1e-12)
    np.testing.assert_allclose(np.cross(t1, t2), n, atol=1e-12)  # right-handed (t1, t2, n)
    assert np.all(np.isfinite(t1)) and np.all(np.isfinite(t2))


def test_tangent_basis_single_normal_and_errors():
    t1, t2 = tangent_basis([1.0, 0.0, 0.0])
    assert t1.shape == t2.shape == (1, 3)
    assert abs(t1[0] @ [1, 0, 0]) < 1e-15 and abs(t2[0] @ [1, 0, 0]) < 1e-15
    with pytest.raises(ValueError, match="zero vector"):
        tangent_basis([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="shape"):
        tangent_basis(np.ones((2, 2)))


# --------------------------------------------------------------------------- radius rule
def _radius_reference(v: float, p: RadiusRule) -> float:
    """Scalar twin of the code's rule, written as the original if/else chain."""
    if v > p.high_variance_threshold:
        return p.min
    if v < 0:
        return p.max
    return min(max(p.intercept - p.slope * v, p.min), p.max)


def test_chart_radius_paper_values_and_clamps():
    p = AtlasParams.paper().radius
    v = np.array([-0.1, 0.0, 0.1, 0.3, 0.5, 0.5001, 2.0])
    expected = [0.3, 0.2, 0.17, 0.11, 0.05, 0.01, 0.01]
    np.testing.assert_allclose(chart_radius(v, p), expected, atol=1e-12)
    assert isinstance(chart_radius(0.1, p), float)
    assert chart_radius(0.1, p) == pytest.approx(0.17)


def test_chart_radius_matches_scalar_reference_for_other_parameters():
    p = RadiusRule(intercept=0.5, slope=2.0, min=0.02, max=0.25, high_variance_threshold=0.3)
    v = np.linspace(-0.5, 1.0, 301)
    np.testing.assert_allclose(chart_radius(v, p), [_radius_reference(x, p) for x in v])
    assert chart_radius(0.0, p) == 0.25  # linear value 0.5 clipped to radius_max
    with pytest.raises(ValueError, match="NaN"):
        chart_radius([np.nan], p)


# --------------------------------------------------------------------------- projection
def _tangent_samples(n: int, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on tangent planes of the unit sphere, ``offset`` from the touching point."""
    normals = fibonacci_sphere(n)
    t1, t2 = tangent_basis(normals)
    angle = np.linspace(0, 2 * np.pi, n, endpoint=False)
    s = normals + offset * (np.cos(angle)[:, None] * t1 + np.sin(angle)[:, None] * t2)
    return s, normals


def test_projection_lands_on_surface_and_stays_on_the_line(sphere):
    gp = sphere.gp_
    params = Projection()
    s, d = _tangent_samples(60, 0.25)
    s = np.vstack([s, 0.85 * d[:10], 1.15 * d[10:20]])  # also start inside and outside
    d = np.vstack([d, d[:10], d[10:20]])
    res = project_to_surface(gp, s, d, params)
    assert np.all(res.status == CONVERGED)
    f = gp.predict(res.points, return_variance=False)
    assert np.max(np.abs(f)) < params.tol
    np.testing.assert_allclose(res.values, f, atol=1e-12)
    np.testing.assert_allclose(res.gradients, gp.gradient(res.points), rtol=1e-10)
    move = res.points - s
    assert np.max(np.linalg.norm(np.cross(move, d), axis=1)) < 1e-12  # parallel to d
    # Independent reference: bracketed root of t -> f(s + t d) with brentq.
    t_newton = np.einsum("ij,ij->i", move, d)
    for i in range(0, len(s), 7):
        def line(t, i=i):
            return gp.predict((s[i] + t * d[i])[None], return_variance=False)[0]
        t_ref = brentq(line, -0.3, 0.3, xtol=1e-12)
        assert t_newton[i] == pytest.approx(t_ref, abs=1e-3)
    assert np.all(res.iterations <= 10)  # Newton, not a creeping gradient descent


def test_projection_batch_equals_one_by_one(sphere):
    params = Projection(max_distance=0.2)
    s, d = _tangent_samples(12, 0.3)
    s[3] = 1.5 * d[3]  # will leave the allowed distance
    batch = project_to_surface(sphere.gp_, s, d, params)
    for i in range(len(s)):
        one = project_to_surface(sphere.gp_, s[i:i + 1], d[i], params)
        assert one.status[0] == batch.status[i]
        assert one.iterations[0] == batch.iterations[i]
        np.testing.assert_allclose(one.points[0], batch.points[i], rtol=0, atol=1e-12)
    assert batch.status[3] == LEFT_DOMAIN


def test_projection_failure_status_codes(sphere):
    gp = sphere.gp_
    n = np.array([[0.0, 0.0, 1.0]])
    # The surface is 0.5 away along the line but only 0.2 is allowed.
    res = project_to_surface(gp, 1.5 * n, n, Projection(max_distance=0.2))
    assert res.status[0] == LEFT_DOMAIN and np.isnan(res.values[0])
    # Start inside; the root at |x| ~ 1 is outside the allowed ball of radius 0.95.
    res = project_to_surface(gp, 0.9 * n, n, Projection(domain_radius=0.95))
    assert res.status[0] == LEFT_DOMAIN
    # One Newton step (clipped to 0.1) cannot cover 0.5.
    res = project_to_surface(gp, 1.5 * n, n, Projection(max_iterations=1))
    assert res.status[0] == MAX_ITERATIONS and res.iterations[0] == 1
    # A line perpendicular to the gradient: no Newton step is defined.
    start = np.array([[0.1, 0.2, 1.5]])
    g = gp.gradient(start)
    d = tangent_basis(g)[0]
    res = project_to_surface(gp, start, d, Projection())
    assert res.status[0] == DEGENERATE and res.iterations[0] == 0
    # A line that misses the sphere (passes 1.5 from the centre) never converges.
    res = project_to_surface(gp, [[0.3, 0.0, 1.5]], [1.0, 0.0, 0.0], Projection())
    assert res.status[0] != CONVERGED
    assert not res.converged[0]
    # Passing 1.3 from the centre, Newton bounces around the minimum of f on the line: the
    # stall rule stops it early instead of spending the whole iteration budget.
    miss = [[0.05, 0.0, 1.3]]
    res = project_to_surface(gp, miss, [1.0, 0.0, 0.0], Projection())
    assert res.status[0] == STALLED and res.iterations[0] <= 5
    res = project_to_surface(gp, miss, [1.0, 0.0, 0.0], Projection(stall_iterations=1000))
    assert res.status[0] == MAX_ITERATIONS and res.iterations[0] == 30


def test_projection_validates_inputs(sphere):
    with pytest.raises(ValueError, match="zero vector"):
        project_to_surface(sphere.gp_, np.ones((2, 3)), np.zeros((2, 3)), Projection())
    with pytest.raises(ValueError, match="NaN"):
        project_to_surface(sphere.gp_, [[np.nan, 0, 0]], [1.0, 0, 0], Projection())
    empty = project_to_surface(sphere.gp_, np.zeros((0, 3)), [1.0, 0, 0], Projection())
    assert empty.points.shape == (0, 3) and empty.status.shape == (0,)


def test_value_and_gradient_fast_path_matches_separate_calls(sphere):
    gp = sphere.gp_
    U = np.random.default_rng(3).uniform(-1.2, 1.2, (37, 3))
    f, g = value_and_gradient(gp, U)
    np.testing.assert_allclose(f, gp.predict(U, return_variance=False), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(g, gp.gradient(U), rtol=1e-12, atol=1e-14)

    class Separate:  # a GP without the fused method uses predict + gradient
        predict, gradient = gp.predict, gp.gradient

    f2, g2 = value_and_gradient(Separate(), U)
    np.testing.assert_allclose(f2, f, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(g2, g, rtol=1e-12, atol=1e-14)


# --------------------------------------------------------------------------- charts
def test_make_chart_on_the_sphere(sphere):
    params = AtlasParams()
    n = np.array([0.6, 0.0, 0.8])
    res = project_to_surface(sphere.gp_, n[None], n, params.projection)
    chart, status = make_chart(sphere.gp_, res.points[0], 4, 2, params)
    assert status == "ok" and isinstance(chart, Chart)
    assert (chart.index, chart.parent) == (4, 2)
    np.testing.assert_allclose(chart.normal, n, atol=0.02)  # radial on a sphere
    assert chart.f_value < params.projection.tol
    _, var = sphere.gp_.predict(res.points)
    assert chart.variance == pytest.approx(var[0])
    assert chart.radius == pytest.approx(chart_radius(var[0], params.radius))
    for a, b in [(chart.t1, chart.normal), (chart.t2, chart.normal), (chart.t1, chart.t2)]:
        assert abs(a @ b) < 1e-12
    with pytest.raises(ValueError):
        chart.centre[0] = 1.0  # read-only arrays in a frozen chart
    assert set(chart.to_dict()) >= {"centre", "normal", "radius", "variance", "parent"}


def test_make_chart_degenerate_normal(sphere):
    params = AtlasParams(projection=Projection(min_gradient_norm=1e3))
    chart, status = make_chart(sphere.gp_, [0.0, 0.0, 1.0], 0, -1, params)
    assert chart is None and status == "degenerate_normal"
    with pytest.raises(ValueError, match="single point"):
        make_chart(sphere.gp_, np.ones((2, 3)), 0, -1, AtlasParams())


def test_scalar_chart_pieces_match_the_vectorised_ones():
    from gpatlas.atlas.chart import _radius_one, _tangent_basis_one, _tangent_basis_unit

    rng = np.random.default_rng(0)
    normals = rng.standard_normal((200, 3))
    normals[:3] = np.eye(3)  # exact axes: ties in the least-aligned axis
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    t1, t2 = _tangent_basis_unit(normals)
    for n, a, b in zip(normals, t1, t2, strict=True):
        s1, s2 = _tangent_basis_one(tuple(n))
        np.testing.assert_allclose(s1, a, rtol=0, atol=1e-15)
        np.testing.assert_allclose(s2, b, rtol=0, atol=1e-15)
    rule = AtlasParams.paper().radius
    v = np.concatenate([np.linspace(-0.5, 1.5, 401), [0.0, rule.high_variance_threshold]])
    np.testing.assert_array_equal([_radius_one(x, rule) for x in v], chart_radius(v, rule))
    with pytest.raises(ValueError, match="NaN"):
        _radius_one(float("nan"), rule)
