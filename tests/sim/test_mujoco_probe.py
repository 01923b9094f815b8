"""The MuJoCo fingertip probe: force-threshold contact, measured normals, concave objects,
free objects, slides, and the probe contract (the explorer runs with it unchanged)."""

import json
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from gpatlas.actions import Poke, Probe, Slide
from gpatlas.sim.mujoco_probe import FreeObjectMujocoProbe, MujocoProbe, MujocoProbeParams
from gpatlas.sim.objects import make_object
from gpatlas.sim.probe import ProbeParams, SphereProbe

mujoco = pytest.importorskip("mujoco")

NORMALS = ProbeParams(report_normals=True)
#: The stated tolerance of a contact point (docs/probes.md): the tip stops a fraction of a
#: millimetre into the soft contact when the force reaches 1 N.
TOLERANCE_M = 1e-3


@pytest.fixture(scope="module")
def box():
    """A 10 x 10 x 5 cm box standing on z = 0 (top face at z = 0.05)."""
    mesh = trimesh.creation.box([0.1, 0.1, 0.05])
    mesh.apply_translation([0, 0, 0.025])
    return mesh


@pytest.fixture(scope="module")
def bowl():
    return make_object("bowl")


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b),
                                              -1, 1))))


def test_force_threshold_on_a_flat_box(box):
    probe = MujocoProbe(box, NORMALS)
    assert isinstance(probe, Probe) and probe.name == "mujoco"
    obs = probe.execute(Poke([0.01, -0.02, 0.05], [0, 0, -1]))
    assert obs.status == "contact" and obs.n_contacts == 1
    contact = obs.contacts[0]
    assert abs(contact[2] - 0.05) < TOLERANCE_M  # on the top face
    np.testing.assert_allclose(contact[:2], [0.01, -0.02], atol=1e-4)
    assert _angle_deg(obs.contact_normals[0], [0, 0, 1]) < 2.0
    # declared at the first reading above 1 N (the force grows by far less than 1 N a step)
    assert 1.0 < obs.contact_forces[0] < 1.5
    # free space: the leading point's positions along the approach, clearances to the stop
    exact = SphereProbe(box, NORMALS).execute(Poke([0.01, -0.02, 0.05], [0, 0, -1]))
    assert obs.free_space.shape[0] == exact.free_space.shape[0] >= 3
    np.testing.assert_allclose(obs.free_space, exact.free_space)
    np.testing.assert_allclose(obs.free_space_clearance, exact.free_space_clearance,
                               atol=TOLERANCE_M)
    # a higher threshold: declared at a higher force, still on the face
    hard = MujocoProbe(box, NORMALS, physics=MujocoProbeParams(contact_force=5.0,
                                                               slide_force=5.0))
    pressed = hard.execute(Poke([0.01, -0.02, 0.05], [0, 0, -1]))
    assert 5.0 < pressed.contact_forces[0] < 6.0
    assert abs(pressed.contacts[0, 2] - 0.05) < TOLERANCE_M


def test_oblique_poke_normal_tilts_within_the_friction_cone(box):
    friction = 0.5
    probe = MujocoProbe(box, NORMALS, physics=MujocoProbeParams(friction=friction))
    d = np.array([1.0, 0.0, -1.0]) / np.sqrt(2)
    obs = probe.execute(Poke([0, 0, 0.05], d))
    # the contact point is still exact (intrinsic contact sensing)...
    assert abs(obs.contacts[0, 2] - 0.05) < TOLERANCE_M
    # ...while the force direction leans against the approach, at most atan(friction)
    tilt = _angle_deg(obs.contact_normals[0], [0, 0, 1])
    assert 5.0 < tilt <= np.degrees(np.arctan(friction)) + 0.5
    assert obs.contact_normals[0] @ d < -np.cos(np.radians(45))  # tilted towards -d
    frictionless = MujocoProbe(box, NORMALS, physics=MujocoProbeParams(friction=0.0))
    assert _angle_deg(frictionless.execute(Poke([0, 0, 0.05], d)).contact_normals[0],
                      [0, 0, 1]) < 1.0


def test_no_contact_and_travel_limit(box):
    params = ProbeParams(max_travel=0.02)
    obs = MujocoProbe(box, params).execute(Poke([0.3, 0, 0.05], [0, 0, -1]))  # beside it
    exact = SphereProbe(box, params).execute(Poke([0.3, 0, 0.05], [0, 0, -1]))
    assert obs.status == "no_contact" and obs.n_contacts == 0
    np.testing.assert_allclose(obs.free_space, exact.free_space)
    np.testing.assert_allclose(obs.free_space_clearance, exact.free_space_clearance)
    # aimed 3 cm above the top face with 2 cm of travel past the target: the tip stops short
    short = MujocoProbe(box, params).execute(Poke([0, 0, 0.08], [0, 0, -1]))
    assert short.status == "no_contact"
    assert short.free_space_clearance[0] == pytest.approx(params.travel)


def test_started_inside_reports_the_closest_point(box):
    obs = MujocoProbe(box, ProbeParams(approach_distance=0.01)).execute(
        Poke([0, 0, 0.03], [0, 0, -1]))  # the tip starts 1 cm inside the box
    assert obs.status == "contact" and obs.message == "started inside"
    assert obs.free_space.shape == (0, 3)


def test_concave_bowl_poked_from_inside_gets_the_inner_wall(bowl):
    # From the bowl's axis towards its wall: a convex-hull collision would stop at the rim's
    # hull (never reaching inside); the flex triangles give the inner wall.
    action = Poke([0.04, 0.0, 0.045], [1.0, 0.0, 0.0])
    obs = MujocoProbe(bowl, NORMALS).execute(action)
    exact = SphereProbe(bowl, NORMALS).execute(action)
    assert obs.status == "contact"
    _, dist, face = trimesh.proximity.closest_point(bowl, obs.contacts)
    assert dist[0] < TOLERANCE_M
    assert np.linalg.norm(obs.contacts[0] - exact.contacts[0]) < 1.5 * TOLERANCE_M
    assert bowl.face_normals[face[0]][0] < -0.5  # the inner wall faces the axis
    assert obs.contact_normals[0][0] < -0.5


def test_free_object_moves_clamped_does_not(box):
    light = dict(object_mass=0.05, friction=0.2)
    push = Poke([-0.05, 0.0, 0.025], [1.0, 0.0, 0.0])  # into the -x side face
    clamped = MujocoProbe(box, NORMALS, physics=MujocoProbeParams(**light))
    obs = clamped.execute(push)
    assert obs.status == "contact" and clamped.displacement() == 0.0
    np.testing.assert_array_equal(clamped.poses_[0]["position"], 0.0)
    free = MujocoProbe(box, NORMALS, physics=MujocoProbeParams(mode="free", **light))
    moved = free.execute(push)
    # 0.2 * 0.05 kg * g = 0.1 N of friction never builds 1 N: the tip pushes the box along
    assert moved.status == "no_contact"
    assert free.displacement() > 0.05
    assert len(free.poses_) == 1 and free.poses_[0]["position"][0] > 0.05
    # a heavy box on a grippy table holds still under the same push: a contact
    heavy = FreeObjectMujocoProbe(box, NORMALS, physics=MujocoProbeParams(mode="free",
                                                                          object_mass=1.0))
    assert heavy.execute(push).status == "contact"
    assert heavy.displacement() < 1e-3
    default = FreeObjectMujocoProbe(box)  # --probe mujoco-free
    assert default.name == "mujoco-free" and default.physics == MujocoProbeParams(mode="free")


def test_slide_keeps_contact_with_the_set_force(box):
    physics = MujocoProbeParams(slide_force=2.0)
    obs = MujocoProbe(box, NORMALS, physics=physics).execute(
        Slide([[-0.03, 0.0, 0.05], [0.03, 0.0, 0.05]], [[0, 0, -1], [0, 0, -1]]))
    assert obs.status == "contact" and obs.n_contacts == 13  # 6 cm every 5 mm
    assert obs.message == "0 of 13 slide samples found no contact (skipped)"
    np.testing.assert_allclose(obs.contacts[:, 2], 0.05, atol=TOLERANCE_M)
    np.testing.assert_allclose(obs.contacts[:, 0], np.linspace(-0.03, 0.03, 13), atol=1e-3)
    # the first sample is the poke (force just above 1 N); then the servo holds ~2 N
    assert obs.contact_forces[0] < 1.5
    np.testing.assert_allclose(obs.contact_forces[1:], 2.0, rtol=0.08)  # crossing edges: +6 %
    # sliding drags the force direction back by the friction: no more than atan(0.5)
    tilts = [_angle_deg(n, [0, 0, 1]) for n in obs.contact_normals]
    assert max(tilts) <= np.degrees(np.arctan(0.5)) + 0.5


def test_slide_off_an_edge_skips_the_samples_without_contact(box):
    obs = MujocoProbe(box, ProbeParams(max_travel=0.01)).execute(
        Slide([[0.03, 0.0, 0.05], [0.12, 0.0, 0.05]], [[0, 0, -1], [0, 0, -1]]))
    assert obs.status == "contact"
    n = obs.message.split(" of ")[0]
    # past the edge the sphere rests on it: no contact is ever felt beyond the box
    assert 0 < int(n) < 19 and obs.contacts[:, 0].max() < 0.05 + TOLERANCE_M


def test_same_actions_same_observations(box):
    physics = MujocoProbeParams(force_noise_std=0.05)
    actions = [Poke([0, 0, 0.05], [0.3, 0.1, -1]), Slide([[0, 0, 0.05], [0.02, 0.01, 0.05]],
                                                         [[0, 0, -1], [0, 0, -1]])]
    runs = []
    for _ in range(2):
        probe = MujocoProbe(box, NORMALS, rng=np.random.default_rng(4), physics=physics)
        runs.append([probe.execute(a).to_dict() for a in actions])
    assert runs[0] == runs[1]
    with pytest.raises(ValueError, match="force noise needs rng"):
        MujocoProbe(box, physics=physics).execute(actions[0])


def test_bad_inputs_are_refused(box):
    with pytest.raises(ValueError, match=r"trimesh\.Trimesh or RayCaster, got ndarray"):
        MujocoProbe(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="physics must be a MujocoProbeParams"):
        MujocoProbe(box, physics=ProbeParams())
    with pytest.raises(ValueError, match=r"slide_force \(0.5\) must be >= contact_force"):
        MujocoProbeParams(slide_force=0.5)
    with pytest.raises(ValueError, match="cannot execute str"):
        MujocoProbe(box).execute("poke")


def test_the_explorer_runs_unchanged_with_the_probe():
    from gpatlas.explore.loop import Explorer, StopCriteria
    from gpatlas.explore.strategies import MaxVariance
    from gpatlas.geometry import fibonacci_sphere

    centre, radius = np.array([0.0, 0.0, 0.05]), 0.05
    ball = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    ball.apply_translation(centre)
    d = fibonacci_sphere(240)
    cap = centre + radius * d[d[:, 2] > 0.3]  # the camera saw the top only
    explorer = Explorer(MaxVariance(resolution=24), stop=StopCriteria(max_touches=3),
                        rng=0).start(cap)
    result = explorer.run(MujocoProbe(ball, NORMALS))
    assert result.touches == 3
    felt = np.vstack([r.observation.contacts for r in result.records])
    assert felt.shape[0] >= 1
    np.testing.assert_allclose(np.linalg.norm(felt - centre, axis=1), radius,
                               atol=TOLERANCE_M + 1e-3)  # + the icosphere's facets


@pytest.mark.slow
def test_a_simulated_run_with_the_mujoco_probe_matches_the_sphere_probe(tmp_path):
    from gpatlas.eval.run import RunSpec, run_simulated
    from gpatlas.gp.surface import SurfaceParams
    from gpatlas.presets import get_preset

    p = get_preset("default")
    p = p.with_(stop=replace(p.stop, max_touches=3, variance_target=0.02),
                history_resolution=0, surface=SurfaceParams(resolution=40))
    runs, first = {}, {}
    for probe in ("mujoco", "sphere"):
        out = tmp_path / probe
        runs[probe] = run_simulated(RunSpec("mug", "atlas-slide", p, seed=0, probe=probe),
                                    make_object("mug"), out)
        first[probe] = json.loads((out / "touches.json").read_text())[0]
    assert runs["mujoco"]["probe"] == "mujoco" and runs["mujoco"]["touches"] == 3
    assert runs["mujoco"]["contacts"] > 0
    assert "object_moved_m" not in runs["mujoco"] and "probe_physics" not in runs["sphere"]
    assert runs["mujoco"]["probe_physics"] == MujocoProbeParams().to_dict()  # the press limit too
    # The same model plans the same first slide, and the same tip geometry first touches the
    # surface where the exact sweep does; along the slide the dragged tip stays near the
    # sphere probe's contacts (friction and the servo's lag part them by millimetres). Without
    # MujocoProbeParams.slide_press_limit they parted by up to 7 cm: the first sample meets
    # the mug's inner wall from inside the cavity, and when the path turned the pressing tip
    # crossed the cavity to the opposite wall (issue #15).
    assert first["mujoco"]["action"] == first["sphere"]["action"]
    a, b = (np.array(first[k]["observation"]["contacts"]) for k in ("mujoco", "sphere"))
    assert len(a) == len(b) > 10
    assert np.linalg.norm(a[0] - b[0]) < 1.5e-3
    assert np.median(np.linalg.norm(a - b, axis=1)) < 0.015


@pytest.mark.slow
def test_a_run_with_a_free_object_records_its_motion(tmp_path):
    from gpatlas.eval.run import RunSpec, run_simulated
    from gpatlas.gp.surface import SurfaceParams
    from gpatlas.presets import get_preset

    p = get_preset("default")
    p = p.with_(stop=replace(p.stop, max_touches=2, variance_target=0.02),
                history_resolution=0, surface=SurfaceParams(resolution=40))
    spec = RunSpec("mug", "atlas-poke", p, seed=0, probe="mujoco-free")
    result = run_simulated(spec, make_object("mug"), tmp_path)
    assert result["probe"] == "mujoco-free" and len(result["object_poses"]) == 2
    assert result["object_moved_m"] >= 0.0
    assert set(result["object_poses"][0]) == {"position", "quaternion"}
    with pytest.raises(ValueError, match="'mujoco-free' cannot be resumed"):
        run_simulated(spec, make_object("mug"), tmp_path, resume=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mug", "bowl"])
def test_contacts_match_the_exact_sphere_sweep(name):
    """The collision representation's tolerance: poke points sampled on the object along
    their inward normals (and 30 degrees off), the MuJoCo contact vs the exact sweep."""
    mesh = make_object(name)
    rng = np.random.default_rng(0)
    points, faces = trimesh.sample.sample_surface(mesh, 80, seed=1)
    probe, exact = MujocoProbe(mesh, NORMALS), SphereProbe(mesh, NORMALS)
    errors, tilts = [], []
    for point, face in zip(points, faces, strict=True):
        n = mesh.face_normals[face]
        d = -n + np.tan(np.radians(30)) * np.cross(n, rng.normal(size=3)) * rng.uniform()
        action = Poke(point + 0.01 * n, d)
        a, b = probe.execute(action), exact.execute(action)
        assert a.status == b.status
        if a.status == "contact" and not b.message:
            errors.append(trimesh.proximity.closest_point(mesh, a.contacts)[1][0])
            tilts.append(_angle_deg(a.contact_normals[0], b.contact_normals[0]))
    assert len(errors) >= 40  # the others started inside (a wall or the handle behind)
    assert max(errors) < TOLERANCE_M, max(errors)
    # the force direction is within the friction cone of the contact's facets: the exact
    # normal is one facet's, the contact spans several (3.75 degrees apart on the built-ins)
    assert max(tilts) <= np.degrees(np.arctan(0.5)) + 4.0, max(tilts)
