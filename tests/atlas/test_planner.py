"""Tests for gpatlas.atlas.planner: GPAtlasRRT on spheres and partial views."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from gpatlas.atlas.chart import Chart
from gpatlas.atlas.params import VARIANCE_TARGET, Sampling
from gpatlas.atlas.planner import (
    AtlasParams,
    AtlasRRT,
    Plan,
    _Atlas,
    _choose_chart,
    plan_next_touch,
)
from gpatlas.atlas.sanity import sanity_check
from gpatlas.explore.loop import StopCriteria
from gpatlas.geometry import ellipsoid_view, fibonacci_sphere
from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.gp.surface import SurfaceParams, extract_surface
from gpatlas.presets import get_preset

CENTRE_M = np.array([0.3, -0.1, 0.2])
RADIUS_M = 0.1
SCANNED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "scanned"
#: AtlasParams' class default before it became the default preset's (the tests written for it
#: keep it): samples ranked at the projected point, and the original's rule (no focus).
PROJECTED = AtlasParams(sampling=Sampling(sample_variance="projected")).with_(
    **{"roots.focus": 0.0})
TARGET = 0.1


@pytest.fixture(scope="module")
def full_sphere():
    """Shape model of a sphere whose normalised frame is ~ the unit sphere (the original's
    frame of exactly the cloud's radius)."""
    return ShapeModel(GPParams.paper()).fit(fibonacci_sphere(600) * RADIUS_M + CENTRE_M)


@pytest.fixture(scope="module")
def half_sphere():
    """The upper half (z > 0 about the centre) of a sphere: the lower half is unobserved."""
    d = fibonacci_sphere(1000)
    return ShapeModel().fit(d[d[:, 2] > 0.05] * RADIUS_M + CENTRE_M)


@pytest.fixture(scope="module")
def full_plan(full_sphere):
    return plan_next_touch(full_sphere, np.random.default_rng(0), TARGET, PROJECTED)



# --------------------------------------------------------------------------- parameters
def _flat(params: AtlasParams) -> dict:
    return {f"{group}.{k}": v for group, values in params.to_dict().items()
            for k, v in values.items()}


def test_params_presets_and_validation():
    paper, default = AtlasParams.paper(), AtlasParams()
    assert paper.sampling.sample_variance == "tangent"
    assert default.sampling.sample_variance == "tangent"  # the default preset's
    changed = {k for k, v in _flat(paper).items() if _flat(default)[k] != v}
    assert changed == {"limits.max_trees", "roots.focus", "roots.slide_on_m"}
    # the run presets: the original's single tree, rule and pokes at a root solution, and
    # the default's focused forest that slides on from one
    assert get_preset("paper").atlas == paper and paper.limits.max_trees == 1
    assert paper.roots.focus == 0 and paper.roots.slide_on_m == 0
    assert get_preset("default").atlas == paper.with_(
        **{"limits.max_trees": 8, "roots.focus": 0.5, "roots.slide_on_m": 0.05}) == default
    assert paper.sampling.annulus_inner_fraction == pytest.approx(np.sqrt(0.8))
    assert (paper.sampling.samples_per_radius, paper.sampling.expansion_bias,
            paper.limits.max_charts, get_preset("paper").stop.variance_target
            ) == (200, 0.4, 300, 0.1)
    assert not hasattr(AtlasParams, "preset")  # one registry: gpatlas.presets
    assert "variance_target" not in _flat(default) and "variance_target" not in default.to_dict()
    assert AtlasParams(**json.loads(json.dumps(default.to_dict()))) == default
    with pytest.raises(ValueError, match="preset"):
        get_preset("fast")
    for bad, match in [({"sampling": {"expansion_bias": 1.5}}, r"Sampling\.expansion_bias"),
                       ({"limits": {"max_charts": 0}}, r"Limits\.max_charts"),
                       ({"limits": {"max_charts": 2.5}}, r"Limits\.max_charts"),
                       ({"sampling": {"sample_variance": "both"}}, "sample_variance"),
                       ({"roots": {"rule": "centroid"}}, r"Roots\.rule"),
                       ({"sampling": {"annulus_inner_fraction": 1.0}},
                        "annulus_inner_fraction"),
                       ({"radius": {"min": 0.5}}, r"RadiusRule needs min <= max"),
                       ({"projection": {"tol": 0}}, r"Projection\.tol"),
                       ({"limits": {"max_iterations": 10}},
                        r"Limits needs max_charts <= max_iterations"),
                       ({"limits": {"max_trees": 0}}, r"Limits\.max_trees"),
                       ({"roots": {"coverage_resolution": 4}}, r"Roots\.coverage_resolution")]:
        with pytest.raises(ValueError, match=match):
            AtlasParams(**bad)
    with pytest.raises(TypeError, match="variance_target"):
        AtlasParams(variance_target=0.1)  # the goal belongs to the problem: solve(...)


# --------------------------------------------------------------------------- pieces
def test_choose_chart_bias_and_single_expandable():
    rng = np.random.default_rng(1)
    assert all(_choose_chart(np.array([7]), rng, 1.0) == 7 for _ in range(100))
    picks = np.array([_choose_chart(np.array([0, 3, 5]), rng, 1.0) for _ in range(300)])
    assert set(picks) == {0, 3}  # always an older one, uniformly
    assert all(_choose_chart(np.array([0, 3, 5]), rng, 0.0) == 5 for _ in range(100))
    picks = np.array([_choose_chart(np.arange(10), rng, 0.4) for _ in range(20000)])
    assert np.mean(picks != 9) == pytest.approx(0.4, abs=0.015)
    older = np.bincount(picks[picks != 9], minlength=9)
    assert older.min() > 0.8 * older.mean()


def test_inside_others_matches_brute_force():
    rng = np.random.default_rng(2)
    atlas = _Atlas(50)
    for i in range(30):
        c = rng.uniform(-1, 1, 3)
        atlas.add(Chart(i, i - 1, c, [0, 0, 1], [1, 0, 0], [0, 1, 0],
                        rng.uniform(0.05, 0.3), 0.01, 0.0))
    pts = rng.uniform(-1, 1, (400, 3))
    got = atlas.inside_others(pts, exclude=4)
    ref = [any(np.linalg.norm(p - atlas.centres[j]) < atlas.radii[j]
               for j in range(30) if j != 4) for p in pts]
    np.testing.assert_array_equal(got, ref)
    assert 0 < got.sum() < len(pts)


def test_expansion_samples_lie_on_the_annulus(half_sphere):
    params = AtlasParams()
    planner = AtlasRRT(params).setup(half_sphere)
    atlas = _Atlas(5)
    chart = Chart(0, -1, [0.0, 0.0, 1.0], [0, 0, 1], [1, 0, 0], [0, 1, 0], 0.2, 0.01, 0.0)
    atlas.add(chart)
    s = np.vstack([planner._samples(atlas, 0, np.random.default_rng(i)) for i in range(200)])
    assert len(s) == 200 * 40  # ceil(200 * 0.2)
    off = s - chart.centre
    assert np.max(np.abs(off @ chart.normal)) < 1e-15  # on the tangent plane
    r = np.linalg.norm(off, axis=1)
    assert r.min() >= np.sqrt(0.8) * 0.2 - 1e-12 and r.max() <= 0.2 + 1e-12
    # Area-uniform: r² is uniform on [0.8, 1] ρ², so half the samples have r² below 0.9 ρ².
    assert np.mean(r**2 < 0.9 * 0.04) == pytest.approx(0.5, abs=0.02)
    # After two failed expansions with failure_radius_shrink 0.5 the annulus is ρ/4 wide.
    shrinking = AtlasRRT(params.with_(**{"sampling.failure_radius_shrink": 0.5})
                         ).setup(half_sphere)
    atlas.failures[0] = 2
    r = np.linalg.norm(shrinking._samples(atlas, 0, np.random.default_rng(0)) - chart.centre,
                       axis=1)
    assert r.min() >= np.sqrt(0.8) * 0.05 - 1e-12 and r.max() <= 0.05 + 1e-12
    assert np.all(np.linalg.norm(planner._samples(atlas, 0, np.random.default_rng(0))
                                 - chart.centre, axis=1) > 0.17)  # shrink 1: unchanged


# --------------------------------------------------------------------------- whole plans
def test_full_sphere_converges_and_covers_the_surface(full_sphere, full_plan):
    plan = full_plan
    assert plan.status == "converged", plan.message
    assert len(plan.path_indices) == 0 and plan.leaf is None
    var = np.array([c.variance for c in plan.charts])
    assert plan.goal.variance_target == TARGET
    assert np.all(var <= plan.goal.variance_target * plan.amplitude)
    assert 50 < plan.n_charts < plan.params.limits.max_charts
    assert sanity_check(full_sphere, plan) == []
    # Converged means the atlas covers the sphere: every surface direction lies within some
    # chart's radius (plus the sag of the sphere below the tangent disc).
    centres = np.array([c.centre for c in plan.charts])
    radii = np.array([c.radius for c in plan.charts])
    probe = fibonacci_sphere(2000)
    dist = np.linalg.norm(probe[:, None, :] - centres[None], axis=2)
    assert np.all(np.min(dist - radii[None], axis=1) < 0.05)
    assert 0 < plan.time_variance_s < plan.time_s


def test_half_sphere_solution_on_the_unobserved_side(half_sphere):
    # the two presets' planners before the default became the preset's, and the default now
    for params in (PROJECTED, AtlasParams.paper(), AtlasParams()):
        for seed in range(3):
            plan = plan_next_touch(half_sphere, np.random.default_rng(seed), TARGET, params)
            assert plan.status == "solution", plan.message
            assert plan.leaf.variance > TARGET * plan.amplitude  # V_max relative to it
            assert plan.path_variances[-1] == plan.leaf.variance
            assert plan.path_points[-1, 2] - CENTRE_M[2] < 0.0  # below the observed cap
            assert plan.path_indices[0] == 0 and plan.charts[0].parent == -1
            assert np.all(plan.path_variances[:-1] <= TARGET)
            assert sanity_check(half_sphere, plan) == []


def test_partial_view_statistics_over_20_seeds():
    """Acceptance: solution in >= 95 % of partial views, leaves above the target and farther
    from the data than the typical point of the predicted surface."""
    params = PROJECTED
    solutions, leaf_d, median_d = 0, [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        pts = ellipsoid_view(rng, 200, max_offset=0.5)
        model = ShapeModel().fit(pts)
        plan = plan_next_touch(model, rng, TARGET, params)
        assert sanity_check(model, plan) == []
        if plan.status != "solution":
            continue
        solutions += 1
        assert plan.leaf.variance > TARGET * plan.amplitude
        tree = cKDTree(pts)
        surface = extract_surface(model, SurfaceParams(resolution=24)).vertices
        leaf_d.append(tree.query(plan.path_points[-1])[0])
        median_d.append(np.median(tree.query(surface)[0]))
    assert solutions >= 19
    assert np.mean(leaf_d) > np.mean(median_d)
    assert np.mean(np.array(leaf_d) > np.array(median_d)) >= 0.9


def test_determinism(half_sphere, full_sphere, full_plan):
    a = plan_next_touch(half_sphere, np.random.default_rng(5), TARGET, PROJECTED)
    b = plan_next_touch(half_sphere, np.random.default_rng(5), TARGET, PROJECTED)
    assert a.status == b.status and a.n_charts == b.n_charts
    np.testing.assert_array_equal(a.path_indices, b.path_indices)
    np.testing.assert_array_equal(a.path_points, b.path_points)
    np.testing.assert_array_equal([c.centre for c in a.charts], [c.centre for c in b.charts])
    again = plan_next_touch(full_sphere, np.random.default_rng(0), TARGET, PROJECTED)
    np.testing.assert_array_equal([c.centre for c in again.charts],
                                  [c.centre for c in full_plan.charts])
    others = [plan_next_touch(half_sphere, np.random.default_rng(s), TARGET, PROJECTED)
              for s in (6, 7)]
    assert any(o.n_charts != a.n_charts or not np.array_equal(o.path_points[0], a.path_points[0])
               for o in others)


def test_budget_status_is_not_converged(full_sphere):
    params = PROJECTED.with_(**{"limits.max_charts": 5})
    plan = plan_next_touch(full_sphere, np.random.default_rng(0), 1e9, params)
    assert plan.status == "budget" and plan.n_charts == 5
    assert "max_charts" in plan.message
    best = int(np.argmax([c.variance for c in plan.charts]))
    assert plan.path_indices[-1] == best  # best-effort path to the highest variance
    assert sanity_check(full_sphere, plan) == []
    tight = PROJECTED.with_(**{"limits.max_charts": 40, "limits.max_iterations": 40})
    plan = plan_next_touch(full_sphere, np.random.default_rng(0), 1e9, tight)
    assert plan.status == "budget" and plan.n_charts <= 40


def test_root_above_target_is_an_immediate_solution(half_sphere):
    # the smallest target there is (0 itself is refused: a target is > 0, as StopCriteria's)
    plan = plan_next_touch(half_sphere, np.random.default_rng(0), np.finfo(float).tiny,
                           PROJECTED)
    assert plan.status == "solution" and plan.n_charts == 1
    np.testing.assert_array_equal(plan.path_indices, [0])
    assert sanity_check(half_sphere, plan) == []


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_focus_sends_the_touch_where_the_model_is_least_sure(half_sphere, seed):
    tiny = np.finfo(float).tiny  # every chart is above it: the root would do
    focused = PROJECTED.with_(**{"roots.focus": 0.5})
    plan = plan_next_touch(half_sphere, np.random.default_rng(seed), tiny, focused)
    assert plan.status == "solution", plan.message
    vertices = extract_surface(half_sphere, SurfaceParams(
        resolution=focused.roots.coverage_resolution)).vertex_attributes["variance"]
    assert plan.leaf.variance >= 0.5 * 0.9 * vertices.max()  # 0.9: the estimate's subset
    assert plan.path_points[-1, 2] < CENTRE_M[2]  # the unobserved half
    assert sanity_check(half_sphere, plan) == []
    unfocused = plan_next_touch(half_sphere, np.random.default_rng(seed), tiny, PROJECTED)
    assert unfocused.n_charts == 1 and unfocused.leaf.variance < 0.1 * vertices.max()


@pytest.mark.parametrize("case", ["half_sphere", "two_blobs"])
def test_the_coverage_surface_is_the_whole_grid_mesh_from_a_narrow_band(
        case, request, monkeypatch):
    from gpatlas.gp import surface

    model = request.getfixturevalue(case)
    evaluated, mean_function = [], surface.mean_function

    def counting(gp):
        mean = mean_function(gp)

        def value(points):
            evaluated.append(len(points))
            return mean(points)
        return value

    planner = AtlasRRT()
    planner._coverage = None
    resolution = planner.params_.roots.coverage_resolution
    with monkeypatch.context() as patch:
        patch.setattr(surface, "mean_function", counting)
        vertices = planner._coverage_vertices(model)
    whole, _ = surface.mean_level_set(model, SurfaceParams(resolution=resolution))
    assert len(vertices) > 100
    np.testing.assert_allclose(vertices, whole, atol=1e-6)
    assert 0 < sum(evaluated) < 0.6 * resolution**3  # the mean was not taken everywhere


def test_focus_does_not_keep_a_known_surface_from_converging(two_blobs):
    focused = PROJECTED.with_(**{"roots.focus": 0.5})
    plan = AtlasRRT(focused).solve(two_blobs, np.random.default_rng(0), 0.2,
                                   start=[-0.15, 0, 0])  # 0.2: above every variance
    assert plan.status == "converged" and plan.stats["focus_released"]


def test_start_point_is_projected_onto_the_surface(half_sphere):
    direction = np.array([0.0, 0.6, 0.8])
    start = CENTRE_M + 1.3 * RADIUS_M * direction  # outside the sphere, metres
    plan = plan_next_touch(half_sphere, np.random.default_rng(0), TARGET, PROJECTED,
                           start=start)
    root = plan.path_points[0]
    assert np.linalg.norm(root - CENTRE_M) == pytest.approx(RADIUS_M, rel=0.01)
    line = half_sphere.normal(start)[0][0]  # projected along the gradient line at the start
    assert np.linalg.norm(np.cross(root - start, line)) < 1e-9
    assert np.linalg.norm(root - start) < 0.5 * RADIUS_M
    assert abs(half_sphere.value(root)[0]) < 1e-3
    assert sanity_check(half_sphere, plan) == []
    with pytest.raises(ValueError, match="single point"):
        plan_next_touch(half_sphere, np.random.default_rng(0), TARGET, start=np.ones((2, 3)))


@pytest.fixture(scope="module")
def two_blobs():
    """A sphere seen all round (x < 0) and the upper half of another (x > 0): no tree grown on
    the first can reach the second, whose lower half is unknown."""
    seen = 0.05 * fibonacci_sphere(500) + [-0.1, 0.0, 0.0]
    half = 0.05 * fibonacci_sphere(400)
    half = half[half[:, 2] > 0.01] + [0.1, 0.0, 0.0]
    return ShapeModel(GPParams(noise_camera=0.01)).fit(np.vstack([seen, half]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_new_trees_find_what_one_exhausted_tree_cannot_reach(two_blobs, seed):
    start = [-0.15, 0.0, 0.0]  # on the well-seen sphere
    params = PROJECTED
    single = AtlasRRT(params.with_(**{"limits.max_trees": 1})).solve(
        two_blobs, np.random.default_rng(seed), 0.05, start=start)
    assert single.status == "converged"  # the original's blind spot
    assert all(single.frame.to_metres(c.centre)[0] < 0 for c in single.charts)
    plan = AtlasRRT(params).solve(two_blobs, np.random.default_rng(seed), 0.05, start=start)
    assert plan.status == "solution" and plan.stats["trees"] == 2
    assert np.sum(plan.parents == -1) == 2
    leaf = plan.path_points[-1]
    assert leaf[0] > 0.05 and leaf[2] < 0.0  # the unseen half of the second sphere
    assert sanity_check(two_blobs, plan) == []


def test_converged_means_no_uncovered_surface_point_above_the_target(two_blobs):
    params, target = PROJECTED, 0.2  # above every variance of this model
    plan = AtlasRRT(params).solve(two_blobs, np.random.default_rng(0), target,
                                  start=[-0.15, 0, 0])
    assert plan.status == "converged" and "uncovered" in plan.message
    surface = extract_surface(two_blobs,
                              SurfaceParams(resolution=params.roots.coverage_resolution))
    assert surface.vertex_attributes["variance"].max() <= 0.2


def test_the_number_of_trees_is_bounded(two_blobs, monkeypatch):
    # every new root lands on the well-seen sphere, so every tree is exhausted at once
    seen = two_blobs.frame_.to_normalised(np.array([[-0.1, 0.0, 0.05]]))
    monkeypatch.setattr(AtlasRRT, "_uncovered_above_target",
                        lambda self, model, atlas, target, floor=0.0: seen)
    params = PROJECTED.with_(**{"limits.max_trees": 3})
    plan = AtlasRRT(params).solve(two_blobs, np.random.default_rng(0), 0.05,
                                  start=[-0.15, 0, 0])
    assert plan.status == "budget" and plan.stats["trees"] == 3
    assert "max_trees = 3" in plan.message and np.sum(plan.parents == -1) <= 3
    assert sanity_check(two_blobs, plan) == []


def test_failed_when_no_root_chart_can_be_made(half_sphere):
    plan = plan_next_touch(half_sphere, np.random.default_rng(0), TARGET,
                           PROJECTED.with_(**{"projection.min_gradient_norm": 1e3}))
    assert plan.status == "failed" and plan.n_charts == 0 and plan.leaf is None
    assert "degenerate" in plan.message
    assert plan.to_dict()["path"]["points"] == []


def test_bias_one_with_a_single_expandable_chart_terminates(half_sphere):
    # With bias 1 the "older chart" branch is taken whenever possible; with one expandable
    # chart it must fall back on that chart instead of retrying forever.
    params = PROJECTED.with_(**{"sampling.expansion_bias": 1.0, "limits.max_charts": 40})
    plan = plan_next_touch(half_sphere, np.random.default_rng(3), 1e9, params)
    assert plan.status in ("budget", "converged") and plan.n_charts > 2
    assert sanity_check(half_sphere, plan) == []
    # Bias 1 always grows from an older chart, so chart 1 and chart 2 share the root.
    assert plan.charts[2].parent == 0


def test_plan_to_dict_is_json_in_metres(half_sphere):
    plan = plan_next_touch(half_sphere, np.random.default_rng(1), TARGET, PROJECTED)
    d = json.loads(json.dumps(plan.to_dict()))
    assert set(d) == {"status", "message", "path", "n_charts", "time_s", "amplitude", "charts"}
    assert set(d["path"]) == {"points", "normals", "variances", "radii"}
    np.testing.assert_allclose(d["path"]["points"], plan.path_points)
    assert len(d["charts"]) == plan.n_charts == d["n_charts"]
    leaf = d["charts"][int(plan.path_indices[-1])]
    np.testing.assert_allclose(leaf["centre"], plan.path_points[-1])
    assert leaf["radius"] == pytest.approx(plan.leaf.radius * half_sphere.frame_.scale)
    assert d["path"]["radii"][-1] == pytest.approx(leaf["radius"])
    assert set(leaf) == {"centre", "normal", "radius", "variance", "parent"}


def test_sanity_check_catches_corrupted_plans(half_sphere):
    plan = plan_next_touch(half_sphere, np.random.default_rng(2), TARGET, PROJECTED)
    assert plan.n_charts >= 3 and sanity_check(half_sphere, plan) == []
    charts = list(plan.charts)
    c = charts[1]
    charts[1] = dataclasses.replace(c, centre=c.centre + 0.05 * c.normal)
    problems = sanity_check(half_sphere, dataclasses.replace(plan, charts=tuple(charts)))
    assert any("off the surface" in p for p in problems)
    charts = list(plan.charts)
    charts[2] = dataclasses.replace(charts[2], normal=charts[2].t1)
    problems = sanity_check(half_sphere, dataclasses.replace(plan, charts=tuple(charts)))
    assert any("normal differs" in p for p in problems)
    assert any("tangent basis" in p for p in problems)
    charts = list(plan.charts)
    charts[1] = dataclasses.replace(charts[1], radius=charts[1].radius * 2)
    problems = sanity_check(half_sphere, dataclasses.replace(plan, charts=tuple(charts)))
    assert any("radius rule" in p for p in problems)
    moved = plan.path_points.copy()
    moved[-1] += 0.01
    problems = sanity_check(half_sphere, dataclasses.replace(plan, path_points=moved))
    assert any("path_points" in p for p in problems)
    wrong = dataclasses.replace(plan, status="converged")
    assert any("converged" in p for p in sanity_check(half_sphere, wrong))
    far = np.array(plan.parents)
    far_charts = list(plan.charts)
    last = len(far_charts) - 1
    far_charts[last] = dataclasses.replace(far_charts[last], parent=0)
    far[last] = 0
    problems = sanity_check(half_sphere, dataclasses.replace(plan, charts=tuple(far_charts),
                                                             parents=far))
    assert problems  # the leaf is no longer a child of its path predecessor (nor near the root)


def test_solve_validates_inputs(half_sphere):
    with pytest.raises(TypeError, match="Generator"):
        plan_next_touch(half_sphere, 0, TARGET)
    with pytest.raises(RuntimeError, match="not fitted"):
        AtlasRRT().setup(ShapeModel())
    with pytest.raises(ValueError, match="status"):
        dataclasses.replace(plan_next_touch(half_sphere, np.random.default_rng(0), TARGET),
                            status="maybe")
    assert isinstance(AtlasRRT().setup(half_sphere).solve(half_sphere,
                                                          np.random.default_rng(0), TARGET),
                      Plan)
    for bad in (0, 0.0, -0.1, float("nan"), float("inf"), "0.1", None, True):
        with pytest.raises(ValueError, match=r"^variance_target must be > 0, got ") as info:
            plan_next_touch(half_sphere, np.random.default_rng(0), bad)
        assert repr(bad) in str(info.value)


@pytest.mark.parametrize("value", [0.1, 1, 1e-300, 1e9, 0, -0.1, float("nan"), float("inf"),
                                   "0.1", None, True])
def test_the_planner_and_the_stop_rule_accept_the_same_targets(value):
    """One constraint for V_max: what StopCriteria (where a run's target is validated)
    accepts is what the planner accepts."""
    def accepted(make) -> bool:
        try:
            make()
        except ValueError:
            return False
        return True

    assert accepted(lambda: StopCriteria(variance_target=value)) == \
        accepted(lambda: VARIANCE_TARGET.check(value, "variance_target"))
    declared = next(f for f in dataclasses.fields(StopCriteria)
                    if f.name == "variance_target").metadata.get("constraint")
    assert declared is VARIANCE_TARGET  # declared once, used by both


@pytest.mark.skipif(not (SCANNED / "container_with_handle.stl").exists(),
                    reason="scanned meshes not available")
def test_partial_view_of_a_scanned_mesh():
    """A real, non-convex object (millimetre STL): plans are consistent and found."""
    mesh = trimesh.load(SCANNED / "container_with_handle.stl")
    mesh.apply_scale(1e-3)
    pts, faces = trimesh.sample.sample_surface(mesh, 4000, seed=1)
    view = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    visible = pts[mesh.face_normals[faces] @ view > 0.1]
    model = ShapeModel().fit(visible[np.random.default_rng(0).choice(len(visible), 400,
                                                                     replace=False)])
    for seed in range(3):
        plan = plan_next_touch(model, np.random.default_rng(seed), TARGET, PROJECTED)
        assert plan.status == "solution", plan.message
        assert sanity_check(model, plan) == []


# --------------------------------------------------------------------------- batched variance
def _reference_planner(params: AtlasParams) -> AtlasRRT:
    planner = AtlasRRT(params)
    planner._expand = planner._expand_reference  # one variance call per chart centre
    return planner


def _counting_predict(model, monkeypatch) -> list:
    """Record the number of query points of every ``predict`` call of ``model``'s GP."""
    calls, predict = [], model.gp_.predict

    def spy(U, *args, **kwargs):
        calls.append(len(U))
        return predict(U, *args, **kwargs)

    monkeypatch.setattr(model.gp_, "predict", spy)
    return calls


@pytest.mark.parametrize("preset", ["paper", "default"])
@pytest.mark.parametrize("fused_columns", [AtlasRRT._FUSED_COLUMNS, 0])
def test_batched_expansion_makes_the_reference_plans_with_fewer_passes(
        half_sphere, preset, fused_columns, monkeypatch):
    """The fused expansion (samples and their projections in one solve; 0: never fused, the
    projected candidates in one solve) grows the same atlases as the step-by-step reference,
    for fixed seeds, with fewer calls into the GP's variance."""
    params = (AtlasParams.paper() if preset == "paper" else get_preset(preset).atlas).with_(
        **{"limits.max_charts": 80, "limits.max_iterations": 300})
    fast = AtlasRRT(params)
    fast._FUSED_COLUMNS = fused_columns
    calls = _counting_predict(half_sphere, monkeypatch)
    for seed in range(2):
        calls.clear()
        ref = _reference_planner(params).solve(half_sphere, np.random.default_rng(seed), 1e9)
        n_ref = len(calls)
        calls.clear()
        plan = fast.solve(half_sphere, np.random.default_rng(seed), 1e9)
        assert plan.status == ref.status and plan.n_charts == ref.n_charts > 40
        np.testing.assert_array_equal(plan.parents, ref.parents)
        assert plan.stats == ref.stats
        np.testing.assert_allclose([c.centre for c in plan.charts],
                                   [c.centre for c in ref.charts], rtol=0, atol=1e-10)
        # a variance is the prior's minus a product of like size: rounding is relative to it
        np.testing.assert_allclose([c.variance for c in plan.charts],
                                   [c.variance for c in ref.charts], rtol=1e-8,
                                   atol=1e-9 * half_sphere.prior_variance_)
        np.testing.assert_allclose([c.radius for c in plan.charts],
                                   [c.radius for c in ref.charts], rtol=1e-8)
        if fused_columns:  # one pass per expansion with a free sample instead of two
            assert len(calls) < 0.7 * n_ref
        else:
            assert len(calls) <= n_ref


def test_the_rng_is_left_as_the_reference_leaves_it(half_sphere):
    """The next draw after a solve is the same (an exploration shares its generator)."""
    params = get_preset("default").atlas
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    AtlasRRT(params).solve(half_sphere, a, TARGET)
    _reference_planner(params).solve(half_sphere, b, TARGET)
    assert a.random() == b.random()
