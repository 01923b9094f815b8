"""Verification touches (StopCriteria.verify_touches): grazing pokes that test the band's
claim before a tolerance stop."""

from __future__ import annotations

import numpy as np
import pytest
from analytic_sphere import SpherePoke, sphere_cap

from gpatlas.actions import Observation, Poke
from gpatlas.explore.loop import VERIFY, Explorer, StopCriteria
from gpatlas.explore.strategies import MaxVariance
from gpatlas.explore.verify import grazing_poke, verification_error_m, verification_surface
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.shape import ShapeModel

CENTRE = np.array([0.3, -0.1, 0.2])
RADIUS = 0.05
TOLERANCE = 0.01


@pytest.fixture(scope="module")
def sphere():
    """A well-seen 5 cm sphere's model and its verification surface."""
    model = ShapeModel().fit(CENTRE + RADIUS * fibonacci_sphere(600))
    return model, verification_surface(model)


def test_a_grazing_poke_runs_tangent_to_the_predicted_surface_a_tolerance_outside(sphere):
    model, surface = sphere
    rng = np.random.default_rng(1)
    pokes = [grazing_poke(model, surface, TOLERANCE, rng) for _ in range(30)]
    radial = np.array([p.target - CENTRE for p in pokes])
    r = np.linalg.norm(radial, axis=1)
    np.testing.assert_allclose(r, RADIUS + TOLERANCE, atol=1e-3)
    cosines = np.abs(np.sum(radial / r[:, None] * [p.direction for p in pokes], axis=1))
    assert np.max(cosines) < np.sin(np.radians(3))
    # uniform over the surface and over the tangent directions: no preferred side or heading
    assert np.abs(np.mean(radial / r[:, None], axis=0)).max() < 0.4
    assert np.abs(np.mean([p.direction for p in pokes], axis=0)).max() < 0.4


def test_far_fraction_draws_the_lines_beside_the_part_the_data_do_not_show():
    """A sphere seen on its upper cap only: with a tenth of the surface farthest from the data
    every line starts on the unseen lower side, without it about as often above as below."""
    model = ShapeModel().fit(sphere_cap(400, 0.0, CENTRE, RADIUS))
    surface = verification_surface(model)
    rng = np.random.default_rng(2)
    far = np.array([grazing_poke(model, surface, TOLERANCE, rng, 0.1).target
                    for _ in range(20)])
    anywhere = np.array([grazing_poke(model, surface, TOLERANCE, rng).target
                         for _ in range(40)])
    assert np.all(far[:, 2] < CENTRE[2] - 0.3 * RADIUS)
    assert 0.2 < np.mean(anywhere[:, 2] < CENTRE[2]) < 0.8


def test_the_verification_error_is_the_farthest_contact_from_the_prediction(sphere):
    _, surface = sphere
    d = fibonacci_sphere(10)
    on = CENTRE + RADIUS * d
    off = CENTRE + (RADIUS + 0.015) * d[:3]
    assert verification_error_m(surface, on) < 1.5e-3
    assert verification_error_m(surface, np.vstack([on, off])) == pytest.approx(
        0.015, abs=1.5e-3)
    assert verification_error_m(surface, np.zeros((0, 3))) == 0.0


def test_on_a_thin_plate_the_lines_cover_it_and_a_far_contact_reads_far():
    """A 20 × 20 × 1 cm plate: the band check's grid (1.7 cm cells here) has no vertex on
    it at all, and its first-order distance |μ| / ‖∇μ‖ reads 4 cm beyond the edge as 2 cm;
    on the result surface the lines start all over the plate and that contact reads 4 cm."""
    rng = np.random.default_rng(3)
    top = np.column_stack([rng.uniform(-0.1, 0.1, (2, 800)).T, np.full(800, 0.005)])
    plate = np.vstack([top, top * [1, 1, -1]])
    model = ShapeModel().fit(plate)
    surface = verification_surface(model)
    starts = np.array([grazing_poke(model, surface, TOLERANCE, rng).target
                       for _ in range(60)])
    assert np.ptp(starts[:, 0]) > 0.15 and np.ptp(starts[:, 1]) > 0.15
    beyond = np.array([[0.14, 0.0, 0.0]])
    assert verification_error_m(surface, beyond) == pytest.approx(0.04, abs=4e-3)


def explorer(verify, probe_radius=RADIUS, log=None, max_touches=6, **criteria):
    """The camera's upper cap of the 5 cm sphere: at 1 cm its band is within the tolerance at
    once (test_loop), so the first proposal is the first verification touch. Two touches in a
    row without contact would stop a run, but verification touches do not count. ``verify``
    None: StopCriteria's default count; ``criteria``: other StopCriteria values."""
    counts = {} if verify is None else {"verify_touches": verify}
    stop = StopCriteria(tolerance_m=TOLERANCE, max_touches=max_touches,
                        max_consecutive_failures=2, **counts, **criteria)
    ex = Explorer(MaxVariance(resolution=24), stop=stop, rng=0).start(
        sphere_cap(400, 0.0, CENTRE, RADIUS), log=log)
    return ex, SpherePoke(CENTRE, probe_radius)


def test_verification_touches_that_meet_nothing_let_the_run_stop():
    ex, probe = explorer(verify=3)
    res = ex.run(probe)
    assert res.converged and res.touches == 3
    assert [r.plan_status for r in res.records] == [VERIFY] * 3
    assert [r.extra["verification"] for r in res.records] == [1, 2, 3]
    assert all(r.extra["verification_passed"] for r in res.records)
    assert all(r.observation.n_contacts == 0 for r in res.records)
    assert (res.verification_touches, res.verification_failures) == (3, 0)
    # without them the same run stops at once
    assert explorer(verify=0)[0].run(probe).touches == 0


def test_a_tolerance_stop_is_verified_by_default():
    ex, probe = explorer(verify=None, max_touches=30)
    res = ex.run(probe)
    assert ex.stop_.verify_touches > 0
    assert res.converged and res.touches == res.verification_touches == ex.stop_.verify_touches


def test_passing_lines_add_their_free_space_only_when_asked_to():
    """A verification touch reports free space beside the unseen lower half, where the
    model allows the surface: by default those points are learnt like any touch's free
    space; with ``verify_free_space`` False the model that stops is the one the lines
    verified."""
    below = CENTRE + (RADIUS - 0.001) * fibonacci_sphere(40)
    below = below[below[:, 2] < CENTRE[2] - 0.5 * RADIUS]
    for adds in (True, False):
        ex, _ = explorer(verify=3, verify_free_space=adds)
        n_before = ex.model_.n_points_
        f_before, var = ex.model_.value_and_variance(below)
        assert np.all(np.abs(f_before) <= 1.96 * np.sqrt(var))  # within the band
        assert isinstance(ex.propose(), Poke)
        record = ex.observe(Observation(status="no_contact", free_space=below,
                                        free_space_clearance=np.zeros(len(below))))
        assert record.plan_status == VERIFY and record.extra["verification_passed"]
        assert (record.n_points > n_before) is adds
        assert np.allclose(ex.model_.value(below), f_before) is not adds


def test_a_verification_touch_that_meets_the_object_beyond_the_tolerance_goes_on_planning():
    """The object is 2 cm larger than its view says: a grazing line 1 cm outside the
    prediction meets it 2 cm out, the round ends and the contact is learnt."""
    ex, probe = explorer(verify=3, probe_radius=RADIUS + 0.02, max_touches=4)
    n0 = ex.model_.n_points_
    res = ex.run(probe)
    first = res.records[0]
    assert first.plan_status == VERIFY and not first.extra["verification_passed"]
    assert first.extra["verification_error_m"] == pytest.approx(0.02, abs=3e-3)
    assert first.n_points > n0
    assert not res.converged and res.stop_reason == "max_touches"
    assert not any(r.extra.get("verification") == 3 for r in res.records)
    failed = [r for r in res.records if r.plan_status == VERIFY
              and not r.extra["verification_passed"]]
    assert res.verification_failures == len(failed) >= 1
    assert any(r.plan_status != VERIFY for r in res.records)


def test_a_resumed_run_continues_its_round_of_verification(tmp_path):
    whole, probe = explorer(verify=3)
    expected = whole.run(probe)
    ex, _ = explorer(verify=3, log=tmp_path / "session.sqlite")
    ex.observe(probe.execute(ex.propose()))
    ex.close()
    resumed = Explorer.resume(tmp_path / "session.sqlite", MaxVariance(resolution=24))
    try:
        res = resumed.run(probe)
    finally:
        resumed.close()
    assert res.converged and res.touches == 3
    assert [r.extra["verification"] for r in res.records] == [1, 2, 3]
    assert [r.action for r in res.records] == [r.action for r in expected.records]


def test_a_variance_target_goal_stops_without_verification():
    stop = StopCriteria(tolerance_m=None, variance_target=10.0, verify_touches=3)
    ex = Explorer(MaxVariance(resolution=24), stop=stop, rng=0).start(
        sphere_cap(400, 0.0, CENTRE, RADIUS))
    res = ex.run(SpherePoke(CENTRE, RADIUS))
    assert res.converged and res.touches == 0
