"""Derivative (gradient) observations in the GP core: joint covariances, ExactGP fit/update
and predictions against the dense reference (gpatlas.gp.derivative_reference), and finite
differences."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gpatlas.gp.derivative_reference import reference_covariance, reference_posterior
from gpatlas.gp.derivatives import as_directions, joint_covariance
from gpatlas.gp.kernels import Matern52, SquaredExponential, ThinPlate
from gpatlas.gp.regression import ExactGP

KERNELS = [ThinPlate(R=3.0), SquaredExponential(length_scale=0.5, variance=2.0),
           Matern52(length_scale=0.6, variance=1.3)]
KIDS = [k.name for k in KERNELS]


@pytest.fixture
def rng():
    return np.random.default_rng(20261217)


def unit(v):
    v = np.atleast_2d(v)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def mixed_rows(rng, n=30, derivative=(1, 2, 3, 7, 8, 15, 29)):
    """Points in [−0.5, 0.5]³ with the rows ``derivative`` observing a random direction, one
    of them at the same point as a value row and one pair at the same point (x̂ and ŷ, as a
    contact normal gives), and smooth targets (f = ‖x‖² − 0.1, ∇f = 2x) with noise."""
    X = rng.uniform(-0.5, 0.5, size=(n, 3))
    E = np.zeros((n, 3))
    E[list(derivative)] = unit(rng.normal(size=(len(derivative), 3)))
    X[2] = X[0]  # derivative row on a value row's point
    X[8] = X[7]
    E[7], E[8] = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    y = np.einsum("ij,ij->i", X, X) - 0.1
    d = np.any(E != 0, axis=1)
    y[d] = np.einsum("ij,ij->i", E[d], 2 * X[d])
    y += 0.01 * rng.normal(size=n)
    noise = np.where(d, 1e-3, 1e-4)
    return X, E, y, noise


def assert_matches_reference(gp, kernel, X, E, y, noise, Xq):
    mean, var, gmean, gvar = reference_posterior(kernel, X, E, y, noise, Xq)
    scale = kernel.prior_variance
    full = gp.predict_full(Xq)
    m, g = gp.mean_and_gradient(Xq)
    p_mean, p_var = gp.predict(Xq)
    for got, want in [(full[0], mean), (m, mean), (p_mean, mean),
                      (full[1], var), (p_var, var),
                      (full[2], gmean), (g, gmean), (gp.gradient(Xq), gmean), (full[3], gvar)]:
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9 * scale)


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_joint_covariance_equals_the_entrywise_reference(kernel, rng):
    X, E, _, _ = mixed_rows(rng)
    C = joint_covariance(kernel, X, E, X, E)
    R = reference_covariance(kernel, X, E, X, E)
    scale = kernel.prior_variance
    # 1e-8: pairwise_distances' expansion gives coincident points r ~ 1e-8, not 0 (thin-plate
    # γ(r) = 6(r − R) moves by 6e-8 there).
    np.testing.assert_allclose(C, R, rtol=1e-8, atol=1e-9 * scale)
    np.testing.assert_allclose(C, C.T, atol=1e-9 * scale)
    assert np.linalg.eigvalsh(C + 1e-9 * scale * np.eye(len(X))).min() > 0
    # Derivative rows' prior variance is −γ(0) > 0.
    d = np.any(E != 0, axis=1)
    np.testing.assert_allclose(np.diag(C)[d], -kernel.grad_factor(np.zeros(1))[0], rtol=1e-8)
    Xq = rng.uniform(-0.6, 0.6, size=(9, 3))
    np.testing.assert_allclose(joint_covariance(kernel, X, E, Xq),
                               reference_covariance(kernel, X, E, Xq), rtol=1e-9,
                               atol=1e-9 * scale)


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_reference_covariance_is_the_kernels_derivative(kernel, rng):
    # The reference's four cases against finite differences of k itself (not of γ or η).
    x, y = rng.uniform(-0.5, 0.5, size=(2, 1, 3))
    e, e2 = unit(rng.normal(size=3)), unit(rng.normal(size=3))
    zero, h = np.zeros((1, 3)), 1e-4

    def k(a, b):
        return kernel(a, b)[0, 0]

    assert reference_covariance(kernel, x, zero, y, zero)[0, 0] == pytest.approx(k(x, y))
    fd_x = (k(x + h * e, y) - k(x - h * e, y)) / (2 * h)
    fd_y = (k(x, y + h * e2) - k(x, y - h * e2)) / (2 * h)
    fd_xy = (k(x + h * e, y + h * e2) - k(x + h * e, y - h * e2) - k(x - h * e, y + h * e2)
             + k(x - h * e, y - h * e2)) / (4 * h * h)
    scale = kernel.prior_variance
    assert reference_covariance(kernel, x, e, y, zero)[0, 0] == pytest.approx(fd_x, rel=1e-6,
                                                                              abs=1e-9 * scale)
    assert reference_covariance(kernel, x, zero, y, e2)[0, 0] == pytest.approx(fd_y, rel=1e-6,
                                                                               abs=1e-9 * scale)
    assert reference_covariance(kernel, x, e, y, e2)[0, 0] == pytest.approx(fd_xy, rel=1e-4,
                                                                            abs=1e-6 * scale)


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_fit_matches_dense_reference(kernel, rng):
    X, E, y, noise = mixed_rows(rng)
    Xq = np.vstack([rng.uniform(-0.6, 0.6, size=(20, 3)), X[:4]])  # incl. training points
    gp = ExactGP(kernel).fit(X, y, noise, directions=E)
    assert gp.jitter_ == 0.0
    np.testing.assert_array_equal(gp.directions_, E)
    assert_matches_reference(gp, kernel, X, E, y, noise, Xq)
    K = reference_covariance(kernel, X, E, X, E) + np.diag(noise)
    alpha = np.linalg.solve(K, y)
    np.testing.assert_allclose(gp.alpha_, alpha, rtol=1e-6, atol=1e-9 * np.abs(alpha).max())
    assert gp.ml_amplitude() == pytest.approx(y @ alpha / len(y), rel=1e-8)


#: Split points of the rows in their given order (the first block is a fit).
SPLITS = {"one-row-at-a-time": list(range(31)), "mixed-blocks": [0, 5, 8, 9, 16, 30]}
ORDERS = ["values-then-derivatives", "derivatives-first", *SPLITS]


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
@pytest.mark.parametrize("order", ORDERS)
def test_fit_and_updates_match_dense_reference(kernel, order, rng):
    X, E, y, noise = mixed_rows(rng)
    d = np.any(E != 0, axis=1)
    if order == "values-then-derivatives":
        perm = np.r_[np.flatnonzero(~d), np.flatnonzero(d)]
        splits = [0, int((~d).sum()), 30]
    elif order == "derivatives-first":  # fit on derivative rows only, then append values
        perm = np.r_[np.flatnonzero(d), np.flatnonzero(~d)]
        splits = [0, int(d.sum()), 25, 30]
    else:
        perm, splits = np.arange(30), SPLITS[order]
    X, E, y, noise = X[perm], E[perm], y[perm], noise[perm]
    gp = ExactGP(kernel)
    for a, b in itertools.pairwise(splits):
        gp.update(X[a:b], y[a:b], noise[a:b], directions=E[a:b])
    assert gp.n_ == 30
    np.testing.assert_array_equal(gp.directions_, E)
    Xq = rng.uniform(-0.6, 0.6, size=(15, 3))
    assert_matches_reference(gp, kernel, X, E, y, noise, Xq)


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_derivative_observation_moves_the_mean_gradient_to_it(kernel, rng):
    # Value rows of f = ‖x‖² − 0.1 only give some gradient at x0; three derivative rows at x0
    # observing a different gradient g pull ∇μ(x0) to g (small noise).
    X = rng.uniform(-0.5, 0.5, size=(25, 3))
    y = np.einsum("ij,ij->i", X, X) - 0.1
    x0 = np.array([[0.1, -0.2, 0.15]])
    g = np.array([0.9, -0.3, 0.5])
    gp = ExactGP(kernel).fit(X, y, 1e-6)
    before = gp.gradient(x0)[0]
    gp.update(np.repeat(x0, 3, axis=0), g, 1e-8, directions=np.eye(3))
    after = gp.gradient(x0)[0]
    assert np.linalg.norm(before - g) > 0.3
    np.testing.assert_allclose(after, g, atol=1e-3)
    # A single row observing 0 along t (here ∇f's own direction) makes the mean flat along t.
    t = unit(x0)[0]
    flat = ExactGP(kernel).fit(np.vstack([X, x0]), np.r_[y, 0.0], 1e-6,
                               directions=np.vstack([np.zeros((25, 3)), t]))
    assert abs(ExactGP(kernel).fit(X, y, 1e-6).gradient(x0)[0] @ t) > 0.3
    assert abs(flat.gradient(x0)[0] @ t) < 1e-3


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_gradients_match_finite_differences_with_derivative_rows(kernel, rng):
    X, E, y, noise = mixed_rows(rng)
    gp = ExactGP(kernel).fit(X, y, noise, directions=E)
    Xq = rng.uniform(-0.5, 0.5, size=(12, 3))
    _, _, gmean, gvar = gp.predict_full(Xq)
    h = 1e-5
    fd_mean, fd_var = np.empty((12, 3)), np.empty((12, 3))
    for a in range(3):
        step = h * np.eye(3)[a]
        (mp, vp), (mm, vm) = gp.predict(Xq + step), gp.predict(Xq - step)
        fd_mean[:, a], fd_var[:, a] = (mp - mm) / (2 * h), (vp - vm) / (2 * h)
    np.testing.assert_allclose(gmean, fd_mean, rtol=1e-5, atol=1e-6 * np.abs(gmean).max())
    np.testing.assert_allclose(gvar, fd_var, rtol=1e-4, atol=1e-5 * np.abs(gvar).max())
    # The directional derivative along a derivative row's own direction at its point is
    # close to its target (noise 1e-3 against targets of order 1).
    d = np.flatnonzero(np.any(E != 0, axis=1))
    along = np.einsum("ij,ij->i", gp.gradient(X[d]), E[d])
    np.testing.assert_allclose(along, y[d], atol=0.1)


def test_small_chunks_give_the_same_predictions(rng):
    kernel = KERNELS[1]
    X, E, y, noise = mixed_rows(rng)
    Xq = rng.uniform(-0.6, 0.6, size=(300, 3))
    big = ExactGP(kernel).fit(X, y, noise, directions=E)
    small = ExactGP(kernel, chunk_bytes=8 * 30 * 64, block_bytes=8 * 30 * 8).fit(
        X, y, noise, directions=E)
    for a, b in zip(big.predict_full(Xq), small.predict_full(Xq), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(small.predict(Xq)[1], big.predict(Xq)[1], rtol=1e-12,
                               atol=1e-14)


def test_zero_directions_are_the_value_only_gp(rng):
    X, _, y, noise = mixed_rows(rng)
    Xq = rng.uniform(-0.6, 0.6, size=(10, 3))
    plain = ExactGP(KERNELS[0]).fit(X, y, noise)
    zeros = ExactGP(KERNELS[0]).fit(X, y, noise, directions=np.zeros((30, 3)))
    np.testing.assert_array_equal(plain.directions_, np.zeros((30, 3)))
    for a, b in zip(plain.predict_full(Xq), zeros.predict_full(Xq), strict=True):
        np.testing.assert_array_equal(a, b)


def test_bad_directions_raise_and_change_nothing(rng):
    X, E, y, noise = mixed_rows(rng, n=10, derivative=(1, 2, 3, 7, 8))
    gp = ExactGP(KERNELS[1])
    with pytest.raises(ValueError, match=r"directions must have shape \(10, 3\)"):
        gp.fit(X, y, noise, directions=E[:, :2])
    bad = E.copy()
    bad[4] = [np.nan, 0, 0]
    with pytest.raises(ValueError, match=r"directions row 4 is not finite: \[nan, 0.0, 0.0\]"):
        gp.fit(X, y, noise, directions=bad)
    bad = E.copy()
    bad[5] = [0.0, 2.0, 0.0]
    with pytest.raises(ValueError, match=r"directions row 5 must be zero .* or a unit vector"
                                         r".*\[0.0, 2.0, 0.0\] of norm 2"):
        gp.fit(X, y, noise, directions=bad)
    bad[5] = [0.0, 1.0 + 1e-8, 0.0]  # within the tolerance
    assert as_directions(bad, 10)[5, 1] == 1.0 + 1e-8
    gp.fit(X, y, noise, directions=E)
    mean = gp.predict(X)[0]
    with pytest.raises(ValueError, match=r"directions must have shape \(2, 3\)"):
        gp.update(X[:2], y[:2], directions=np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"norm 1\.73"):
        gp.update(X[:2], y[:2], directions=np.ones((2, 3)))
    assert gp.n_ == 10
    np.testing.assert_array_equal(gp.predict(X)[0], mean)


def test_thin_plate_mean_with_derivative_rows(rng):
    from gpatlas.gp.thin_plate import mean_function, thin_plate_mean, thin_plate_mean_reference

    X, E, y, noise = mixed_rows(rng)
    alpha = rng.normal(size=30)
    Xq = np.vstack([rng.uniform(-0.7, 0.7, size=(40, 3)), X[:3]])
    slow = thin_plate_mean_reference(X, alpha, 3.0, Xq, E)
    np.testing.assert_allclose(thin_plate_mean(X, alpha, 3.0, Xq, E), slow, rtol=1e-9,
                               atol=1e-9 * np.abs(slow).max())
    # The derivative rows matter: without them the sum differs.
    assert np.abs(thin_plate_mean(X, alpha, 3.0, Xq) - slow).max() > 0.1 * np.abs(slow).max()
    np.testing.assert_array_equal(thin_plate_mean(X, alpha, 3.0, Xq, np.zeros((30, 3))),
                                  thin_plate_mean(X, alpha, 3.0, Xq))
    gp = ExactGP(ThinPlate(R=3.0)).fit(X, y, noise, directions=E)
    np.testing.assert_allclose(mean_function(gp)(Xq), gp.predict(Xq, return_variance=False),
                               rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="directions row"):
        thin_plate_mean(X, alpha, 3.0, Xq, 2 * E)


HYPER = [("thin_plate", 2.5), ("squared_exponential", 0.45), ("matern52", 0.5)]


@pytest.mark.parametrize(("name", "scale"), HYPER, ids=[h[0] for h in HYPER])
def test_unit_derivative_factors_are_the_kernels_and_their_scale_derivatives(name, scale):
    from gpatlas.gp.hyper import unit_derivative_factors
    from gpatlas.gp.kernels import make_kernel

    r = np.linspace(0.0, 1.2, 50)
    kernel = make_kernel(name, **({"R": scale} if name == "thin_plate"
                                  else {"length_scale": scale}))
    gamma, dgamma, eta, deta = unit_derivative_factors(name, scale, r)
    np.testing.assert_allclose(gamma, kernel.grad_factor(r), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(eta, kernel.hessian_factor(r), rtol=1e-12, atol=1e-12)
    h = 1e-6
    up = unit_derivative_factors(name, scale * np.exp(h), r)
    down = unit_derivative_factors(name, scale * np.exp(-h), r)
    np.testing.assert_allclose(dgamma, (up[0] - down[0]) / (2 * h), rtol=1e-6,
                               atol=1e-7 * np.abs(gamma).max())
    np.testing.assert_allclose(deta, (up[2] - down[2]) / (2 * h), rtol=1e-6,
                               atol=1e-7 * np.abs(eta).max())


def _hyper_rows(rng, n=30):
    X, E, y, _ = mixed_rows(rng, n)
    sources = np.where(np.any(E != 0, axis=1), 2, np.arange(n) % 2)  # normals: their own code
    return X, E, y, sources


@pytest.mark.parametrize(("name", "scale"), HYPER, ids=[h[0] for h in HYPER])
def test_likelihood_with_derivative_rows_equals_the_dense_reference(name, scale, rng):
    from gpatlas.gp.derivative_reference import reference_log_likelihood
    from gpatlas.gp.hyper import MarginalLikelihood
    from gpatlas.gp.kernels import make_kernel

    X, E, y, sources = _hyper_rows(rng)
    noise = {0: 1e-3, 1: 3e-3, 2: 2e-2}
    lik = MarginalLikelihood(X, y, sources, name, noise, learn=(0, 2), directions=E)
    a = 0.7
    lml, _ = lik(lik.vector(a, scale))
    key = {"R": scale} if name == "thin_plate" else {"length_scale": scale}
    variance = [noise[c] for c in sources]
    ref = reference_log_likelihood(make_kernel(name, **key), X, E, y, variance, amplitude=a)
    assert lml == pytest.approx(ref, rel=1e-7)  # thin plate: coincident r ~ 1e-8, not 0
    plain, _ = MarginalLikelihood(X, y, sources, name, noise, learn=(0, 2))(
        lik.vector(a, scale))
    assert abs(plain - lml) > 1.0  # the directions matter
    amplitude, profile, _ = lik.profile(np.log([scale, 1e-3 / a, 2e-2 / a]))
    assert profile >= lml - 1e-9 and amplitude > 0


@pytest.mark.parametrize(("name", "scale"), HYPER, ids=[h[0] for h in HYPER])
def test_likelihood_gradient_with_derivative_rows_matches_finite_differences(name, scale, rng):
    from gpatlas.gp.hyper import MarginalLikelihood

    X, E, y, sources = _hyper_rows(rng)
    lik = MarginalLikelihood(X, y, sources, name, {0: 1e-3, 1: 3e-3, 2: 2e-2},
                             learn=(0, 1, 2), directions=E)
    theta = lik.vector(0.7, scale)
    _, grad = lik(theta)
    ptheta = np.log([scale, 1e-3, 3e-3, 2e-2])
    _, _, pgrad = lik.profile(ptheta)
    h = 1e-4
    for fn, t, g in [(lambda t: lik(t)[0], theta, grad),
                     (lambda t: lik.profile(t)[1], ptheta, pgrad)]:
        for j in range(len(t)):
            e = h * np.eye(len(t))[j]
            f = [fn(t + k * e) for k in (-2, -1, 1, 2)]
            numeric = (f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * h)
            assert g[j] == pytest.approx(numeric, rel=1e-5, abs=1e-5), j
