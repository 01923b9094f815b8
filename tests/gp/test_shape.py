"""Tests for gpatlas.gp.shape: the GP implicit surface of one object (metres in, metres out)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gpatlas._validate import NumericalWarning
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.regression import ExactGP
from gpatlas.gp.shape import SOURCES, Frame, GPParams, ShapeModel, prior_sphere_points

CENTRE = np.array([0.31, -0.12, 0.47])
RADIUS = 0.05


@pytest.fixture
def rng():
    return np.random.default_rng(2024)


def sphere(n=400):
    return CENTRE + RADIUS * fibonacci_sphere(n)


@pytest.fixture(scope="module")
def sphere_model():
    # The original's values: a frame of exactly the cloud's radius, noise 0.05.
    return ShapeModel(GPParams.paper()).fit(sphere(), "camera")


def test_sphere_values_signs_and_normals(sphere_model):
    m = sphere_model
    pts = sphere()
    assert np.abs(m.value(pts)).max() < 0.01
    assert m.value(CENTRE)[0] < -0.2
    assert np.all(m.value(CENTRE + 0.5 * RADIUS * fibonacci_sphere(50)) < 0)
    assert np.all(m.value(CENTRE + 1.5 * RADIUS * fibonacci_sphere(50)) > 0)
    q = CENTRE + RADIUS * fibonacci_sphere(97)  # not the training directions
    normals, norms = m.normal(q)
    radial = (q - CENTRE) / RADIUS
    assert np.all(np.einsum("ij,ij->i", normals, radial) > 0.99)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert np.all(norms > 0)
    # gradient is per metre: compare with a central difference of value()
    h = 1e-6
    fd = np.stack([(m.value(q + h * e) - m.value(q - h * e)) / (2 * h) for e in np.eye(3)], 1)
    np.testing.assert_allclose(m.gradient(q), fd, rtol=1e-5, atol=1e-4)
    mean, var = m.value_and_variance(q)
    np.testing.assert_allclose(mean, m.value(q))
    np.testing.assert_allclose(var, m.variance(q))
    assert np.all(var > 0) and np.all(var < 0.05)


def test_fit_builds_frame_priors_and_labels(sphere_model):
    m = sphere_model
    p = GPParams.paper()
    np.testing.assert_allclose(m.frame_.centre, CENTRE, atol=1e-4)
    assert m.frame_.scale == pytest.approx(RADIUS, rel=1e-3)
    assert m.counts_() == {"camera": 400, "touch": 0, "free": 0, "prior": 15, "normal": 0,
                           "inside": 0}
    assert m.n_points_ == 415
    prior = m.sources_ == SOURCES.index("prior")
    np.testing.assert_allclose(m.gp_.X_[prior], prior_sphere_points(p))
    np.testing.assert_allclose(np.linalg.norm(m.gp_.X_[prior], axis=1), p.prior_radius)
    np.testing.assert_array_equal(m.gp_.y_[prior], p.prior_label)
    np.testing.assert_array_equal(m.gp_.y_[~prior], 0.0)
    np.testing.assert_array_equal(m.gp_.noise_, p.noise_camera)
    np.testing.assert_allclose(m.surface_points_, sphere())
    # R is at least the span of the training points (prior sphere: ~4 > the paper's 2).
    span = np.max(np.linalg.norm(m.gp_.X_[:, None] - m.gp_.X_[None], axis=2))
    assert span > p.R
    assert m.gp_.kernel_.R == pytest.approx(p.R_span_factor * span)


def test_centroid_prior_and_paper_R():
    p = GPParams(centroid_prior=True)
    m = ShapeModel(p).fit(sphere(100))
    assert m.counts_()["prior"] == 16
    assert m.gp_.y_[-1] == p.centroid_label
    np.testing.assert_array_equal(m.gp_.X_[-1], 0.0)
    assert m.value(CENTRE)[0] < -0.5
    fixed = {"hyperparameters": "fixed"}  # the given R and length-scale, not estimates
    assert ShapeModel(GPParams(R=7.0, **fixed)).fit(sphere(50)).gp_.kernel_.R == 7.0
    se = ShapeModel(GPParams(kernel="squared_exponential", length_scale=0.6, **fixed)).fit(
        sphere(100))
    assert se.gp_.kernel_.length_scale == 0.6
    assert se.value(CENTRE)[0] < 0 < se.value(CENTRE + np.array([2 * RADIUS, 0, 0]))[0]


def split_sphere(n=600):
    d = fibonacci_sphere(n)
    top = d[:, 2] > 0
    return CENTRE + RADIUS * d[top], CENTRE + RADIUS * d[~top]


def test_frame_is_fixed_after_add_surface():
    top, bottom = split_sphere()
    m = ShapeModel().fit(top, "camera")
    frame = m.frame_
    before = m.value(top)
    added = m.add_surface(bottom[::3], "touch")
    assert added == len(bottom[::3])
    assert m.frame_ is frame
    assert m.counts_()["touch"] == added
    after = m.value(top)
    assert np.abs(after).max() < 0.01 and np.abs(before).max() < 0.01
    assert np.abs(m.value(bottom[::3])).max() < 0.01
    np.testing.assert_allclose(m.gp_.X_[-added:], frame.to_normalised(bottom[::3]))


def test_add_surface_equals_fitting_all_at_once(rng):
    top, bottom = split_sphere()
    params = GPParams(R=6.0)  # a fixed R, larger than any span, so both models share a kernel
    inc = ShapeModel(params).fit(top, "camera")
    inc.add_surface(bottom[:40], "camera")
    inc.add_surface(bottom[40:41], "camera")
    inc.add_surface(bottom[41:], "camera")
    batch = ShapeModel(params).fit(np.vstack([top, bottom]), "camera", frame=inc.frame_)
    assert batch.frame_ == inc.frame_
    assert batch.gp_.kernel_ == inc.gp_.kernel_
    q = CENTRE + rng.uniform(-2, 2, size=(200, 3)) * RADIUS
    for a, b in zip(inc.value_and_variance(q), batch.value_and_variance(q), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(inc.gradient(q), batch.gradient(q), rtol=1e-8, atol=1e-8)


def test_free_space_labels_come_from_clearance_and_are_capped():
    p = GPParams(free_space_label="clearance")
    m = ShapeModel(p).fit(sphere(200))
    s = m.frame_.scale
    pts = CENTRE + np.array([[1.2, 0, 0], [0, 1.35, 0], [0, 0, 1.45]]) * RADIUS
    true_distance = np.linalg.norm(pts - CENTRE, axis=1) - RADIUS
    clearance = np.array([0.004, 0.02, 0.5])  # metres; deliberately not the true distance
    assert not np.allclose(clearance, true_distance)
    before = m.value(pts)
    assert m.add_free_space(pts, clearance) == 3
    labels = m.gp_.y_[-3:]
    np.testing.assert_allclose(labels, np.minimum(clearance / s, p.free_space_cap))
    assert labels[2] == p.free_space_cap  # capped
    assert labels[0] < p.free_space_cap
    assert m.counts_()["free"] == 3
    np.testing.assert_array_equal(m.gp_.noise_[-3:], p.noise_free)
    assert m.value(pts)[0] < before[0]  # pulled towards its (small) clearance label
    fixed = ShapeModel(GPParams(free_space_label="fixed", free_space_fixed_m=0.006))
    fixed.fit(sphere(200))
    fixed.add_free_space(pts, clearance)
    np.testing.assert_allclose(fixed.gp_.y_[-3:], min(0.006 / fixed.frame_.scale, 0.2))
    matched = ShapeModel(GPParams(free_space_label="matched")).fit(sphere(200))
    g = np.linalg.norm(matched.gp_.gradient(matched.frame_.to_normalised(pts)), axis=1)
    matched.add_free_space(pts, clearance)
    np.testing.assert_allclose(matched.gp_.y_[-3:],
                               np.minimum(clearance / s, p.free_space_cap) * g)
    with pytest.raises(ValueError, match="clearance"):
        m.add_free_space(pts, clearance[:2])
    with pytest.raises(ValueError, match="clearance"):
        m.add_free_space(pts, -clearance)


def test_free_space_far_from_the_object_is_ignored():
    m = ShapeModel(GPParams(free_space_label="clearance")).fit(sphere(200))
    r = GPParams().free_space_max_radius
    pts = CENTRE + np.array([[0.9 * r, 0, 0], [0, 1.1 * r, 0]]) * m.frame_.scale
    assert m.add_free_space(pts, [0.001, 0.001]) == 1
    np.testing.assert_allclose(m.frame_.to_metres(m.gp_.X_[-1]), pts[0])
    assert m.counts_()["free"] == 1


def test_duplicates_are_merged_with_a_warning():
    pts = sphere(300)
    cloud = np.vstack([pts, pts[:50], pts[:50] + 1e-9])
    with pytest.warns(NumericalWarning, match="merged 100 duplicate"):
        m = ShapeModel(GPParams(noise_camera=1e-8)).fit(cloud)
    assert m.counts_()["camera"] == 300
    assert m.gp_.jitter_ == 0.0
    assert np.abs(m.value(pts)).max() < 1e-3
    with pytest.warns(NumericalWarning, match="merged 2 duplicate"):
        new = pts[:1] + np.array([0.02, 0, 0])
        added = m.add_surface(np.vstack([pts[:1], new, new]))
    assert added == 1
    assert m.n_points_ == 316
    # merge_distance = 0 keeps duplicates (and the noise keeps the matrix definite)
    keep = ShapeModel(GPParams(merge_distance=0.0)).fit(cloud)
    assert keep.counts_()["camera"] == 400


def test_large_cloud_is_downsampled_with_a_warning(rng):
    d = rng.normal(size=(20000, 3))
    cloud = CENTRE + RADIUS * d / np.linalg.norm(d, axis=1, keepdims=True)
    params = GPParams(max_points=600)
    with pytest.warns(NumericalWarning, match="exceeds the exact-GP cap"):
        m = ShapeModel(params).fit(cloud)
    assert 100 < m.n_points_ <= params.max_points
    q = CENTRE + RADIUS * fibonacci_sphere(50)
    assert np.abs(m.value(q)).max() < 0.05
    with pytest.raises(ValueError, match="max_points"):
        m.add_surface(CENTRE + 1.01 * RADIUS * fibonacci_sphere(200))


def test_invalid_inputs():
    with pytest.raises(ValueError, match="at least 3"):
        ShapeModel().fit(sphere(2))
    bad = sphere(20)
    bad[4, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ShapeModel().fit(bad)
    with pytest.raises(ValueError, match="fewer than 3 distinct"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericalWarning)
            ShapeModel().fit(np.vstack([sphere(2)] * 5))
    with pytest.raises(ValueError, match="source"):
        ShapeModel().fit(sphere(20), "free")
    with pytest.raises(RuntimeError, match="not fitted"):
        ShapeModel().value(CENTRE)
    m = ShapeModel().fit(sphere(20))
    with pytest.raises(ValueError, match="NaN"):
        m.add_surface([[np.nan, 0, 0]])
    with pytest.raises(ValueError, match="shape"):
        m.value(np.ones((3, 2)))
    for kwargs in ({"kernel": "rbf"}, {"max_points": 20000}, {"noise_touch": 0.0},
                   {"prior_ring_z": (1.5,)}, {"free_space_label": "true"}):
        with pytest.raises(ValueError, match="GPParams"):
            GPParams(**kwargs)
    with pytest.raises(ValueError, match="identical"):
        Frame.from_points(np.zeros((4, 3)))


def test_frame_round_trip(rng):
    f = Frame(centre=np.array([1.0, 2.0, 3.0]), scale=0.25)
    x = rng.normal(size=(10, 3))
    np.testing.assert_allclose(f.to_metres(f.to_normalised(x)), x)
    np.testing.assert_allclose(f.to_normalised(np.array([[1.25, 2, 3]])), [[1.0, 0, 0]])
    assert f.to_dict() == {"centre": [1.0, 2.0, 3.0], "scale": 0.25}


def test_renormalise_keeps_the_surface():
    top, bottom = split_sphere()
    # R fixed above the span: with the default R = span this very data set gives an indefinite
    # K after renormalising (see test_default_R_keeps_kernel_matrix_semidefinite).
    m = ShapeModel(GPParams(R=6.0, free_space_label="clearance")).fit(top, "camera")
    old_frame = m.frame_
    m.add_surface(bottom, "touch")
    free_pts = CENTRE + np.array([[0, 0, 1.4], [1.3, 0, 0]]) * RADIUS
    m.add_free_space(free_pts, [0.004, 0.006])
    counts = m.counts_()
    m.renormalise()
    assert m.frame_ != old_frame
    np.testing.assert_allclose(m.frame_.centre, np.vstack([top, bottom]).mean(axis=0))
    assert m.counts_() == counts
    assert np.abs(m.value(np.vstack([top, bottom]))).max() < 0.01
    free = m.sources_ == SOURCES.index("free")
    np.testing.assert_allclose(m.gp_.y_[free] * m.frame_.scale, [0.004, 0.006])  # metres kept
    np.testing.assert_allclose(m.frame_.to_metres(m.gp_.X_[free]), free_pts)
    assert m.value(CENTRE)[0] < 0 < m.value(CENTRE + np.array([0, 0, 2 * RADIUS]))[0]


def test_far_data_warn():
    m = ShapeModel(GPParams.paper()).fit(sphere(100))  # frame scale = RADIUS
    with pytest.warns(NumericalWarning, match="renormalise"):
        m.add_surface(CENTRE + np.array([[1.95 * RADIUS, 0, 0]]))


def test_update_beyond_kernel_support_refits_with_larger_R():
    m = ShapeModel(GPParams.paper()).fit(sphere(100))  # frame scale = RADIUS
    R0 = m.gp_.kernel_.R
    far = CENTRE + np.array([[2.5 * RADIUS, 0, 0]])  # beyond the prior sphere
    before = m.value(far)[0]
    with pytest.warns(NumericalWarning) as record:
        assert m.add_surface(far) == 1
    messages = " ".join(str(w.message) for w in record)
    assert "refitting" in messages and "renormalise" in messages
    assert m.gp_.kernel_.R > R0
    assert m.n_points_ == 116 and m.counts_()["touch"] == 1
    assert m.value(far)[0] < 0.5 * before  # pulled towards its target 0
    # The refit works (no error) but a surface point beyond the prior sphere conflicts with
    # the +1 priors: measured |f| ≤ 0.072 on the sphere with R = span (0.008 with 1.5 × span).
    assert np.abs(m.value(sphere(100))).max() < 0.1


def test_variance_is_large_where_nothing_was_observed():
    top, _ = split_sphere(800)
    m = ShapeModel().fit(top)
    d = fibonacci_sphere(300)
    seen = m.variance(CENTRE + RADIUS * d[d[:, 2] > 0.5])
    unseen = m.variance(CENTRE + RADIUS * d[d[:, 2] < -0.5])
    assert np.median(unseen) > 20 * np.median(seen)
    assert unseen.min() > seen.max()


def test_gp_is_an_exact_gp_in_the_normalised_frame(sphere_model):
    """value() is the ExactGP mean at the normalised point (reference: the same GP refitted)."""
    m = sphere_model
    ref = ExactGP(m.gp_.kernel_).fit(m.gp_.X_, m.gp_.y_, m.gp_.noise_)
    q = CENTRE + RADIUS * 1.3 * fibonacci_sphere(20)
    np.testing.assert_allclose(m.value(q), ref.predict(m.frame_.to_normalised(q), False),
                               rtol=1e-10, atol=1e-12)


@pytest.mark.xfail(strict=True, reason="known issue: the default R = span (R_span_factor = 1)"
                   " is not positive definite once free-space points are added (10/10 seeds "
                   "fail; R_span_factor 1.25 or 1.5: 0/10)")
def test_default_R_copes_with_free_space_points():
    rng = np.random.default_rng(0)
    # Measured with the original's values (frame = the cloud's radius, noise 0.05).
    m = ShapeModel(GPParams.paper()).fit(sphere(400))
    dirs = rng.normal(size=(10, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    free = CENTRE + RADIUS * dirs * rng.uniform(1.1, 1.5, size=(10, 1))  # inside max radius
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        m.add_free_space(free, rng.uniform(0.001, 0.01, size=10))
    # For a positive semi-definite kernel the mean at the training points shrinks the
    # targets, ‖f(X)‖ ≤ ‖y‖; an eigenvalue of K just above −noise amplifies instead.
    f = m.gp_.predict(m.gp_.X_, return_variance=False)
    assert np.linalg.norm(f) <= np.linalg.norm(m.gp_.y_)
    assert np.abs(m.value(sphere(400))).max() < 0.05


# --------------------------------------------------------------------------- hyperparameters
def test_ml_hyperparameters_maximise_the_likelihood_within_their_bounds():
    from gpatlas.gp.hyper import MarginalLikelihood

    pts = sphere(300)
    pts += np.random.default_rng(0).normal(scale=5e-4, size=pts.shape)
    p = GPParams()  # the default preset's: "ml"
    m = ShapeModel(p).fit(pts)
    h = m.hyperparameters_
    assert h["mode"] == "ml" and h["estimates"] == 1 and h["status"] in ("converged",
                                                                          "iterations")
    span = np.max(np.linalg.norm(m.gp_.X_[:, None] - m.gp_.X_[None], axis=2))
    assert p.R_span_factor * span * (1 - 1e-9) <= m.gp_.kernel_.R
    assert m.gp_.kernel_.R <= p.R_max_span_factor * span * (1 + 1e-9)
    assert p.noise_camera <= h["noise_camera"] <= p.noise_ratio_max
    # the amplitude is the closed-form maximum: yᵀ(k + Σ)⁻¹y / n
    assert m.gp_.amplitude_ == pytest.approx(float(m.gp_.y_ @ m.gp_.alpha_) / m.gp_.n_)
    # ... and the estimate beats the start values (the fixed model) in likelihood
    fixed = ShapeModel(p.with_(hyperparameters="fixed")).fit(pts)
    lik = MarginalLikelihood(fixed.gp_.X_, fixed.gp_.y_, fixed.sources_, "thin_plate",
                             {0: p.noise_camera, 3: p.noise_prior}, learn=(0,))
    start = lik.profile(np.log([fixed.gp_.kernel_.R, p.noise_camera]))[1]
    assert h["log_likelihood"] >= start
    # the variance scales with the amplitude; the mean does not depend on it
    q = CENTRE + np.array([[0.0, 0.0, RADIUS], [RADIUS, 0, 0]])
    np.testing.assert_allclose(m.variance(q), m.gp_.amplitude_ * (
        m.gp_.kernel_.prior_variance - np.sum(np.linalg.solve(
            np.linalg.cholesky(m.gp_.kernel_(m.gp_.X_, m.gp_.X_) + np.diag(m.gp_.noise_)),
            m.gp_.kernel_(m.gp_.X_, m.frame_.to_normalised(q))) ** 2, axis=0)), rtol=1e-8)


def test_ml_re_estimates_every_few_updates_and_the_amplitude_after_each():
    p = GPParams(hyper_every=2, amplitude="likelihood")
    m = ShapeModel(p).fit(sphere(200))
    a0 = m.gp_.amplitude_
    m.add_surface(CENTRE + RADIUS * np.array([[0.0, 0.0, -1.0]]))
    assert m.hyperparameters_["estimates"] == 1 and m.gp_.amplitude_ != a0
    assert m.gp_.amplitude_ == pytest.approx(float(m.gp_.y_ @ m.gp_.alpha_) / m.gp_.n_)
    m.add_surface(CENTRE + RADIUS * np.array([[0.0, -1.0, 0.0]]))
    assert m.hyperparameters_["estimates"] == 2


def test_touches_that_contradict_the_camera_are_not_explained_away_as_noise():
    # The upper half seen; touches on the lower half of a sphere 30 % larger: the camera's
    # surface is wrong there, and the touches say so.
    d = fibonacci_sphere(400)
    cap = CENTRE + RADIUS * d[d[:, 2] > 0.2]
    below = fibonacci_sphere(60)
    touches = CENTRE + 1.3 * RADIUS * below[below[:, 2] < -0.3][:12]
    estimates = {}
    for bound in (GPParams().noise_touch_max, 1.0):
        m = ShapeModel(GPParams(hyper_every=len(touches), noise_touch_max=bound)).fit(cap)
        for t in touches:
            m.add_surface(t[None])
        assert m.hyperparameters_["estimates"] == 2
        estimates[bound] = m.hyperparameters_["noise_touch"]
        assert GPParams().noise_touch <= estimates[bound] <= bound * (1 + 1e-9)
        if bound < 1.0:  # the touches still count: the surface passes near them
            f = m.value(touches)
            g = np.linalg.norm(m.gradient(touches), axis=1)
            assert np.max(np.abs(f) / g) < 0.005
    assert estimates[1.0] > 10 * estimates[GPParams().noise_touch_max]  # the failure it stops


def test_fixed_hyperparameters_are_the_original():
    m = ShapeModel(GPParams.paper()).fit(sphere(100))
    assert m.gp_.amplitude_ == 1.0 and m.hyperparameters_ == {
        "mode": "fixed", "estimates": 0, "amplitude": 1.0, "amplitude_source": "fixed"}


def _touch_residual(model, point) -> float:
    """a μ²/σ_f² at one new contact, computed from the public queries (the amplitude that
    would make its z = μ/σ_f standard normal)."""
    mean, var = model.value_and_variance(point[None])
    return float(model.gp_.amplitude_ * mean[0] ** 2 / var[0])


def test_the_touches_amplitude_is_the_mean_of_their_residuals_before_each_touch():
    # Seen from above; touches on a sphere 10 % larger below: each is a surprise the
    # likelihood's amplitude does not answer for.
    d = fibonacci_sphere(300)
    cap = CENTRE + RADIUS * d[d[:, 2] > 0.2]
    below = fibonacci_sphere(40)
    touches = CENTRE + 1.1 * RADIUS * below[below[:, 2] < -0.2][:6]
    p = GPParams(amplitude="touches", amplitude_min_touches=3, amplitude_prior_touches=0,
                 hyper_every=100)
    m = ShapeModel(p).fit(cap)
    ml = ShapeModel(p.with_(amplitude="likelihood")).fit(cap)
    expected = []
    for i, t in enumerate(touches):
        expected.append(_touch_residual(m, t))
        m.add_surface(t[None])
        ml.add_surface(t[None])
        if i + 1 < 3:  # too few touches yet: the likelihood's
            assert m.hyperparameters_["amplitude_source"] == "likelihood"
            assert m.gp_.amplitude_ == pytest.approx(ml.gp_.amplitude_, rel=1e-9)
        else:
            assert m.hyperparameters_["amplitude_source"] == "touches"
            assert m.gp_.amplitude_ == pytest.approx(np.mean(expected), rel=1e-9)
    # only σ changes: the mean is the likelihood model's
    q = CENTRE + RADIUS * fibonacci_sphere(20)
    np.testing.assert_allclose(m.value(q), ml.value(q), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(m.variance(q) / ml.variance(q),
                               m.gp_.amplitude_ / ml.gp_.amplitude_, rtol=1e-9)
    # the surprises widen σ beyond the likelihood's
    assert m.gp_.amplitude_ > ml.gp_.amplitude_


def test_the_touches_amplitude_is_shrunk_toward_the_likelihoods_by_its_prior_touches():
    d = fibonacci_sphere(300)
    cap = CENTRE + RADIUS * d[d[:, 2] > 0.2]
    # touches on the seen cap: each lands near the prediction, a residual far below a_L
    other = fibonacci_sphere(37)
    touches = CENTRE + RADIUS * other[other[:, 2] > 0.5][:4]
    p = GPParams(amplitude="touches", amplitude_prior_touches=3, hyper_every=100)
    m = ShapeModel(p).fit(cap)
    ml = ShapeModel(p.with_(amplitude="likelihood")).fit(cap)
    residuals = []
    for t in touches:
        residuals.append(_touch_residual(m, t))
        m.add_surface(t[None])
        ml.add_surface(t[None])
        n, a_l = len(residuals), ml.gp_.amplitude_
        assert m.gp_.amplitude_ == pytest.approx((3 * a_l + sum(residuals)) / (3 + n),
                                                 rel=1e-9)
    # the touches' mean alone would narrow σ's variance 10-fold; with the prior's 3 touches
    # 4 touches narrow it at most 7/3-fold
    assert np.mean(residuals) < 0.1 * ml.gp_.amplitude_
    assert 3 / 7 * ml.gp_.amplitude_ <= m.gp_.amplitude_ < ml.gp_.amplitude_


def test_the_touches_amplitude_survives_renormalise_and_ignores_camera_points():
    d = fibonacci_sphere(300)
    m = ShapeModel(GPParams(amplitude="touches", amplitude_min_touches=2,
                            amplitude_prior_touches=0, hyper_every=100)
                   ).fit(CENTRE + RADIUS * d[d[:, 2] > 0.2])
    m.add_surface(CENTRE + RADIUS * d[d[:, 2] < -0.9][:5], source="camera")
    assert m.hyperparameters_["amplitude_source"] == "likelihood"  # no touch yet
    for t in CENTRE + 1.1 * RADIUS * d[d[:, 2] < -0.5][:3]:
        m.add_surface(t[None])
    before = m.gp_.amplitude_
    assert m.hyperparameters_["amplitude_source"] == "touches"
    m.renormalise()
    assert m.hyperparameters_["amplitude_source"] == "touches"
    assert m.gp_.amplitude_ == pytest.approx(before, rel=1e-12)


@pytest.mark.xfail(strict=True, reason="known issue (docs/BENCHMARKS.md, calibration): on an "
                   "ellipsoid seen from one side the estimated model is over-confident on the "
                   "unseen half (coverage ~0.72, z_rms ~3) and under-confident when seen from "
                   "everywhere (z_rms ~0.3); real camera views of household objects land near 1")
def test_calibrated_on_a_half_seen_ellipsoid():
    from gpatlas.eval.metrics import ci95_coverage

    axes = np.array([0.12, 0.08, 0.06])

    def on_ellipsoid(d):
        return d / np.linalg.norm(d / axes, axis=1)[:, None]

    rng = np.random.default_rng(0)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    d = d[d[:, 0] > -0.3][:500]
    model = ShapeModel().fit(on_ellipsoid(d) + rng.normal(scale=1e-3, size=d.shape))
    gt = on_ellipsoid(fibonacci_sphere(1500))
    f, v = model.value_and_variance(gt)
    assert 0.90 <= ci95_coverage(f, np.sqrt(v)) <= 0.98


def test_standardised_surface_value_is_the_leave_one_out_residual_of_a_touch():
    """Cross-check against the leave-one-out identity (Rasmussen & Williams eq. 5.12): with
    the point added as a touch (y = 0), its predictive mean and variance without it are
    y − α_i / [K⁻¹]_ii and 1 / [K⁻¹]_ii, K = a (κ + diag ρ) with the touch's noise."""
    top, bottom = split_sphere(300)
    model = ShapeModel().fit(top)
    gp = model.gp_
    above = CENTRE + np.array([0.0, 0.0, 1.3 * RADIUS])
    queries = np.vstack([bottom[:3], above])
    z = model.standardised_surface_value(queries)
    ratio = model.params_.noise_touch  # no touch in the model: the ratio as given
    for q, z_q in zip(model.frame_.to_normalised(queries), z, strict=True):
        X = np.vstack([gp.X_, q])
        K = gp.amplitude_ * (gp.kernel_(X, X) + np.diag(np.append(gp.noise_, ratio)))
        K_inv = np.linalg.inv(K)
        alpha = K_inv @ np.append(gp.y_, 0.0)
        loo_mean, loo_sd = -alpha[-1] / K_inv[-1, -1], 1 / np.sqrt(K_inv[-1, -1])
        assert z_q == pytest.approx(loo_mean / loo_sd, rel=1e-6)
    assert z[-1] > 0  # 1.3 radii above the seen top lies outside
    with pytest.raises(ValueError, match="source"):
        model.standardised_surface_value(queries, "free")


def test_camera_noise_in_metres_is_that_distance_along_the_normal():
    """noise_camera_m: each camera point's noise in f is σ_m ‖∇μ‖ (first order), so the noise
    the model assumes along the normal, √(a ρ) / ‖∇μ‖, is σ_m up to the last refit's change
    of ∇μ (on this clean sphere, none); the ratio is not estimated. With the ratio instead,
    the noise in metres is whatever the gradient makes of it (here 0.1 mm)."""
    top, _ = split_sphere(600)

    def assumed_noise_m(model):
        gp = model.gp_
        camera = model.sources_ == SOURCES.index("camera")
        gradient = np.linalg.norm(model.gradient(model.frame_.to_metres(gp.X_[camera])), axis=1)
        return np.sqrt(gp.amplitude_ * gp.noise_[camera]) / gradient

    one, two = (ShapeModel(GPParams(noise_camera_m=s)).fit(top) for s in (0.001, 0.002))
    for model, sigma in ((one, 0.001), (two, 0.002)):
        noise = assumed_noise_m(model)
        assert np.median(noise) == pytest.approx(sigma, rel=0.05)
        assert np.ptp(model.gp_.noise_[model.sources_ == SOURCES.index("camera")]) > 0
        assert model.hyperparameters_["noise_camera"] == GPParams().noise_camera  # not learned
    by_ratio = assumed_noise_m(ShapeModel().fit(top))
    assert not 0.0005 < np.median(by_ratio) < 0.004


def test_touch_noise_in_metres_uses_the_gradient_before_the_contact():
    top, bottom = split_sphere(400)
    model = ShapeModel(GPParams(noise_touch_m=0.0005)).fit(top)
    contact = bottom[:1]
    g = np.linalg.norm(model.gradient(contact)) * model.frame_.scale  # per normalised unit
    amplitude = model.gp_.amplitude_
    mean, var = model.value_and_variance(contact)
    z = model.standardised_surface_value(contact)  # with the noise the contact will get
    model.add_surface(contact, "touch")
    expected = (0.0005 / model.frame_.scale * g) ** 2 / amplitude
    assert model.gp_.noise_[-1] == pytest.approx(expected, rel=1e-9)
    assert z == pytest.approx(mean / np.sqrt(var + amplitude * expected), rel=1e-9)
    plain = ShapeModel().fit(top).add_surface(contact, "touch")
    assert plain == 1
    with pytest.raises(ValueError, match="noise_touch_m"):
        GPParams(noise_touch_m=-0.001)


def test_a_failed_refit_with_the_noise_in_metres_keeps_the_model(monkeypatch):
    import gpatlas.gp.shape as shape
    from gpatlas.gp.regression import NotPositiveDefiniteError

    top, _ = split_sphere(300)
    model = ShapeModel(GPParams(noise_camera_m=0.001)).fit(top)
    gp, noise = model.gp_, model.gp_.noise_.copy()

    class Failing(ExactGP):
        def fit(self, *args, **kwargs):
            raise NotPositiveDefiniteError("forced")

    monkeypatch.setattr(shape, "ExactGP", Failing)
    with pytest.warns(NumericalWarning, match="noise in metres failed"):
        model._apply_metres_noise(passes=1)
    assert model.gp_ is gp
    np.testing.assert_array_equal(model._noise_all(), noise)
