"""Hard inputs: bad clouds, surprising touches, failing probes and planners, fuzzing."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
from analytic_sphere import SpherePoke, sphere_cap
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gpatlas._validate import NumericalWarning
from gpatlas.actions import Observation, Poke
from gpatlas.atlas.planner import STATUSES, AtlasParams, AtlasRRT
from gpatlas.explore.loop import Explorer, ExplorerParams, StopCriteria, TimeoutProbe
from gpatlas.explore.session import FILENAME, SessionLog
from gpatlas.explore.strategies import AtlasPoke, MaxVariance
from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.perception import io
from gpatlas.perception.clean import (
    CleanParams,
    _depth_excess,
    _inside_hull,
    clean_cloud,
    depth_excess_reference,
)
from gpatlas.sim.camera import CameraParams, DepthCamera
from gpatlas.sim.objects import builtin_objects, make_object

RADIUS = 0.05
CENTRE = np.array([0.1, 0.0, 0.2])


def cap(n=300, radius=RADIUS, centre=CENTRE):
    return sphere_cap(2 * n, 0.0, centre, radius)


class SphereWorld(SpherePoke):
    """Analytic ray-sphere probe."""

    name = "sphere-world"

    def __init__(self):
        super().__init__(CENTRE, RADIUS)


# ------------------------------------------------------------------ NaN / inf
def test_nan_or_inf_in_the_initial_cloud_is_a_clear_error():
    cloud = cap()
    cloud[[3, 7]] = [np.nan, 0, 0], [0, np.inf, 0]
    with pytest.raises(ValueError, match=r"initial cloud contains 2 point\(s\) with NaN or inf"):
        Explorer(MaxVariance()).start(cloud)


def test_clean_cloud_drops_nonfinite_points_and_reports_them():
    cloud = cap()
    cloud[[3, 7, 9]] = np.nan
    cloud[11, 2] = -np.inf
    out, report = clean_cloud(cloud)
    assert report.nonfinite == 4 and report.n_out == len(cloud) - 4 == len(out)
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(out, np.delete(cloud, [3, 7, 9, 11], axis=0))
    with pytest.raises(ValueError, match="4 of 300 points with NaN or inf"):
        clean_cloud(cloud, CleanParams(drop_nonfinite=False))
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        clean_cloud(np.zeros((4, 2)))


# ------------------------------------------------------------------ duplicates
def test_duplicates_are_merged_and_counted():
    rng = np.random.default_rng(0)
    base = cap()
    dup = base[rng.integers(0, len(base), 40)]
    cloud = np.vstack([base, dup, dup[:10] + 1e-8])  # exact and near (10 nm) duplicates
    out, report = clean_cloud(cloud)
    assert report.duplicates == 50 and len(out) == len(base)
    np.testing.assert_array_equal(out, base)  # first occurrences, input order
    # the shape model merges what it is given, with a warning, and still fits
    with pytest.warns(NumericalWarning, match="merged 40 duplicate"):
        explorer = Explorer(MaxVariance()).start(np.vstack([base, dup]))
    assert explorer.model_.counts_()["camera"] == len(base)


# ------------------------------------------------------------------ outliers
def test_far_outliers_are_rejected_and_reported():
    rng = np.random.default_rng(1)
    base = cap() + rng.normal(0, 5e-4, (300, 3))  # 0.5 mm sensor noise
    lone = CENTRE + np.array([[1.0, 0, 0], [0, -2.0, 0.5], [0.4, 0.4, 0.4], [0, 0, 0.6]])
    clump = CENTRE + np.array([0.8, 0.8, 0]) + rng.normal(0, 0.01, (20, 3))  # a wall patch
    cloud = np.vstack([base[:150], lone, base[150:], clump])
    out, report = clean_cloud(cloud)
    np.testing.assert_array_equal(out, base)  # exactly the injected points went
    assert report.isolated + report.far == 24 and report.far >= 20
    assert "rejected" in report.messages[-1]
    # why it matters: one outlier 1 m away sets the model's frame scale
    paper = GPParams.paper()  # frame scale = the cloud's largest centroid distance
    with_outliers = Explorer(MaxVariance(), paper).start(cloud).model_.frame_.scale
    cleaned = Explorer(MaxVariance(), paper).start(out).model_.frame_.scale
    assert with_outliers > 1.0 and RADIUS <= cleaned < 1.2 * RADIUS


def test_clean_camera_views_lose_no_point():
    for name in builtin_objects():
        mesh = make_object(name)
        for seed in range(2):
            cloud = DepthCamera().capture(mesh, np.random.default_rng(seed))
            _, report = clean_cloud(cloud)
            assert report.n_out == report.n_in, (name, seed, report.messages)


def test_too_many_outliers_are_kept_with_a_warning():
    base = cap(100)
    rng = np.random.default_rng(2)
    cloud = np.vstack([base, CENTRE + rng.uniform(1.0, 3.0, (30, 3))])  # 30 % of the cloud
    with pytest.warns(UserWarning, match="kept them all"):
        out, report = clean_cloud(cloud)
    assert len(out) == len(cloud) and report.outliers_kept >= 30


# ------------------------------------------------------------------ flying pixels
def _flying_view(name: str, seed: int, fraction: float):
    """A camera view of a built-in object with flying pixels, its eye, and each point's
    distance from the object's surface."""
    mesh = make_object(name)
    camera = DepthCamera(CameraParams(flying_pixel_fraction=fraction))
    rng = np.random.default_rng(seed)
    eye, target = camera.default_viewpoint(mesh, rng)
    view = camera.capture(mesh, rng, eye=eye, target=target)
    return view, eye, mesh.nearest.on_surface(view)[1]


def test_flying_pixels_are_rejected_with_the_viewpoint():
    # The veil behind the edges (points > 3 mm off the surface) goes; the surface's own
    # points stay, but for the last pixels of grazing surfaces.
    params = CleanParams(flying_jump_m=0.01)
    removed_bad, removed_good = [], []
    for name in ("mug", "container", "kettle"):
        view, eye, off = _flying_view(name, 0, 0.3)
        out, report = clean_cloud(view, params, viewpoint=eye)
        kept = (view[:, None, :] == out[None]).all(axis=2).any(axis=1)
        assert report.flying == len(view) - len(out) > 0 and "flying" in report.messages[-1]
        bad = off > 0.003
        removed_bad.append(np.mean(~kept[bad]))
        removed_good.append(np.mean(~kept[~bad]))
    assert min(removed_bad) > 0.6 and max(removed_good) < 0.12, (removed_bad, removed_good)


def test_the_flying_pixel_rule_matches_its_slow_twin():
    view, eye, _ = _flying_view("mug", 1, 0.5)
    fast = _depth_excess(view, eye, 8)
    np.testing.assert_allclose(fast, depth_excess_reference(view, eye, 8), atol=1e-12)


def test_the_flying_pixel_rule_needs_the_viewpoint_and_is_off_by_default():
    view, eye, _ = _flying_view("mug", 0, 0.3)
    with pytest.raises(ValueError, match="needs the camera's position: pass viewpoint"):
        clean_cloud(view, CleanParams(flying_jump_m=0.01))
    with pytest.raises(ValueError, match="viewpoint must be 3 finite coordinates"):
        clean_cloud(view, CleanParams(flying_jump_m=0.01), viewpoint=[0.0, np.nan, 1.0])
    out, report = clean_cloud(view, viewpoint=eye)  # off: the viewpoint changes nothing
    assert report.flying == 0
    np.testing.assert_array_equal(out, clean_cloud(view)[0])
    centre = view.mean(axis=0)  # not where a camera sees its view from
    with pytest.raises(ValueError, match="lies inside the cloud's convex hull"):
        clean_cloud(view, CleanParams(flying_jump_m=0.01), viewpoint=centre)


def _inside_hull_reference(pts, eye) -> bool:
    """Slow twin: ``eye`` is a convex combination of the points (a feasible linear
    programme)."""
    from scipy.optimize import linprog

    n = len(pts)
    equalities = np.vstack([pts.T, np.ones(n)])
    found = linprog(np.zeros(n), A_eq=equalities, b_eq=[*eye, 1.0], bounds=(0, None))
    return found.status == 0


@pytest.mark.parametrize("seed", range(4))
def test_the_camera_inside_the_hull_check_matches_its_slow_twin(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(40, 3)) * [1.0, 2.0, 0.5]
    eyes = rng.uniform(-2.0, 2.0, (30, 3)) * [1.0, 2.0, 0.5]
    fast = [_inside_hull(pts, e) for e in eyes]
    assert fast == [_inside_hull_reference(pts, e) for e in eyes]
    assert 0 < sum(fast) < len(eyes)  # both answers are exercised
    assert not _inside_hull(pts[:, :2] @ np.eye(2, 3), np.zeros(3))  # flat: no inside


# ------------------------------------------------------------------ units
def test_millimetres_passed_as_metres_are_detected():
    with pytest.warns(UserWarning, match="looks like millimetres"):
        out, report = clean_cloud(cap() * 1000.0)
    assert report.units_suspect and report.extent_m > 5 and len(out) == 300
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, report = clean_cloud(cap())
    assert not report.units_suspect


def test_cli_explore_cleans_the_initial_cloud(tmp_path):
    cloud = np.vstack([cap(), cap()[:5], [[np.nan, 0, 0]], CENTRE + np.array([[1.5, 0, 0]])])
    path = tmp_path / "view.xyz"
    np.savetxt(path, cloud)
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-c", "from gpatlas.cli import app; app(prog_name='gpatlas')",
         "explore", "--object", "bowl", "--initial-cloud", str(path), "--out", str(out),
         "--max-touches", "0", "--history-resolution", "0", "--resolution", "16",
         "--no-report"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    # one line, as gpatlas fit and plan say it (the same cleaning step); and one more: the
    # sphere's cap is not a view of the bowl
    line, elsewhere = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert "view.xyz: the initial view lies a median" in elsewhere
    assert "kept 300 of 307 points" in line and "dropped 1 of 307 points with NaN/inf" in line
    assert json.loads((out / "result.json").read_text())["n_initial_points"] == 300
    with SessionLog.open(out / FILENAME) as log:
        cleaning = log.meta()["run"]["initial_cloud_cleaning"]
        np.testing.assert_array_equal(log.initial_cloud(), cap())
    assert (cleaning["duplicates"], cleaning["isolated"] + cleaning["far"]) == (5, 1)


# ------------------------------------------------------------------ degenerate geometry
def test_a_single_planar_patch_gives_a_valid_model():
    rng = np.random.default_rng(3)
    plane = np.column_stack([rng.uniform(-0.05, 0.05, (200, 2)), np.zeros(200)])

    class Table:
        name = "table"

        def execute(self, action):
            p, d = action.target, action.direction
            if abs(d[2]) < 1e-9:
                return Observation(status="no_contact")
            t = -p[2] / d[2]
            return Observation(contacts=p + t * d) if abs(t) < 0.1 else Observation(
                status="no_contact")

    for strategy in (MaxVariance(resolution=24),
                     AtlasPoke(AtlasParams(limits={"max_charts": 40, "max_iterations": 200},
                                           sampling={"sample_variance": "projected"}))):
        explorer = Explorer(strategy, stop=StopCriteria(max_touches=3), rng=0).start(plane)
        f, v = explorer.model_.value_and_variance(plane)
        assert np.all(np.isfinite(f)) and np.all(np.isfinite(v))
        assert np.max(np.abs(f)) < 0.05  # the data lie on its zero level set
        q = rng.uniform(-0.1, 0.1, (100, 3))
        assert np.all(np.isfinite(explorer.model_.gradient(q)))
        result = explorer.run(Table())
        assert result.stop_reason in ("max_touches", "converged", "planner_failed",
                                      "planner_budget")


# ------------------------------------------------------------------ large clouds
def _peak_bytes(fn):
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_20000_point_cloud_is_downsampled_with_bounded_memory():
    rng = np.random.default_rng(4)
    d = rng.normal(size=(20000, 3))
    cloud = CENTRE + RADIUS * d / np.linalg.norm(d, axis=1, keepdims=True)
    with pytest.warns(UserWarning, match="20000 points exceed max_points = 3000"):
        out, report = clean_cloud(cloud)
    assert len(out) <= 3000 and report.downsampled == 20000 - len(out)
    cap_points = 1500
    models = []
    with pytest.warns(NumericalWarning, match="exceeds the exact-GP cap"):
        peak = _peak_bytes(lambda: models.append(
            ShapeModel(GPParams(max_points=cap_points)).fit(cloud)))
    assert models[0].n_points_ <= cap_points
    # the exact GP of all 20,000 points would need 3.2 GB for one matrix; the cap bounds it
    assert peak < 4 * 8 * (1.5 * cap_points) ** 2, peak / 1e6


@pytest.mark.slow
def test_a_20000_point_cloud_with_the_default_cap():
    rng = np.random.default_rng(5)
    d = rng.normal(size=(20000, 3))
    cloud = CENTRE + RADIUS * d / np.linalg.norm(d, axis=1, keepdims=True)
    with pytest.warns(NumericalWarning, match="exceeds the exact-GP cap"):
        explorer = Explorer(MaxVariance(resolution=20)).start(cloud)
    assert explorer.model_.n_points_ <= GPParams().max_points
    assert np.all(np.isfinite(explorer.model_.value(cloud[:100])))


# ------------------------------------------------------------------ surprising touches
def test_a_contact_deep_inside_the_predicted_object_is_accepted_and_flagged():
    # no inside point behind the contact: the count below is the contact's alone
    explorer = Explorer(MaxVariance(resolution=24), stop=StopCriteria(tolerance_m=None),
                        params=ExplorerParams(inside_depth_m=0.0), rng=0).start(cap())
    n0 = explorer.model_.n_points_
    down = np.array([0.0, 0.0, -1.0])
    explorer.propose()
    deep = explorer.observe(Observation(contacts=CENTRE[None]))  # the centre: 5 cm deep
    assert deep.extra["contradicts_model"]
    assert deep.extra["depth_inside_m"] > 0.2 * RADIUS
    assert explorer.model_.n_points_ == n0 + 1  # accepted ...
    gp = explorer.model_.gp_
    assert gp.noise_[gp.n_ - 1] == GPParams().noise_touch  # ... with the usual touch noise
    explorer.propose()
    near = explorer.observe(Observation(contacts=CENTRE + (RADIUS - 0.002) * -down))
    assert not near.extra["contradicts_model"]
    assert 0 <= near.extra["depth_inside_m"] < 0.005
    explorer.propose()
    miss = explorer.observe(Observation(status="no_contact"))
    assert miss.extra == {"depth_inside_m": None, "contradicts_model": False,
                          "prediction_error_m": None, "contact_z_rms": None}


# ------------------------------------------------------------------ failing probes
def test_a_probe_that_hangs_is_timed_out_and_the_loop_goes_on():
    class Hangs(SphereWorld):
        calls = 0

        def execute(self, action):
            Hangs.calls += 1
            if Hangs.calls == 2:
                time.sleep(0.6)  # the robot hangs on its second action
            return super().execute(action)

    probe = TimeoutProbe(Hangs(), timeout_s=0.2)
    assert probe.name == "sphere-world"
    explorer = Explorer(MaxVariance(resolution=24),
                        stop=StopCriteria(max_touches=4, tolerance_m=None), rng=0).start(cap())
    t0 = time.perf_counter()
    result = explorer.run(probe)
    elapsed = time.perf_counter() - t0
    statuses = [r.observation.status for r in result.records]
    assert result.touches == 4 and statuses[1] == "error"
    assert "timed out after 0.2 s (TimeoutProbe.timeout_s)" in result.records[1].observation.message
    assert statuses.count("contact") >= 2  # the loop went on
    assert elapsed < 5
    with pytest.raises(ValueError, match="timeout_s"):
        TimeoutProbe(SphereWorld(), 0).execute(Poke(CENTRE, [0, 0, -1]))


def test_timeout_probe_passes_exceptions_to_the_loop():
    class Raises:
        name = "raises"

        def execute(self, action):
            raise OSError("serial port closed")

    explorer = Explorer(MaxVariance(resolution=24),
                        stop=StopCriteria(max_touches=2, tolerance_m=None), rng=0).start(cap())
    result = explorer.run(TimeoutProbe(Raises(), timeout_s=5))
    assert [r.observation.message for r in result.records] == ["OSError: serial port closed"] * 2


# ------------------------------------------------------------------ planner trouble
def test_non_converging_projection_is_a_planner_status():
    model = ShapeModel().fit(cap())
    stuck = AtlasParams(projection={"max_iterations": 1, "tol": 1e-300},
                        limits={"max_charts": 10, "max_iterations": 10},
                        sampling={"sample_variance": "projected"})  # the old class default
    plan = AtlasRRT(stuck).solve(model, np.random.default_rng(0), 0.1)
    assert plan.status == "failed" and plan.n_charts == 0 and len(plan.path_points) == 0
    proposal = AtlasPoke(atlas_params=stuck).propose(model, np.random.default_rng(0), 0.1)
    assert proposal.action is None and proposal.status == "failed" and not proposal.converged
    # seeded as the solves above: unseeded, 1 of 40 seeds planned a "converged" atlas and
    # the test failed at random (seed 26); no scheduled band check (the camera's band is
    # within the default 5 mm on this cap: the run would stop before planning)
    explorer = Explorer(AtlasPoke(atlas_params=stuck), stop=StopCriteria(band_every=0),
                        params=ExplorerParams(planner_retries=0), rng=0).start(cap())
    assert explorer.propose() is None and explorer.stop_reason_ == "planner_failed"


# ------------------------------------------------------------------ fuzzing (hypothesis)
FORMATS = [("pcd", "ascii"), ("pcd", "binary"), ("pcd", "binary_compressed"),
           ("ply", "binary"), ("xyz", "binary"), ("csv", "binary"), ("npy", "binary")]
_FUZZ_CLOUD = np.random.default_rng(6).normal(size=(40, 3))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fmt=st.sampled_from(FORMATS), data=st.data())
def test_corrupted_cloud_files_raise_only_value_error(fmt, data):
    ext, encoding = fmt
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"c.{ext}"
        io.write_cloud(path, _FUZZ_CLOUD, encoding=encoding)
        raw = bytearray(path.read_bytes())
        how = data.draw(st.sampled_from(["truncate", "flip", "insert", "zero"]))
        at = data.draw(st.integers(0, len(raw) - 1))
        if how == "truncate":
            raw = raw[:at]
        elif how == "flip":
            for i in data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=8)):
                raw[i] ^= data.draw(st.integers(1, 255))
        elif how == "insert":
            raw[at:at] = data.draw(st.binary(min_size=1, max_size=16))
        else:
            raw[at:at + 16] = bytes(min(16, len(raw) - at))
        path.write_bytes(bytes(raw))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pts = io.read_cloud(path)
        except ValueError as err:
            assert str(path) in str(err) and "\n" not in str(err)
            return
    assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) >= 1
    assert np.all(np.isfinite(pts))


_coords = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


def _assert_refusal_is_justified(err: ValueError, pts: np.ndarray, params: GPParams) -> None:
    """A fuzzed cloud may be refused only for having no extent or fewer than 3 distinct
    locations: check that independently."""
    extent = np.max(np.linalg.norm(pts - pts.mean(axis=0), axis=1))
    if "all identical" in str(err):  # the frame needs a radius above 1e-9 (Frame.from_points)
        assert extent <= 1e-9, extent
        return
    assert "fewer than 3 distinct" in str(err), str(err)
    # points closer than the merge distance joined into groups; every group keeps at least
    # one point, so a refusal needs at most 2 groups
    pairs = cKDTree(pts).query_pairs(params.merge_distance * extent * params.frame_scale_factor,
                                     output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(pts), len(pts))) if len(pairs) else coo_matrix((len(pts),) * 2)
    assert connected_components(graph, directed=False)[0] <= 2


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pts=arrays(np.float64, st.tuples(st.integers(3, 40), st.just(3)), elements=_coords),
       scale=st.sampled_from([1e-3, 0.1, 1.0, 100.0]), flat=st.booleans(),
       dup=st.integers(0, 5))
def test_shape_model_fuzz_only_value_error_and_finite_outputs(pts, scale, flat, dup):
    pts = pts * scale
    if flat:
        pts[:, 2] = 0.0
    pts = np.vstack([pts, pts[:dup]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            model = ShapeModel().fit(pts)
        except ValueError as err:
            _assert_refusal_is_justified(err, pts, GPParams())
            return
        q = np.vstack([pts, pts.mean(axis=0) + scale * np.random.default_rng(0).normal(
            size=(20, 3))])
        f, v = model.value_and_variance(q)
        g = model.gradient(q)
        model.add_surface(pts[:2] + 0.01 * scale)
        f2 = model.value(q)
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(v)) and np.all(v >= 0)
    assert np.all(np.isfinite(g)) and np.all(np.isfinite(f2))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pts=arrays(np.float64, st.tuples(st.integers(3, 30), st.just(3)), elements=_coords),
       seed=st.integers(0, 2**32 - 1), target=st.sampled_from([0.01, 0.1, 0.5, 2.0]))
def test_planner_fuzz_returns_a_status_and_finite_paths(pts, seed, target):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            model = ShapeModel().fit(pts * 0.1)
        except ValueError as err:
            _assert_refusal_is_justified(err, pts * 0.1, GPParams())
            return
        params = AtlasParams(limits={"max_charts": 25, "max_iterations": 100},
                             sampling={"sample_variance": "projected"})  # the old default
        plan = AtlasRRT(params).solve(model, np.random.default_rng(seed), target)
    assert plan.status in STATUSES
    for arr in (plan.path_points, plan.path_normals, plan.path_radii, plan.path_variances):
        assert np.all(np.isfinite(arr))
    assert len(plan.path_points) == len(plan.path_normals) == len(plan.path_indices)
    if plan.status == "solution":
        assert plan.path_variances[-1] > target * plan.amplitude
