"""The exploration loop: step-wise API, stop criteria, naive probes, probe failures."""

from __future__ import annotations

import numpy as np
import pytest

from gpatlas.actions import Observation, Poke, Slide, approach_directions, prediction_error_m
from gpatlas.atlas.planner import AtlasParams
from gpatlas.explore.loop import (
    ExplorationResult,
    Explorer,
    ExplorerParams,
    StopCriteria,
    TouchRecord,
)
from gpatlas.explore.strategies import AtlasPoke, MaxVariance, Proposal
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.shape import SOURCES, GPParams

RADIUS = 0.05
CENTRE = np.array([0.3, -0.1, 0.2])


class SphereProbe:
    """An analytic ray-sphere probe (independent of gpatlas.sim)."""

    name = "analytic-sphere"

    def __init__(self, centre=CENTRE, radius=RADIUS, approach=0.05, travel=0.2):
        self.centre, self.radius, self.approach, self.travel = centre, radius, approach, travel
        self.calls = 0

    def _hit(self, target, d):
        start = target - self.approach * d
        oc = start - self.centre
        b = oc @ d
        disc = b * b - (oc @ oc - self.radius**2)
        if disc < 0:
            return None
        t = -b - np.sqrt(disc)
        return start + t * d if 0 <= t <= self.travel else None

    def execute(self, action):
        self.calls += 1
        if isinstance(action, Poke):
            pts, dirs = action.target[None], action.direction[None]
        else:
            pts, dirs = action.waypoints, action.directions
        hits = [h for p, d in zip(pts, dirs, strict=True) if (h := self._hit(p, d)) is not None]
        if not hits:
            return Observation(status="no_contact")
        return Observation(contacts=np.array(hits))


def cap_cloud(n=120, seed=0):
    """Points on the upper half of the sphere (the camera's view)."""
    d = fibonacci_sphere(2 * n)
    d = d[d[:, 2] > 0.0]
    return CENTRE + RADIUS * d


def fast_strategy():
    return MaxVariance(resolution=24)


def v_max_stop(**kw) -> StopCriteria:
    """The V_max goal: these tests are about the loop, and on the cap below the default 5 mm
    tolerance is met at the camera view (the band check finds the whole sphere within it)."""
    return StopCriteria(tolerance_m=None, **kw)


class ScriptedStrategy:
    """Returns pre-scripted proposals (records the variance targets it was asked for)."""

    name = "scripted"

    def __init__(self, script):
        self.script = list(script)
        self.targets = []

    def propose(self, model, rng, goal):
        self.targets.append(goal.variance_target)
        rng.random()  # a real strategy draws
        return self.script.pop(0)(goal.variance_target)


def poke_at_top(_target=None):
    return Proposal(Poke(CENTRE + np.array([0, 0, RADIUS]), [0, 0, -1.0]), False, 0.5)


# ------------------------------------------------------------------ step-wise API
def test_step_wise_api_propose_observe():
    explorer = Explorer(fast_strategy(), stop=v_max_stop(max_touches=3), rng=1).start(
        cap_cloud())
    probe = SphereProbe()
    n0 = explorer.model_.n_points_
    action = explorer.propose()
    assert isinstance(action, Poke | Slide)
    assert explorer.propose() is action  # pending until observed
    record = explorer.observe(probe.execute(action))
    assert record.index == 0 and record.action == action.to_dict()
    assert record.observation.n_contacts == 1
    assert explorer.model_.n_points_ == n0 + 1 == record.n_points
    with pytest.raises(RuntimeError, match="without a pending action"):
        explorer.observe(Observation(status="no_contact"))
    explorer.propose()
    with pytest.raises(TypeError, match="needs an Observation"):
        explorer.observe({"contacts": []})
    while (a := explorer.propose()) is not None:
        explorer.observe(probe.execute(a))
    res = explorer.result()
    assert res.touches == 3 and res.stop_reason == "max_touches" and not res.converged
    assert res.contacts == sum(r.observation.n_contacts for r in res.records) == 3
    assert [r.index for r in res.records] == [0, 1, 2]


def test_run_is_the_step_wise_loop():
    probe = SphereProbe()
    a = Explorer(fast_strategy(), stop=v_max_stop(max_touches=4), rng=5).start(cap_cloud())
    seen = []
    res = a.run(probe, callback=lambda ex, rec: seen.append(rec.index))
    b = Explorer(fast_strategy(), stop=v_max_stop(max_touches=4), rng=5).start(cap_cloud())
    while (action := b.propose()) is not None:
        b.observe(probe.execute(action))
    assert seen == [0, 1, 2, 3]
    assert [r.action for r in res.records] == [r.action for r in b.records_]
    q = CENTRE + 0.07 * fibonacci_sphere(50)
    np.testing.assert_array_equal(a.model_.value(q), b.model_.value(q))


# ------------------------------------------------------------------ stop criteria
def test_stop_criteria_validation():
    with pytest.raises(ValueError, match="max_touches"):
        StopCriteria(max_touches=-1)
    with pytest.raises(ValueError, match="variance_target"):
        StopCriteria(variance_target=0)
    with pytest.raises(ValueError, match="planner_retries"):
        ExplorerParams(planner_retries=-1)
    with pytest.raises(ValueError, match="contradiction_depth"):
        ExplorerParams(contradiction_depth=0)


class OffsetProbe:
    """Touches each poke at a scripted depth beyond its target along its approach (None: no
    contact), so that the prediction error is known exactly."""

    name = "offset"

    def __init__(self, offsets):
        self.offsets = list(offsets)

    def execute(self, poke):
        offset = self.offsets.pop(0)
        if offset is None:
            return Observation(status="no_contact")
        return Observation(contacts=(poke.target + offset * poke.direction)[None])


def test_prediction_error_is_the_contacts_distance_from_the_planned_path():
    poke = Poke(CENTRE, [0.0, 0.0, -1.0])
    hit = Observation(contacts=CENTRE + np.array([[0.0, 0.0, -0.004]]))
    assert prediction_error_m(poke, hit) == pytest.approx(0.004)
    assert prediction_error_m(poke, Observation(status="no_contact")) is None
    slide = Slide(CENTRE + np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]]), [[0.0, 0.0, -1.0]] * 2)
    contacts = CENTRE + np.array([[0.01, 0.0, 0.001], [0.03, 0.0, 0.0]])  # beside; past the end
    assert prediction_error_m(slide, Observation(contacts=contacts)) == pytest.approx(0.01)


def test_approach_directions_are_the_poke_s_or_the_nearest_waypoint_s():
    contacts = CENTRE + np.array([[0.001, 0.0, -0.002], [0.019, 0.0, -0.001]])
    poke = Poke(CENTRE, [0.0, 0.0, -2.0])
    np.testing.assert_allclose(approach_directions(poke, contacts), [[0, 0, -1.0]] * 2)
    slide = Slide(CENTRE + np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]]),
                  [[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(approach_directions(slide, contacts),
                               [[0, 0, -1.0], [-1.0, 0, 0]])


def test_each_contact_adds_an_inside_point_behind_it():
    """ExplorerParams.inside_depth_m: the point that far behind a contact along the approach
    becomes the inequality f < 0. The contact is 2 cm above the cap's top, so the model has
    the outside there and, after the touch, the inside; rebuilding the model from the
    records makes the same rows. (hyper_every=1: the touch's update re-estimates the
    hyperparameters with the inside row in the likelihood.)"""
    explorer = Explorer(ScriptedStrategy([poke_at_top]), GPParams(hyper_every=1),
                        stop=StopCriteria(max_touches=1),
                        params=ExplorerParams(inside_depth_m=0.003), rng=0).start(cap_cloud())
    behind = CENTRE + np.array([0.0, 0.0, RADIUS + 0.02 - 0.003])
    assert explorer.model_.value(behind[None])[0] > 0
    record = explorer.run(OffsetProbe([-0.02])).records[0]
    assert record.observation.n_contacts == 1  # not refused
    model = explorer.model_
    assert model.hyperparameters_["estimates"] >= 1
    assert model.counts_()["inside"] == 1
    row = model.sources_ == SOURCES.index("inside")
    np.testing.assert_allclose(model.frame_.to_metres(model.gp_.X_[row])[0], behind,
                               atol=1e-12)
    assert model.value(behind[None])[0] < 0
    X, y = model.gp_.X_.copy(), model.gp_.y_.copy()
    explorer._rebuild_model()
    np.testing.assert_array_equal(explorer.model_.gp_.X_, X)
    np.testing.assert_array_equal(explorer.model_.gp_.y_, y)


@pytest.mark.filterwarnings("ignore:merged")  # the same target each time
def test_every_planned_touch_records_its_prediction_error():
    offsets = [0.001, None, 0.004]
    explorer = Explorer(ScriptedStrategy([poke_at_top] * 3), stop=StopCriteria(max_touches=3),
                        rng=0).start(cap_cloud())
    result = explorer.run(OffsetProbe(offsets))
    errors = [r.extra["prediction_error_m"] for r in result.records]
    assert errors == [None if o is None else pytest.approx(o) for o in offsets]


@pytest.mark.filterwarnings("ignore:merged")  # the same target each time
def test_every_touch_records_how_many_sigmas_its_contact_lay_from_the_prediction():
    """contact_z_rms is the model's own standardised value at the contact, taken before the
    update (after it, the contact is data and its z changes); touch_z_rms is their RMS."""
    offsets = [-0.02, None, 0.004]
    explorer = Explorer(ScriptedStrategy([poke_at_top] * 3), stop=StopCriteria(max_touches=3),
                        rng=0).start(cap_cloud())
    probe = OffsetProbe(offsets)
    expected = []
    while (action := explorer.propose()) is not None:
        obs = probe.execute(action)
        before = explorer.model_.standardised_surface_value(obs.contacts) \
            if obs.n_contacts else None
        record = explorer.observe(obs)
        z = record.extra["contact_z_rms"]
        if before is None:
            assert z is None
            continue
        assert z == pytest.approx(abs(before[0]), rel=1e-9)
        # the update changes it (so the record could not be the value after it)
        after = explorer.model_.standardised_surface_value(obs.contacts)[0]
        assert abs(after) != pytest.approx(z, rel=1e-3)
        expected.append(z)
    assert expected[0] > 1  # 2 cm above a camera-seen top: far outside its band
    assert explorer.result().touch_z_rms == pytest.approx(np.sqrt(np.mean(np.square(expected))))


def test_touch_z_rms_counts_each_touch_once():
    def record(n_contacts, z):
        obs = Observation(contacts=np.zeros((n_contacts, 3))) if n_contacts \
            else Observation(status="no_contact")
        return TouchRecord(0, {}, obs, "solution", 0.1, 0.5, 0.0, 0.0, 10,
                           extra={"contact_z_rms": z})

    def result(*records):
        return ExplorationResult("s", len(records), 0, False, "max_touches", 0.5, 0.0, 0.0, 10,
                                 records)

    # a slide's three contacts at z 1 and a poke's at z 3: √((1² + 3²) / 2); no contact: none
    assert result(record(3, 1.0), record(1, 3.0), record(0, None)).touch_z_rms == \
        pytest.approx(np.sqrt(5.0))
    assert np.isnan(result(record(0, None)).touch_z_rms)


def test_variance_target_schedule():
    s = StopCriteria(variance_target=0.1, schedule_start=0.5, schedule_step=0.1)
    np.testing.assert_allclose(s.targets(), [0.5, 0.4, 0.3, 0.2, 0.1])
    assert StopCriteria(variance_target=0.1).targets() == [0.1]
    assert StopCriteria(variance_target=0.3, schedule_start=0.2).targets() == [0.3]
    np.testing.assert_allclose(
        StopCriteria(variance_target=0.1, schedule_start=0.35, schedule_step=0.1).targets(),
        [0.35, 0.25, 0.15, 0.1])


def test_explorer_lowers_the_target_when_the_strategy_converges():
    def converged(t):
        return Proposal(None, True, t / 2, status="converged")

    strategy = ScriptedStrategy([converged, converged, poke_at_top, converged, converged])
    stop = v_max_stop(variance_target=0.1, schedule_start=0.3, schedule_step=0.1)
    explorer = Explorer(strategy, stop=stop, rng=0).start(cap_cloud())
    action = explorer.propose()
    assert action is not None
    np.testing.assert_allclose(strategy.targets, [0.3, 0.2, 0.1])
    record = explorer.observe(SphereProbe().execute(action))
    assert record.variance_target == pytest.approx(0.1)
    assert explorer.propose() is None and explorer.stop_reason_ == "converged"
    assert explorer.result().converged


def test_consecutive_failures_stop_and_reset():
    class Misses:
        name = "misses"

        def __init__(self, pattern):
            self.pattern, self.i = pattern, 0

        def execute(self, action):
            hit = self.pattern[self.i % len(self.pattern)]
            self.i += 1
            return SphereProbe().execute(action) if hit else Observation(status="no_contact")

    stop = v_max_stop(max_touches=20, max_consecutive_failures=3)
    # two misses, a hit, then misses only: stops after the 3rd miss in a row (touch 6)
    res = Explorer(fast_strategy(), stop=stop, rng=0).start(cap_cloud()).run(
        Misses([0, 0, 1, 0, 0, 0, 0, 0]))
    assert res.stop_reason == "consecutive_failures"
    assert res.touches == 6
    assert [r.observation.status for r in res.records] == ["no_contact"] * 2 + ["contact"] + \
        ["no_contact"] * 3


def test_the_band_is_checked_every_band_every_touches_and_stops_the_run(monkeypatch):
    """StopCriteria.band_every: before every k-th proposal the band is checked whatever the
    strategy still finds; the first check that finds it within τ ends the run, converged."""
    import gpatlas.explore.loop as loop

    class Check:
        def __init__(self, within):
            self._within = within

        def within(self, tolerance_m):
            assert tolerance_m == 0.005
            return self._within

    checked_at = []

    def band_check(model):
        checked_at.append(len(explorer.records_))
        return Check(len(checked_at) == 3)

    monkeypatch.setattr(loop, "band_check", band_check)
    for every, expected, touches in ((5, [0, 5, 10], 10), (0, [], 12)):
        checked_at.clear()
        explorer = Explorer(ScriptedStrategy([poke_at_top] * 12),
                            stop=StopCriteria(tolerance_m=0.005, band_every=every,
                                              verify_touches=0, max_touches=12),
                            rng=0).start(cap_cloud())
        res = explorer.run(SphereProbe())
        assert checked_at == expected
        assert res.touches == touches
        assert res.converged == (every > 0)
        assert res.stop_reason == ("converged" if every else "max_touches")


def test_a_band_within_the_tolerance_stops_a_strategy_that_still_has_targets():
    """The real check: the camera's cap of a 5 cm sphere leaves the whole band within 1 cm
    (7.5 mm), so a strategy that always pokes is stopped at once; without the scheduled
    check it runs to its budget."""
    stop = {"tolerance_m": 0.01, "max_touches": 3, "verify_touches": 0}
    for every, touches in ((1, 0), (0, 3)):
        explorer = Explorer(ScriptedStrategy([poke_at_top] * 3),
                            stop=StopCriteria(band_every=every, **stop), rng=0).start(
            cap_cloud())
        res = explorer.run(SphereProbe())
        assert (res.touches, res.converged) == (touches, every > 0)


# ------------------------------------------------------------------ naive probes
def test_naive_probes_from_an_empty_cloud():
    params = ExplorerParams(naive_probe_directions=10, min_initial_contacts=3)
    # The original's GP values: with them no later contact lands outside the initial frame.
    explorer = Explorer(fast_strategy(), GPParams.paper(), stop=StopCriteria(max_touches=5),
                        params=params, rng=0).start(None, workspace_center=CENTRE,
                                                    workspace_radius=0.15)
    assert not explorer.fitted
    probe = SphereProbe()
    first = explorer.propose()
    assert isinstance(first, Poke)
    # aimed at the workspace centre from 15 cm away
    np.testing.assert_allclose(np.linalg.norm(first.target - CENTRE), 0.15)
    np.testing.assert_allclose(first.direction, (CENTRE - first.target) / 0.15, atol=1e-12)
    res = explorer.run(probe)
    statuses = [r.plan_status for r in res.records]
    assert statuses[:3] == ["naive"] * 3 and "naive" not in statuses[3:]
    assert res.records[2].n_points > 0 and res.records[1].n_points == 0
    contacts = np.vstack([r.observation.contacts for r in res.records[:3]])
    np.testing.assert_allclose(np.linalg.norm(contacts - CENTRE, axis=1), RADIUS, atol=1e-12)
    with pytest.raises(ValueError, match="workspace_center"):
        Explorer(fast_strategy()).start(np.zeros((2, 3)))


def test_naive_probes_that_never_touch():
    params = ExplorerParams(naive_probe_directions=4)
    stop = StopCriteria(max_consecutive_failures=0)
    far_away = CENTRE + np.array([1.0, 0, 0])
    res = Explorer(fast_strategy(), stop=stop, params=params).start(
        None, workspace_center=far_away, workspace_radius=0.1).run(SphereProbe())
    assert res.touches == 4 and res.stop_reason == "no_initial_contact" and res.n_points == 0


# ------------------------------------------------------------------ probe failures
def test_a_raising_probe_is_recorded_as_error_and_the_loop_goes_on():
    class Flaky(SphereProbe):
        def execute(self, action):
            if self.calls == 1:
                self.calls += 1
                raise ConnectionError("robot controller went away")
            return super().execute(action)

    explorer = Explorer(fast_strategy(), stop=v_max_stop(max_touches=4), rng=0).start(
        cap_cloud())
    n0 = explorer.model_.n_points_
    res = explorer.run(Flaky())
    assert res.touches == 4
    bad = res.records[1].observation
    assert bad.status == "error" and "ConnectionError: robot controller went away" in bad.message
    assert res.records[1].n_points == res.records[0].n_points  # nothing added
    assert res.n_points == n0 + 3


def test_planner_failure_is_retried_then_stops():
    def failed(t):
        return Proposal(None, False, float("nan"), status="failed")

    strategy = ScriptedStrategy([failed, poke_at_top, failed, failed, failed])
    explorer = Explorer(strategy, params=ExplorerParams(planner_retries=2), rng=0).start(
        cap_cloud())
    action = explorer.propose()  # one failure, then a plan: the loop goes on
    assert action is not None and len(strategy.targets) == 2
    explorer.observe(SphereProbe().execute(action))
    assert explorer.propose() is None
    assert explorer.stop_reason_ == "planner_failed" and len(strategy.targets) == 5


def test_non_converging_projection_gives_a_status_not_an_exception():
    # one Newton step with an impossible tolerance: no root chart can be projected
    params = AtlasParams(projection={"max_iterations": 1, "tol": 1e-300},
                         limits={"max_charts": 20, "max_iterations": 20},
                         sampling={"sample_variance": "projected"})  # the old class default
    explorer = Explorer(AtlasPoke(params), params=ExplorerParams(planner_retries=1),
                        rng=0).start(cap_cloud())
    assert explorer.propose() is None
    assert explorer.stop_reason_ == "planner_failed"
    assert explorer.last_proposal_.plan.status == "failed"
    assert "projection" in explorer.last_proposal_.plan.message
    assert explorer.result().touches == 0
