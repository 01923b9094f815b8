"""Simulated tactile probes: ray and sphere tips, pokes and slides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from gpatlas.actions import Observation, Poke, Slide
from gpatlas.sim.objects import make_object
from gpatlas.sim.probe import Probe, ProbeParams, RayProbe, SphereProbe
from gpatlas.sim.raycast import RayCaster

RADIUS = 0.1
SCANNED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "scanned"


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)


@pytest.fixture(scope="module")
def box():
    return trimesh.creation.box(extents=[0.2, 0.2, 0.1])  # top face at z = 0.05


@pytest.fixture(scope="module")
def mug():
    return make_object("mug")


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _mesh_distance(mesh, points):
    """Exact distance to the mesh, brute force over every triangle (trimesh's
    ``proximity.closest_point`` prunes candidates and can be off by ~1e-7 m)."""
    points = np.atleast_2d(points)
    tri = mesh.triangles
    out = np.empty(len(points))
    for i, p in enumerate(points):
        closest = trimesh.triangles.closest_point(tri, np.broadcast_to(p, (len(tri), 3)))
        out[i] = np.sqrt(np.min(np.sum((closest - p) ** 2, axis=1)))
    return out


# --- ray probe -------------------------------------------------------------------------------


def test_ray_poke_hits_the_analytic_point(sphere):
    probe = RayProbe(sphere)
    rng = np.random.default_rng(0)
    for n in _unit(rng, 20):
        obs = probe.execute(Poke(target=RADIUS * n, direction=-n))
        assert obs.status == "contact" and obs.n_contacts == 1
        # the faceted icosphere lies within 5e-5 of the analytic sphere along its normals
        np.testing.assert_allclose(obs.contacts[0], RADIUS * n, atol=5e-5)
        assert obs.contact_normals is None and obs.message == ""


def test_ray_poke_free_space_and_clearance(sphere):
    p = ProbeParams()
    n = np.array([0.0, 0.6, 0.8])
    obs = RayProbe(sphere, p).execute(Poke(target=RADIUS * n, direction=-n))
    contact = obs.contacts[0]
    start = RADIUS * n + p.approach_distance * n
    # points every spacing from the start, at least one spacing before the contact
    np.testing.assert_allclose(obs.free_space[0], start, atol=1e-12)
    steps = np.linalg.norm(np.diff(obs.free_space, axis=0), axis=1)
    np.testing.assert_allclose(steps, p.free_space_spacing, atol=1e-12)
    np.testing.assert_allclose(obs.free_space_clearance,
                               np.linalg.norm(obs.free_space - contact, axis=1), atol=1e-12)
    assert obs.free_space_clearance.min() >= p.free_space_spacing - 1e-12
    assert obs.free_space_clearance.min() < 2 * p.free_space_spacing
    assert np.all(np.linalg.norm(obs.free_space, axis=1) > RADIUS)


def test_ray_poke_miss_reports_whole_travel(sphere):
    p = ProbeParams(approach_distance=0.05, max_travel=0.15, free_space_spacing=0.01)
    obs = RayProbe(sphere, p).execute(Poke(target=[0.0, 0.2, 0.0], direction=[1.0, 0.0, 0.0]))
    assert obs.status == "no_contact" and obs.n_contacts == 0
    travel = np.linspace(0.0, 0.2, 21)
    np.testing.assert_allclose(obs.free_space[:, 0], -0.05 + travel, atol=1e-12)
    np.testing.assert_allclose(obs.free_space[:, 1:], [[0.2, 0.0]] * 21)
    np.testing.assert_allclose(obs.free_space_clearance, 0.2 - travel, atol=1e-12)


def test_ray_poke_beyond_travel_is_a_miss(sphere):
    # the surface is 0.3 m from the start, travel is 0.2 m
    obs = RayProbe(sphere).execute(Poke(target=[-0.35, 0.0, 0.0], direction=[1.0, 0.0, 0.0]))
    assert obs.status == "no_contact"


def test_free_space_never_inside_a_concave_object(mug):
    rng = np.random.default_rng(1)
    points, faces = trimesh.sample.sample_surface(mug, 60, seed=1)
    normals = mug.face_normals[faces]
    dirs = -normals + 0.6 * _unit(rng, 60)  # oblique pokes: many hit other parts first
    params = ProbeParams(free_space_spacing=0.004)
    for probe in (RayProbe(mug, params), SphereProbe(mug, params)):
        free, hits = [], 0
        for target, d in zip(points, dirs, strict=True):
            obs = probe.execute(Poke(target=target, direction=d))
            free.append(obs.free_space)
            hits += obs.status == "contact"
        free = np.vstack(free)
        assert hits > 40 and len(free) > 200
        assert not mug.contains(free).any()


def test_ray_started_inside(sphere):
    obs = RayProbe(sphere).execute(Poke(target=[0.0, 0.0, 0.02], direction=[0.0, 0.0, 1.0]))
    assert obs.status == "contact" and "started inside" in obs.message
    np.testing.assert_allclose(obs.contacts[0], [0.0, 0.0, RADIUS], atol=1e-4)
    assert len(obs.free_space) == 0


def test_ray_contact_normals(sphere):
    n = np.array([0.48, 0.6, 0.64])
    obs = RayProbe(sphere, ProbeParams(report_normals=True)).execute(
        Poke(target=RADIUS * n, direction=-n))
    assert obs.contact_normals @ n == pytest.approx(1.0, abs=0.01)


# --- sphere probe ------------------------------------------------------------------------------


def test_sphere_stops_at_tip_radius_from_the_surface(sphere):
    p = ProbeParams(tip_radius=0.02)
    probe = SphereProbe(sphere, p)
    rng = np.random.default_rng(2)
    for n in _unit(rng, 10):
        for d in (-n, -n + 0.8 * np.cross(n, _unit(rng, 1)[0])):  # head-on and oblique
            action = Poke(target=RADIUS * n, direction=d)
            obs = probe.execute(action)
            centre = probe.stop_centres(action)
            assert obs.status == "contact"
            assert np.linalg.norm(centre) == pytest.approx(RADIUS + 0.02, abs=5e-5)
            assert _mesh_distance(sphere, centre)[0] == pytest.approx(0.02, abs=1e-9)
            assert np.linalg.norm(obs.contacts[0] - centre) == pytest.approx(0.02, abs=1e-9)
            assert _mesh_distance(sphere, obs.contacts[0])[0] < 1e-9
    # head-on the leading point touches the target, as the ray tip does
    n = np.array([0.0, 0.0, 1.0])
    obs = probe.execute(Poke(target=RADIUS * n, direction=-n))
    np.testing.assert_allclose(obs.contacts[0], RADIUS * n, atol=1e-9)
    np.testing.assert_allclose(obs.free_space[0], (RADIUS + p.approach_distance) * n)


def _brute_force_stop(mesh, c0, d, r, travel, step=2e-4):
    """Slow reference twin: first s on a fine grid where dist(centre, mesh) <= r, bisected."""
    s = np.arange(0.0, travel + step, step)
    dist = _mesh_distance(mesh, c0 + s[:, None] * d)
    touching = np.flatnonzero(dist <= r)
    if touching.size == 0:
        return np.inf
    hi = s[touching[0]]
    lo = max(hi - step, 0.0)
    for _ in range(40):
        mid = (lo + hi) / 2
        if _mesh_distance(mesh, c0 + mid * d)[0] <= r:
            hi = mid
        else:
            lo = mid
    return hi


def test_sphere_sweep_matches_brute_force_on_edges_and_corners(box):
    # Oblique pokes near the box's edges and corners, where the contact is on an edge or a
    # vertex rather than a face interior.
    p = ProbeParams(tip_radius=0.02, approach_distance=0.05, max_travel=0.1)
    probe = SphereProbe(box, p)
    rng = np.random.default_rng(3)
    targets = np.array([[0.1, 0.1, 0.05], [0.1, 0.0, 0.05], [-0.1, 0.09, 0.03], [0.11, 0.0, 0.0]])
    for target in targets:
        d = -target / np.linalg.norm(target) + 0.3 * _unit(rng, 1)[0]
        d /= np.linalg.norm(d)
        c0 = target - (p.approach_distance + p.tip_radius) * d
        ref = _brute_force_stop(box, c0, d, p.tip_radius, p.travel)
        centre = probe.stop_centres(Poke(target=target, direction=d))
        assert np.isfinite(ref)
        s = (centre - c0) @ d
        assert s == pytest.approx(ref, abs=1e-8)
        assert _mesh_distance(box, centre)[0] == pytest.approx(0.02, abs=1e-9)


def test_sphere_misses_what_the_ray_would_hit_and_vice_versa(box):
    # A line passing 1 cm beside the box: the ray misses, the 2 cm sphere grazes the edge.
    action = Poke(target=[0.11, 0.0, 0.0], direction=[0.0, 0.0, -1.0])
    assert RayProbe(box).execute(action).status == "no_contact"
    obs = SphereProbe(box).execute(action)
    assert obs.status == "contact"
    assert obs.contacts[0, 0] == pytest.approx(0.1, abs=1e-12)
    assert obs.contacts[0, 2] == pytest.approx(0.05, abs=1e-12)


def test_sphere_started_inside(sphere):
    obs = SphereProbe(sphere).execute(Poke(target=[0.0, 0.0, 0.02], direction=[0.0, 0.0, 1.0]))
    assert obs.status == "contact" and "started inside" in obs.message
    assert len(obs.free_space) == 0
    # overlapping the surface at the start also counts: beside the box's x = 0.1 face
    box = trimesh.creation.box(extents=[0.2, 0.2, 0.1])
    obs = SphereProbe(box).execute(Poke(target=[0.11, 0.0, 0.05], direction=[0.0, 0.0, 1.0]))
    assert obs.status == "contact" and "started inside" in obs.message
    np.testing.assert_allclose(obs.contacts[0], [0.1, 0.0, -0.02], atol=1e-12)
    assert len(obs.free_space) == 0


def test_sphere_contact_normals(sphere):
    n = np.array([0.48, 0.6, 0.64])
    probe = SphereProbe(sphere, ProbeParams(report_normals=True))
    action = Poke(target=RADIUS * n, direction=-n)
    obs = probe.execute(action)
    # from the contact towards the stopped centre, close to the analytic normal
    centre = probe.stop_centres(action)
    np.testing.assert_allclose(obs.contact_normals[0], (centre - obs.contacts[0]) / 0.02,
                               atol=1e-9)
    np.testing.assert_allclose(obs.contact_normals[0], n, atol=0.01)


# --- slides ----------------------------------------------------------------------------------


def test_slide_contacts_on_surface_and_spaced(box):
    p = ProbeParams(slide_spacing=0.005)
    waypoints = np.array([[-0.08, -0.05, 0.05], [0.0, -0.05, 0.05], [0.06, 0.03, 0.05]])
    action = Slide(waypoints=waypoints, directions=[[0.0, 0.0, -1.0]] * 3)
    for probe in (RayProbe(box, p), SphereProbe(box, p)):
        obs = probe.execute(action)
        assert obs.status == "contact"
        np.testing.assert_allclose(obs.contacts[:, 2], 0.05, atol=1e-12)
        np.testing.assert_allclose(obs.contacts[[0, 16, -1]], waypoints, atol=1e-12)
        steps = np.linalg.norm(np.diff(obs.contacts, axis=0), axis=1)
        assert np.all(steps <= 0.005 + 1e-12) and np.all(steps >= 0.0025)
        assert obs.n_contacts == 16 + 20 + 1  # 8 cm / 5 mm, 10 cm / 5 mm, last waypoint
        # free space only from the first approach, straight above the first waypoint
        assert len(obs.free_space) > 0
        np.testing.assert_allclose(obs.free_space[:, :2], waypoints[0, :2].reshape(1, 2)
                                   .repeat(len(obs.free_space), axis=0), atol=1e-12)
        assert "0 of 37" in obs.message


def test_slide_paper_interpolation_and_direction_blend(sphere):
    p = ProbeParams.paper()
    assert p.slide_paper_interpolation == 4
    n = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    action = Slide(waypoints=RADIUS * n, directions=-n)
    obs = RayProbe(sphere, p).execute(action)
    assert obs.n_contacts == 3 * 5 + 1
    # interpolated directions point at the centre, so contacts are on the sphere between
    np.testing.assert_allclose(np.linalg.norm(obs.contacts, axis=1), RADIUS, atol=1e-4)
    assert np.all(_mesh_distance(sphere, obs.contacts) < 1e-9)


def test_slide_skips_failed_samples(box):
    waypoints = np.array([[0.05, 0.0, 0.05], [0.2, 0.0, 0.05]])  # leaves the box at x = 0.1
    obs = RayProbe(box, ProbeParams(slide_spacing=0.01)).execute(
        Slide(waypoints=waypoints, directions=[[0.0, 0.0, -1.0]] * 2))
    assert obs.status == "contact"
    assert obs.n_contacts == 6  # x = 0.05 ... 0.10
    assert "10 of 16 slide samples found no contact" in obs.message
    obs = RayProbe(box).execute(Slide(waypoints=[[0.3, 0.3, 0.0]], directions=[[0, 0, -1.0]]))
    assert obs.status == "no_contact" and obs.n_contacts == 0


# --- noise, protocol, validation -------------------------------------------------------------


def test_contact_noise_is_seeded(box):
    p = ProbeParams(contact_noise_std=0.002, slide_spacing=0.001)
    action = Slide(waypoints=[[-0.09, 0.0, 0.05], [0.09, 0.0, 0.05]],
                   directions=[[0.0, 0.0, -1.0]] * 2)
    a = RayProbe(box, p, rng=np.random.default_rng(7)).execute(action)
    b = RayProbe(box, p, rng=np.random.default_rng(7)).execute(action)
    c = RayProbe(box, p, rng=np.random.default_rng(8)).execute(action)
    np.testing.assert_array_equal(a.contacts, b.contacts)
    assert not np.allclose(a.contacts, c.contacts)
    assert np.std(a.contacts[:, 2] - 0.05) == pytest.approx(0.002, rel=0.2)
    with pytest.raises(ValueError, match="rng"):
        RayProbe(box, p)


def test_protocol_names_and_errors(sphere):
    caster = RayCaster(sphere)
    for probe, name in ((RayProbe(caster), "ray"), (SphereProbe(sphere), "sphere")):
        assert isinstance(probe, Probe) and probe.name == name
        assert isinstance(probe.execute(Poke(target=[0, 0, RADIUS], direction=[0, 0, -1])),
                          Observation)
        with pytest.raises(ValueError, match="Poke or Slide"):
            probe.execute("poke")
    with pytest.raises(ValueError, match="Trimesh"):
        RayProbe([[0, 0, 0]])
    with pytest.raises(ValueError, match="tip_radius"):
        ProbeParams(tip_radius=0)
    with pytest.raises(ValueError, match="slide_paper_interpolation"):
        ProbeParams(slide_paper_interpolation=-1)


# --- real scanned meshes ----------------------------------------------------------------------


@pytest.mark.skipif(not (SCANNED / "cyl_w_closed_handle.stl").exists(),
                    reason="scanned meshes not available")
def test_probes_on_a_scanned_non_watertight_mesh():
    mesh = trimesh.load(SCANNED / "cyl_w_closed_handle.stl", force="mesh")
    mesh.apply_scale(1e-3)
    assert not mesh.is_watertight
    points, faces = trimesh.sample.sample_surface(mesh, 25, seed=4)
    normals = mesh.face_normals[faces]
    ray, ball = RayProbe(mesh), SphereProbe(mesh)
    hits = 0
    for target, n in zip(points, normals, strict=True):
        action = Poke(target=target, direction=-n)
        obs = ray.execute(action)
        assert obs.status == "contact"
        hits += 1
        assert _mesh_distance(mesh, obs.contacts)[0] < 1e-9
        tip_start = target + ProbeParams().approach_distance * n
        ray_travel = np.linalg.norm(obs.contacts[0] - tip_start)
        obs = ball.execute(action)
        # the sphere contains the ray tip's path, so it touches no later than the ray
        assert obs.status == "contact"
        centre = ball.stop_centres(action)
        assert (centre + 0.02 * action.direction - tip_start) @ action.direction <= (
            ray_travel + 1e-9)
        if "started inside" not in obs.message:
            assert _mesh_distance(mesh, centre)[0] == pytest.approx(0.02, abs=1e-9)
    assert hits == len(points)
    slide = Slide(waypoints=points[:3], directions=-normals[:3])
    obs = ray.execute(slide)
    assert obs.n_contacts > 3
