"""Tests for gpatlas.gp.regression.ExactGP against dense numpy and scikit-learn references."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from gpatlas._validate import NumericalWarning
from gpatlas.gp.kernels import Matern52, SquaredExponential, ThinPlate
from gpatlas.gp.regression import ExactGP, NotPositiveDefiniteError
from gpatlas.gp.shape import GPParams, prior_sphere_points

KERNELS = [ThinPlate(R=4.0), SquaredExponential(length_scale=0.6, variance=2.0),
           Matern52(length_scale=0.5, variance=1.3)]
KIDS = [k.name for k in KERNELS]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def data(rng, n=60):
    X = rng.uniform(-1, 1, size=(n, 3))
    y = np.sin(2 * X[:, 0]) + X[:, 1] * X[:, 2] + 0.05 * rng.normal(size=n)
    noise = rng.uniform(0.01, 0.2, size=n)  # heteroscedastic
    return X, y, noise


def dense_reference(kernel, X, y, noise, Xq):
    """Slow twin: textbook GP equations with np.linalg.solve on K + diag(noise)."""
    A = kernel(X, X) + np.diag(noise)
    Ks = kernel(X, Xq)
    mean = Ks.T @ np.linalg.solve(A, y)
    var = kernel.prior_variance - np.einsum("ij,ij->j", Ks, np.linalg.solve(A, Ks))
    return mean, var


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_predict_matches_dense_reference(kernel, rng):
    X, y, noise = data(rng)
    Xq = rng.uniform(-1.2, 1.2, size=(150, 3))
    gp = ExactGP(kernel).fit(X, y, noise)
    mean, var = gp.predict(Xq)
    ref_mean, ref_var = dense_reference(kernel, X, y, noise, Xq)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(var, ref_var, rtol=1e-7, atol=1e-10 * kernel.prior_variance)
    np.testing.assert_allclose(gp.predict(Xq, return_variance=False), mean, rtol=1e-14)
    np.testing.assert_allclose(gp.alpha_, np.linalg.solve(kernel(X, X) + np.diag(noise), y),
                               rtol=1e-7, atol=1e-10)
    assert gp.jitter_ == 0.0
    np.testing.assert_array_equal(gp.noise_, noise)


def test_squared_exponential_matches_sklearn(rng):
    X, y, noise = data(rng, n=80)
    Xq = rng.uniform(-1.2, 1.2, size=(200, 3))
    ell, sigma2 = 0.45, 1.7
    gp = ExactGP(SquaredExponential(length_scale=ell, variance=sigma2)).fit(X, y, noise)
    mean, var = gp.predict(Xq)
    sk_kernel = ConstantKernel(sigma2, constant_value_bounds="fixed") * RBF(
        ell, length_scale_bounds="fixed")
    sk = GaussianProcessRegressor(kernel=sk_kernel, alpha=noise, optimizer=None,
                                  normalize_y=False).fit(X, y)
    sk_mean, sk_std = sk.predict(Xq, return_std=True)
    np.testing.assert_allclose(mean, sk_mean, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(var, sk_std**2, rtol=1e-6, atol=1e-9)


def test_heteroscedastic_noise_changes_the_fit(rng):
    """Per-point noise is honoured: a very noisy point is not interpolated, a precise one is."""
    X, y, _ = data(rng, n=40)
    k = SquaredExponential(length_scale=0.5)
    noise = np.full(40, 1e-4)
    noise[0] = 10.0
    y = y.copy()
    y[0] += 3.0  # an outlier with a huge noise variance
    gp = ExactGP(k).fit(X, y, noise)
    mean, var = gp.predict(X[:2])
    ref_mean, ref_var = dense_reference(k, X, y, noise, X[:2])
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-8)
    np.testing.assert_allclose(var, ref_var, rtol=1e-6, atol=1e-12)
    assert abs(mean[0] - y[0]) > 2.0  # the noisy outlier is ignored
    assert abs(mean[1] - y[1]) < 0.02
    homo = ExactGP(k).fit(X, y, 1e-4).predict(X[:1], return_variance=False)
    assert abs(homo[0] - y[0]) < 0.02  # with scalar noise it is interpolated


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_interpolates_training_points(kernel, rng):
    X, y, _ = data(rng, n=50)
    noise = rng.uniform(1e-5, 1e-3, size=50)
    gp = ExactGP(kernel).fit(X, y, noise)
    mean, var = gp.predict(X)
    # |f − y| is of the order of the noise std; the latent posterior variance at an observed
    # point cannot exceed that point's noise variance.
    assert np.all(np.abs(mean - y) < 3 * np.sqrt(noise) + 1e-6)
    assert np.all(var <= noise * (1 + 1e-6) + 1e-9 * kernel.prior_variance)
    far = gp.predict(X + 0.3)[1]
    assert np.median(far) > 10 * np.median(var)


@pytest.mark.parametrize("kernel", KERNELS, ids=KIDS)
def test_gradients_match_finite_differences(kernel, rng):
    X, y, noise = data(rng, n=40)
    gp = ExactGP(kernel).fit(X, y, noise)
    Xq = rng.uniform(-1, 1, size=(25, 3))
    mean, var, gmean, gvar = gp.predict_full(Xq)
    ref_mean, ref_var = gp.predict(Xq)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(var, ref_var, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gp.gradient(Xq), gmean, rtol=1e-10, atol=1e-12)
    h = 1e-5
    fd_mean, fd_var = np.empty((25, 3)), np.empty((25, 3))
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        mp, vp = gp.predict(Xq + e)
        mm, vm = gp.predict(Xq - e)
        fd_mean[:, d] = (mp - mm) / (2 * h)
        fd_var[:, d] = (vp - vm) / (2 * h)
    np.testing.assert_allclose(gmean, fd_mean, rtol=1e-5, atol=1e-6 * np.abs(gmean).max())
    np.testing.assert_allclose(gvar, fd_var, rtol=1e-5, atol=1e-6 * np.abs(gvar).max())


@pytest.mark.parametrize("kernel", [KERNELS[0], KERNELS[1]], ids=KIDS[:2])
def test_update_equals_batch_fit(kernel, rng):
    X, y, noise = data(rng, n=160)
    Xq = rng.uniform(-1, 1, size=(120, 3))
    splits = [10, 11, 12, 40, 141, 142, 160]  # single-point appends and a reallocation
    gp = ExactGP(kernel).fit(X[:splits[0]], y[:splits[0]], noise[:splits[0]])
    cap0 = gp.capacity_
    for a, b in itertools.pairwise(splits):
        if b - a == 1:
            gp.update(X[a], y[a:b], float(noise[a]))  # a single (3,) point, scalar noise
        else:
            gp.update(X[a:b], y[a:b], noise[a:b])
        assert gp.n_ == b
    assert gp.capacity_ > cap0  # the factor buffer was reallocated at least once
    ref = ExactGP(kernel).fit(X, y, noise)
    np.testing.assert_array_equal(gp.X_, X)
    np.testing.assert_array_equal(gp.y_, y)
    np.testing.assert_array_equal(gp.noise_, noise)
    m, v, gm, gv = gp.predict_full(Xq)
    rm, rv, rgm, rgv = ref.predict_full(Xq)
    np.testing.assert_allclose(m, rm, rtol=1e-8, atol=1e-8 * np.abs(rm).max())
    np.testing.assert_allclose(v, rv, rtol=1e-8, atol=1e-8 * np.abs(rv).max())
    np.testing.assert_allclose(gm, rgm, rtol=1e-8, atol=1e-8 * np.abs(rgm).max())
    np.testing.assert_allclose(gv, rgv, rtol=1e-8, atol=1e-8 * np.abs(rgv).max())
    np.testing.assert_allclose(gp.gradient(Xq), ref.gradient(Xq), rtol=1e-8,
                               atol=1e-8 * np.abs(rgm).max())
    np.testing.assert_allclose(gp.alpha_, ref.alpha_, rtol=1e-8, atol=1e-8)


def test_update_before_fit_and_empty_update(rng):
    X, y, noise = data(rng, n=20)
    gp = ExactGP(SquaredExponential()).update(X, y, noise)
    ref = ExactGP(SquaredExponential()).fit(X, y, noise)
    np.testing.assert_allclose(gp.predict(X[:5])[0], ref.predict(X[:5])[0], rtol=1e-12)
    alpha = gp.alpha_.copy()
    gp.update(np.zeros((0, 3)), np.zeros(0))
    assert gp.n_ == 20
    np.testing.assert_array_equal(gp.alpha_, alpha)


def test_inputs_are_not_mutated(rng):
    X, y, noise = data(rng, n=30)
    X2, y2, noise2 = X[:1].copy(), y[:1].copy(), np.zeros(1)
    X[:1], y[:1], noise[:1] = X2, y2, 0.0  # X2 duplicates X[0], zero noise → jitter path
    copies = [a.copy() for a in (X, y, noise, X2, y2, noise2)]
    gp = ExactGP(SquaredExponential(variance=1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        gp.fit(X, y, noise)
        gp.update(X2, y2, noise2)
        gp.predict_full(X)
    for a, c in zip((X, y, noise, X2, y2, noise2), copies, strict=True):
        np.testing.assert_array_equal(a, c)
    y[:] = 0.0  # later changes to the caller's arrays do not reach the model
    X[:] = 5.0
    assert np.any(gp.y_ != 0.0)
    assert np.all(gp.X_[:30] < 1.5)


@pytest.mark.parametrize("kernel", [KERNELS[0], KERNELS[2]], ids=[KIDS[0], KIDS[2]])
def test_chunking_gives_same_predictions(kernel, rng):
    X, y, noise = data(rng, n=70)
    Xq = rng.uniform(-1, 1, size=(333, 3))
    big = ExactGP(kernel).fit(X, y, noise)
    tiny = ExactGP(kernel, chunk_bytes=1, block_bytes=1).fit(X, y, noise)  # 64-query
    assert len(list(tiny._chunks(333))) > 1          # chunks, 8-query cache blocks
    assert len(list(big._chunks(333))) == 1
    # Blocked products sum in another order: equal to rounding, ~1e-13 on O(1) values (a
    # relative tolerance alone fails where a value crosses zero).
    for a, b in zip(big.predict_full(Xq), tiny.predict_full(Xq), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    for a, b in zip(big.predict(Xq), tiny.predict(Xq), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(big.gradient(Xq), tiny.gradient(Xq), rtol=1e-12, atol=1e-12)


def test_empty_query_set(rng):
    X, y, noise = data(rng, n=10)
    gp = ExactGP(ThinPlate(R=4.0)).fit(X, y, noise)
    mean, var = gp.predict(np.zeros((0, 3)))
    assert mean.shape == (0,) and var.shape == (0,)
    assert gp.gradient(np.zeros((0, 3))).shape == (0, 3)


def test_mild_indefiniteness_is_fixed_by_jitter(rng):
    """Exact duplicates with zero noise: the second pivot is exactly 0 and potrf fails."""
    X = rng.uniform(-1, 1, size=(20, 3))
    X = np.vstack([X[:1], X])
    y = np.cos(X[:, 0])
    kernel = SquaredExponential(length_scale=0.5, variance=1.0)
    K = kernel(X, X)
    assert abs(np.linalg.eigvalsh(K).min()) < 1e-12  # singular, not strongly indefinite
    with pytest.warns(NumericalWarning, match="added jitter"):
        gp = ExactGP(kernel, jitter_start=1e-10, jitter_max=1e-4).fit(X, y, 0.0)
    assert 0.0 < gp.jitter_ <= 1e-4
    np.testing.assert_allclose(gp.noise_, gp.jitter_)
    mean, var = gp.predict(X[:3])
    ref_mean, _ = dense_reference(kernel, X, y, gp.noise_, X[:3])
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(mean, y[:3], atol=1e-4)
    assert np.all(np.isfinite(var))


def test_jitter_in_update():
    x0 = np.array([[0.1, 0.2, 0.3]])
    gp = ExactGP(SquaredExponential(variance=1.0)).fit(x0, [0.5], 0.0)
    assert gp.jitter_ == 0.0
    with pytest.warns(NumericalWarning, match="added jitter"):
        gp.update(x0, [0.5], 0.0)  # Schur complement k0 − 1·1 = 0 exactly
    assert gp.n_ == 2
    assert gp.jitter_ > 0
    assert gp.noise_[0] == 0.0 and gp.noise_[1] == gp.jitter_
    assert gp.predict(x0, return_variance=False)[0] == pytest.approx(0.5, abs=1e-6)


def test_strong_indefiniteness_raises():
    """The original's thin-plate R = 2 with prior points 4 apart (eigenvalues near −100)."""
    P = prior_sphere_points(GPParams())
    kernel = ThinPlate(R=2.0)
    K = kernel(P, P) + 0.05 * np.eye(len(P))
    assert np.linalg.eigvalsh(K).min() < -1e-4 * kernel.prior_variance
    with pytest.raises(NotPositiveDefiniteError, match="larger R"):
        ExactGP(kernel).fit(P, np.ones(len(P)), 0.05)
    # With R at least the span (the shape-model default) the same set factorises.
    assert ExactGP(ThinPlate(R=4.5)).fit(P, np.ones(len(P)), 0.05).jitter_ == 0.0


def test_failed_update_leaves_model_usable(rng):
    X = rng.uniform(-0.5, 0.5, size=(30, 3))
    y = rng.normal(size=30)
    gp = ExactGP(ThinPlate(R=1.5)).fit(X, y, 0.05)
    Xq = rng.uniform(-0.5, 0.5, size=(10, 3))
    before = gp.predict_full(Xq)
    far = rng.uniform(-0.5, 0.5, size=(5, 3)) + np.array([3.0, 0.0, 0.0])
    with pytest.raises(NotPositiveDefiniteError):
        gp.update(np.vstack([far, -far]), np.ones(10), 0.05)
    assert gp.n_ == 30
    for a, b in zip(before, gp.predict_full(Xq), strict=True):
        np.testing.assert_array_equal(a, b)


def test_bad_input_raises(rng):
    X, y, noise = data(rng, n=10)
    gp = ExactGP(SquaredExponential())
    with pytest.raises(RuntimeError, match="not fitted"):
        gp.predict(X)
    bad = X.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        gp.fit(bad, y)
    with pytest.raises(ValueError, match="shape"):
        gp.fit(X[:, :2], y)
    with pytest.raises(ValueError, match="at least"):
        gp.fit(np.zeros((0, 3)), np.zeros(0))
    with pytest.raises(ValueError, match=r"y must have shape \(10,\)"):
        gp.fit(X, y[:9])
    y_nan = y.copy()
    y_nan[0] = np.inf
    with pytest.raises(ValueError, match="y contains NaN"):
        gp.fit(X, y_nan)
    with pytest.raises(ValueError, match=r"noise must be a scalar or have shape \(10,\)"):
        gp.fit(X, y, noise[:4])
    with pytest.raises(ValueError, match=">= 0"):
        gp.fit(X, y, -1e-3)
    neg = noise.copy()
    neg[2] = -0.1
    with pytest.raises(ValueError, match=">= 0"):
        gp.fit(X, y, neg)
    with pytest.raises(ValueError, match="finite"):
        gp.fit(X, y, np.full(10, np.nan))
    gp.fit(X, y, noise)
    with pytest.raises(ValueError, match="shape"):
        gp.predict(np.ones((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        gp.gradient(np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="noise must"):
        gp.update(X[:3], y[:3], noise[:2])
    with pytest.raises(ValueError, match="y must"):
        gp.update(X[:3], y[:2])
    assert gp.n_ == 10  # rejected updates change nothing


def test_fit_allocates_no_spare_room_and_updates_grow_it(rng, monkeypatch):
    """The factor buffer holds N at ``fit`` (rounded up to 8) and grows by half on
    ``update``, through lazily mapped buffers too (forced here at any size), and the grown
    factor still equals a batch fit's."""
    import gpatlas.gp.regression as regression

    monkeypatch.setattr(regression, "_LAZY_BYTES", 0)
    X, y, noise = data(rng, n=300)
    gp = ExactGP(ThinPlate(R=4.0)).fit(X[:100], y[:100], noise[:100])
    assert gp.capacity_ == 104
    assert isinstance(gp._L.base, memoryview) or gp._L.base is not None
    caps = []
    for a in range(100, 300, 25):
        gp.update(X[a:a + 25], y[a:a + 25], noise[a:a + 25])
        caps.append(gp.capacity_)
    assert caps[0] == 160 and caps[-1] >= 300 and caps[-1] < 2 * 300
    ref = ExactGP(ThinPlate(R=4.0)).fit(X, y, noise)
    assert ref.capacity_ == 304
    Xq = rng.uniform(-1, 1, size=(50, 3))
    for a, b in zip(gp.predict(Xq), ref.predict(Xq), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8 * np.abs(b).max())


def test_fit_writes_only_about_half_of_the_factor_buffer():
    """Peak memory (/proc's high-water mark) of a fit in a fresh process: the kernel is
    written straight into the lower triangle of the buffer (no N×N temporary, no backup
    copy, no spare capacity), so the fit adds about 4 bytes per N² entry (old code: ~20)."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from gpatlas.gp.kernels import ThinPlate\n"
        "from gpatlas.gp.regression import ExactGP\n"
        "def rss(key='VmRSS'):\n"
        "    with open('/proc/self/status') as fh:\n"
        "        return next(int(l.split()[1]) for l in fh if l.startswith(key))\n"
        "n = 3000\n"
        "d = np.random.default_rng(0).normal(size=(n, 3))\n"
        "d /= np.linalg.norm(d, axis=1, keepdims=True)\n"
        "ExactGP(ThinPlate(R=3.0)).fit(d[:500], np.zeros(500), 0.01)  # BLAS buffers\n"
        "base = rss()\n"
        "ExactGP(ThinPlate(R=3.0)).fit(d, np.zeros(n), 0.01)\n"
        "peak = rss('VmHWM')  # not ru_maxrss: it keeps the forking parent's peak\n"
        "print((peak - base) * 1024 / n**2)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={"OPENBLAS_NUM_THREADS": "1", "PATH": ""})
    bytes_per_entry = float(out.stdout)
    assert 3.5 < bytes_per_entry < 6.5


def test_conditioned_on_fewer_rows_bounds_the_variance_from_above():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(120, 3)) * 0.5
    y = np.sin(X[:, 0]) + X[:, 1] ** 2
    gp = ExactGP(ThinPlate(R=4.0)).fit(X, y, noise=1e-4).set_amplitude(0.3)
    queries = rng.uniform(-1.5, 1.5, size=(500, 3))
    _, var = gp.predict(queries)
    everything = gp.conditioned_on(np.arange(120))
    np.testing.assert_allclose(everything.predict(queries)[1], var, rtol=1e-8, atol=1e-12)
    for m in (5, 30, 100):
        sub = gp.conditioned_on(rng.choice(120, m, replace=False))
        assert sub.n_ == m and sub.amplitude_ == 0.3
        assert np.all(sub.predict(queries)[1] >= var - 1e-12 * gp.prior_variance_)
    with pytest.raises(ValueError, match="distinct indices in \\[0, 120\\)"):
        gp.conditioned_on([0, 0, 1])
    with pytest.raises(ValueError, match="distinct indices"):
        gp.conditioned_on([120])
