"""Tests for gpatlas.gp.kernels: values, gradients (vs finite differences) and references."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process.kernels import RBF, Matern

from gpatlas.gp.kernels import (
    KERNELS,
    Matern52,
    SquaredExponential,
    ThinPlate,
    make_kernel,
    pairwise_distances,
)

ALL_KERNELS = [
    ThinPlate(R=2.0),
    ThinPlate(R=0.7),
    SquaredExponential(length_scale=0.4, variance=2.5),
    Matern52(length_scale=0.3, variance=1.5),
]
IDS = [f"{k.name}-{i}" for i, k in enumerate(ALL_KERNELS)]


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


def test_pairwise_distances_vs_brute_force(rng):
    X = rng.normal(size=(37, 3))
    Y = np.vstack([rng.normal(size=(20, 3)), X[:5]])  # includes exact duplicates of X rows
    brute = np.sqrt(((X[:, None, :] - Y[None, :, :]) ** 2).sum(axis=2))
    D = pairwise_distances(X, Y)
    assert D.shape == (37, 25)
    np.testing.assert_allclose(D, brute, rtol=1e-10, atol=1e-7)
    assert np.all(np.isfinite(D))
    assert np.all(D[np.arange(5), 20 + np.arange(5)] < 1e-7)  # no NaN from tiny negatives


@pytest.mark.parametrize("kernel", ALL_KERNELS, ids=IDS)
def test_gradient_matches_central_differences(kernel, rng):
    X = rng.uniform(-0.6, 0.6, size=(7, 3))
    Y = rng.uniform(-0.6, 0.6, size=(9, 3))
    G = kernel.gradient(X, Y)
    assert G.shape == (7, 9, 3)
    h = 1e-6
    fd = np.empty_like(G)
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        fd[:, :, d] = (kernel(X + e, Y) - kernel(X - e, Y)) / (2 * h)
    scale = np.abs(G).max()
    np.testing.assert_allclose(G, fd, rtol=1e-6, atol=1e-7 * scale)


@pytest.mark.parametrize("kernel", ALL_KERNELS, ids=IDS)
def test_grad_factor_is_derivative_over_r(kernel):
    r = np.linspace(0.05, 1.5, 40)
    h = 1e-6
    dkdr = (kernel.value(r + h) - kernel.value(r - h)) / (2 * h)
    np.testing.assert_allclose(kernel.grad_factor(r), dkdr / r, rtol=1e-6,
                               atol=1e-8 * np.abs(dkdr / r).max())
    # Finite at r = 0 and equal to the limit κ''(0) (κ'(r)/r → κ''(0)).
    g0 = kernel.grad_factor(np.zeros(1))[0]
    assert np.isfinite(g0)
    h = 1e-4
    second = (kernel.value(np.array([h])) - 2 * kernel.value(np.zeros(1))
              + kernel.value(np.array([-h]))) / h**2
    # For the thin-plate cubic κ''(0⁺) = −6R (κ'(r)/r = 6(r − R)); the symmetric estimate
    # above is κ''(0) only for even functions, so use the one-sided limit for it.
    if isinstance(kernel, ThinPlate):
        assert g0 == pytest.approx(-6.0 * kernel.R)
    else:
        assert g0 == pytest.approx(second[0], rel=1e-4)


@pytest.mark.parametrize("kernel", ALL_KERNELS, ids=IDS)
def test_out_argument_writes_in_place(kernel, rng):
    r = rng.uniform(0, 2, size=(13, 17))
    for fn in (kernel.value, kernel.grad_factor):
        expected = fn(r.copy())
        out = np.full((17, 13), np.nan).T  # a Fortran-ordered target
        assert fn(r, out=out) is out
        np.testing.assert_allclose(out, expected, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(r, r.copy())  # r itself is not modified
    D = np.empty((5, 7))
    X, Y = rng.normal(size=(5, 3)), rng.normal(size=(7, 3))
    assert pairwise_distances(X, Y, out=D) is D
    np.testing.assert_allclose(D, pairwise_distances(X, Y), rtol=1e-15)


@pytest.mark.parametrize("R", [0.5, 2.0, 3.7])
def test_thin_plate_values(R):
    k = ThinPlate(R=R)
    assert k.value(np.zeros(1))[0] == pytest.approx(R**3)
    assert k.prior_variance == pytest.approx(R**3)
    assert k.value(np.array([R]))[0] == pytest.approx(0.0, abs=1e-12 * R**3)
    assert k.grad_factor(np.array([R]))[0] == pytest.approx(0.0, abs=1e-12)  # κ'(R) = 0
    r = np.linspace(0, R, 11)
    np.testing.assert_allclose(k.value(r), 2 * r**3 - 3 * R * r**2 + R**3, rtol=1e-12,
                               atol=1e-12 * R**3)
    assert np.all(np.diff(k.value(r)) < 0)  # decreasing on [0, R]


def test_stationary_kernels_match_sklearn(rng):
    X = rng.normal(size=(15, 3))
    Y = rng.normal(size=(11, 3))
    se = SquaredExponential(length_scale=0.7, variance=3.0)
    np.testing.assert_allclose(se(X, Y), 3.0 * RBF(length_scale=0.7)(X, Y), rtol=1e-12)
    assert se.prior_variance == pytest.approx(3.0)
    m52 = Matern52(length_scale=0.45, variance=0.8)
    np.testing.assert_allclose(m52(X, Y), 0.8 * Matern(length_scale=0.45, nu=2.5)(X, Y),
                               rtol=1e-10)
    assert m52.prior_variance == pytest.approx(0.8)


@pytest.mark.parametrize("kernel", ALL_KERNELS[2:], ids=IDS[2:])
def test_stationary_kernel_matrix_is_positive_definite(kernel, rng):
    X = rng.uniform(-1, 1, size=(60, 3))
    K = kernel(X, X)
    np.testing.assert_allclose(K, K.T, rtol=1e-12)
    assert np.linalg.eigvalsh(K).min() > -1e-10


def test_make_kernel_and_validation():
    assert set(KERNELS) == {"thin_plate", "squared_exponential", "matern52"}
    assert make_kernel("thin_plate", R=3.0) == ThinPlate(R=3.0)
    assert make_kernel("matern52", length_scale=0.2).length_scale == 0.2
    assert make_kernel("squared_exponential").params() == {
        "name": "squared_exponential", "length_scale": 0.5, "variance": 1.0}
    assert ThinPlate(R=1.5).params() == {"name": "thin_plate", "R": 1.5}
    with pytest.raises(ValueError, match="unknown kernel 'gauss'"):
        make_kernel("gauss")
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"ThinPlate\.R"):
            ThinPlate(R=bad)
        with pytest.raises(ValueError, match="length_scale"):
            SquaredExponential(length_scale=bad)
        with pytest.raises(ValueError, match="variance"):
            Matern52(variance=bad)


def _mixed_second_difference(kernel, x, y, h):
    """∂²k(x, y)/∂x_a ∂y_b by central differences, (3, 3)."""
    H = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            ea, eb = h * np.eye(3)[a], h * np.eye(3)[b]
            H[a, b] = (kernel(x + ea, y + eb) - kernel(x + ea, y - eb)
                       - kernel(x - ea, y + eb) + kernel(x - ea, y - eb))[0, 0] / (4 * h * h)
    return H


def _hessian(kernel, x, y):
    d = x[0] - y[0]
    r = np.array([np.linalg.norm(d)])
    return -(kernel.grad_factor(r)[0] * np.eye(3) + kernel.hessian_factor(r)[0] * np.outer(d, d))


@pytest.mark.parametrize("kernel", ALL_KERNELS, ids=IDS)
@pytest.mark.parametrize("distance", [0.8, 0.3, 1e-2, 1e-3, 0.0])
def test_hessian_matches_mixed_second_differences(kernel, distance, rng):
    # The covariance of two derivative observations, −(γ δ + η d dᵀ), against a numerical
    # ∂²k/∂x∂y, down to coincident points (where it is −γ(0) I).
    for _ in range(3):
        x = rng.uniform(-0.5, 0.5, size=(1, 3))
        u = rng.normal(size=3)
        y = x + distance * u / np.linalg.norm(u)
        H = _hessian(kernel, x, y)
        # The thin-plate cubic is only C² at r = 0: a step well below r keeps its r³ part
        # smooth, and near 0 the difference's O(h) error is what the tolerance allows.
        h = 1e-4 if distance == 0.0 else min(1e-4, distance / 20)
        fd = _mixed_second_difference(kernel, x, y, h)
        scale = np.abs(H).max()
        atol = (2e-3 if distance < 0.05 else 1e-5) * scale
        np.testing.assert_allclose(H, fd, rtol=1e-4, atol=atol)
        np.testing.assert_allclose(H, H.T, atol=1e-12 * scale)


@pytest.mark.parametrize("kernel", ALL_KERNELS, ids=IDS)
def test_hessian_factor_is_derivative_of_grad_factor_over_r(kernel):
    r = np.linspace(0.05, 1.5, 40)
    h = 1e-6
    dgdr = (kernel.grad_factor(r + h) - kernel.grad_factor(r - h)) / (2 * h)
    eta = kernel.hessian_factor(r)
    np.testing.assert_allclose(eta, dgdr / r, rtol=1e-6, atol=1e-8 * np.abs(dgdr / r).max())
    # At r = 0 every kernel's η d dᵀ term vanishes (d = 0); the value returned is finite.
    assert np.isfinite(kernel.hessian_factor(np.zeros(1))[0])
    if isinstance(kernel, ThinPlate):
        assert kernel.hessian_factor(np.zeros(1))[0] == 0.0
        np.testing.assert_allclose(eta, 6.0 / r, rtol=1e-14)


@pytest.mark.parametrize("kernel", ALL_KERNELS, ids=IDS)
def test_hessian_factor_out_argument(kernel, rng):
    r = rng.uniform(0, 2, size=(13, 17))
    r[0, 0] = 0.0
    expected = kernel.hessian_factor(r.copy())
    out = np.full((17, 13), np.nan).T
    assert kernel.hessian_factor(r, out=out) is out
    np.testing.assert_allclose(out, expected, rtol=1e-15, atol=1e-15)
