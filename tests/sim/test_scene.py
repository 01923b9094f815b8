"""The simulated in-hand scene, segmentation on it, obstructed probes and the CLI round trip.

Segmentation quality is measured on the raw captured points (before downsampling) with the
scene's ground truth: precision = object share of the points kept by ``segment_in_hand``
(``Segmentation.kept_mask``); recall = share of the object points that are kept, over the
object points *not* inside any gripper box inflated by κ (those are removed by definition of
Algorithm 1, whatever their label).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from gpatlas.actions import Observation, Poke, Slide
from gpatlas.cli import app
from gpatlas.geometry import OrientedBox
from gpatlas.perception.io import read_cloud, read_mesh
from gpatlas.perception.segment import SegmentParams, read_boxes, segment_in_hand
from gpatlas.sim.objects import make_object
from gpatlas.sim.obstructed import ObstructedProbe
from gpatlas.sim.obstruction import TABLE, first_obstruction, reachable_mask
from gpatlas.sim.probe import ProbeParams, RayProbe, SphereProbe
from gpatlas.sim.raycast import RayCaster
from gpatlas.sim.scene import (
    PART_CLUTTER,
    PART_GRIPPER,
    PART_OBJECT,
    PART_TABLE,
    InHandScene,
    SceneParams,
    make_in_hand_scene,
)

SCANNED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "scanned"
SEG_OBJECTS = ("mug", "jug", "kettle", "funnel", "bowl")  # one per seed


@pytest.fixture(scope="module")
def mug():
    return make_object("mug")


@pytest.fixture(scope="module")
def mug_scene(mug):
    return make_in_hand_scene(mug, SceneParams(), np.random.default_rng(0))


def _box_mesh(box: OrientedBox, grow: float = 0.0, scale: float = 1.0) -> trimesh.Trimesh:
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = box.rotation, box.center
    return trimesh.creation.box(extents=box.size * scale + 2 * grow, transform=transform)


def _in_any_box_mesh(points, boxes, grow=0.0, scale=1.0) -> np.ndarray:
    """Independent reference: trimesh's ray-parity containment of box meshes."""
    return np.any([_box_mesh(b, grow, scale).contains(points) for b in boxes], axis=0)


def _segment(scene: InHandScene, points, rng, boxes=None):
    params = SegmentParams(remove_plane=True, workspace_center=tuple(scene.workspace_center),
                           workspace_radius=scene.workspace_radius)
    boxes = scene.gripper_boxes if boxes is None else boxes
    return segment_in_hand(points, boxes, params, rng), params


def _precision_recall(scene, points, labels, seg, inflate):
    is_object = labels == PART_OBJECT
    in_box = np.any([b.contains(points, inflate) for b in scene.gripper_boxes], axis=0)
    kept = seg.kept_mask
    precision = np.count_nonzero(kept & is_object) / np.count_nonzero(kept)
    recall = np.count_nonzero(kept & is_object) / np.count_nonzero(is_object & ~in_box)
    return precision, recall


# ----------------------------------------------------------------------------- the scene


def test_gripper_grasps_the_object_from_two_sides(mug, mug_scene):
    p = mug_scene.params
    palm, plus, minus = mug_scene.gripper_boxes
    samples, _ = trimesh.sample.sample_surface(mug, 200_000, seed=np.random.default_rng(1))
    a = plus.rotation[:, 1]  # grasp axis (box axes are b, a, z)
    for finger, sign in ((plus, 1.0), (minus, -1.0)):
        inside = finger.contains(samples)
        assert inside.sum() > 20  # the finger penetrates the object
        inner = finger.center @ a - sign * finger.size[1] / 2
        depth = sign * (samples[inside] @ a - inner)
        # the footprint's ray grid finds the outermost point to ~0.1 mm
        assert abs(depth.max() - p.finger_penetration) < 1e-4
    assert not palm.contains(samples).any()  # the palm stays clear of the object
    # palm + fingers, exactly what is rendered
    np.testing.assert_allclose(plus.size, [p.finger_length, p.finger_thickness, p.finger_width])
    assert mug_scene.table_z == pytest.approx(mug.bounds[0, 2] - p.table_gap)


def test_scene_mesh_parts_and_clutter_outside_the_workspace(mug, mug_scene):
    labels = mug_scene.face_labels
    assert np.count_nonzero(labels == PART_OBJECT) == len(mug.faces)
    assert np.count_nonzero(labels == PART_GRIPPER) == 3 * 12
    assert np.count_nonzero(labels == PART_TABLE) == 12
    clutter = mug_scene.scene_mesh.triangles[labels == PART_CLUTTER].reshape(-1, 3)
    assert len(clutter) > 0
    centre, radius = mug_scene.workspace_center, mug_scene.workspace_radius
    assert np.linalg.norm(clutter - centre, axis=1).min() > radius
    assert np.linalg.norm(mug.vertices - centre, axis=1).max() < radius
    assert clutter[:, 2].min() == pytest.approx(mug_scene.table_z)  # resting on the table


def test_capture_labels_agree_with_the_part_surfaces(mug):
    scene = make_in_hand_scene(mug, SceneParams(depth_noise_std=0.0), np.random.default_rng(2))
    points, labels = scene.capture(np.random.default_rng(3))
    assert set(np.unique(labels)) == {PART_OBJECT, PART_GRIPPER, PART_TABLE, PART_CLUTTER}
    obj = points[labels == PART_OBJECT]
    _, dist, _ = trimesh.proximity.closest_point(mug, obj)
    assert dist.max() < 1e-6
    grip = points[labels == PART_GRIPPER]
    gaps = np.min([np.abs(trimesh.proximity.signed_distance(_box_mesh(b), grip))
                   for b in scene.gripper_boxes], axis=0)
    assert gaps.max() < 1e-6
    np.testing.assert_allclose(points[labels == PART_TABLE, 2], scene.table_z, atol=1e-9)


def test_the_gripper_occludes_part_of_the_object(mug, mug_scene):
    # Same pixels, object alone vs the whole scene: some object pixels are hidden by the hand.
    from gpatlas.sim.camera import DepthCamera

    camera = DepthCamera(mug_scene.params.camera_params())
    dirs = camera.pixel_directions(mug_scene.eye, mug_scene.target)
    origins = np.broadcast_to(mug_scene.eye, dirs.shape)
    _, _, alone = RayCaster(mug).first_hits(origins, dirs)
    _, _, face = mug_scene.caster_.first_hits(origins, dirs)
    sees_object = alone >= 0
    hidden = sees_object & (mug_scene.face_labels[face] == PART_GRIPPER) & (face >= 0)
    assert hidden.sum() >= 10
    assert hidden.sum() < 0.5 * sees_object.sum()


def test_the_scene_camera_carries_the_correlated_depth_error():
    params = SceneParams(depth_noise_correlated_std=0.003, depth_noise_correlation_px=5.0)
    camera = params.camera_params()
    assert (camera.depth_noise_correlated_std, camera.depth_noise_correlation_px) == (0.003, 5.0)
    assert SceneParams().camera_params().depth_noise_correlated_std == 0.0
    with pytest.raises(ValueError, match="depth_noise_correlation_px"):
        SceneParams(depth_noise_correlation_px=0)


def test_the_scene_camera_carries_the_flying_pixels():
    params = SceneParams(flying_pixel_fraction=0.4, flying_pixel_spread_m=0.03,
                         flying_pixel_jump_m=0.02)
    camera = params.camera_params()
    assert (camera.flying_pixel_fraction, camera.flying_pixel_spread_m,
            camera.flying_pixel_jump_m) == (0.4, 0.03, 0.02)
    assert SceneParams().camera_params().flying_pixel_fraction == 0.0
    with pytest.raises(ValueError, match="flying_pixel_fraction"):
        SceneParams(flying_pixel_fraction=-0.1)


def test_scene_params_are_validated(mug):
    with pytest.raises(ValueError, match="grasp_height_fraction"):
        SceneParams(grasp_height_fraction=1.5)
    with pytest.raises(ValueError, match="finger_penetration"):
        SceneParams(finger_penetration=0.05)
    with pytest.raises(ValueError, match="n_clutter"):
        SceneParams(n_clutter=-1)
    with pytest.raises(ValueError, match="grasp misses the object"):
        make_in_hand_scene(mug, SceneParams(palm_gap=0.5), np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        make_in_hand_scene(mug, SceneParams(), 0)


# ----------------------------------------------------------------------------- segmentation


@pytest.mark.parametrize("seed", range(5))
def test_segmentation_recall_and_precision_on_simulated_scenes(seed):
    rng = np.random.default_rng(seed)
    scene = make_in_hand_scene(make_object(SEG_OBJECTS[seed]), SceneParams(), rng)
    points, labels = scene.capture(rng)
    seg, params = _segment(scene, points, rng)
    precision, recall = _precision_recall(scene, points, labels, seg, params.inflate)
    assert precision >= 0.98 and recall >= 0.98, (precision, recall)
    kept = points[seg.kept_mask]
    assert not _in_any_box_mesh(kept, scene.gripper_boxes, scale=params.inflate).any()
    assert not np.isin(labels[seg.kept_mask], (PART_TABLE, PART_CLUTTER)).any()


def test_segmentation_needs_the_boxes_to_reach_the_precision():
    # Ablation: without the gripper boxes the same pipeline keeps the hand's points.
    rng = np.random.default_rng(0)
    scene = make_in_hand_scene(make_object("mug"), SceneParams(), rng)
    points, labels = scene.capture(rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "no robot boxes given"
        seg, params = _segment(scene, points, np.random.default_rng(0), boxes=[])
    precision, _ = _precision_recall(scene, points, labels, seg, params.inflate)
    assert precision < 0.9


@pytest.mark.skipif(not SCANNED.is_dir(), reason="scanned meshes not available")
def test_segmentation_with_a_real_scanned_mesh_as_the_held_object():
    mesh = read_mesh(SCANNED / "cyl_w_closed_handle.stl", units="mm")
    rng = np.random.default_rng(4)
    scene = make_in_hand_scene(mesh, SceneParams(), rng)
    points, labels = scene.capture(rng)
    seg, params = _segment(scene, points, rng)
    precision, recall = _precision_recall(scene, points, labels, seg, params.inflate)
    assert precision >= 0.98 and recall >= 0.98, (precision, recall)
    assert not _in_any_box_mesh(points[seg.kept_mask], scene.gripper_boxes,
                                scale=params.inflate).any()


# ----------------------------------------------------------------------------- obstruction


def test_first_obstruction_matches_dense_sampling():
    # Slow reference twin: sample every segment densely and test containment point by point.
    rng = np.random.default_rng(5)
    boxes = [OrientedBox(rng.uniform(-0.05, 0.05, 3), rng.uniform(0.02, 0.06, 3),
                         Rotation.random(random_state=i).as_matrix()) for i in range(3)]
    table_z, margin, n, k = -0.06, 0.004, 300, 2001
    origins = rng.uniform(-0.12, 0.12, (n, 3))
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t0, t1 = -0.02, 0.15
    t_hit, which = first_obstruction(origins, dirs, t0, t1, boxes, table_z, margin)
    ts = np.linspace(t0, t1, k)
    pts = origins[:, None] + ts[None, :, None] * dirs[:, None]
    grown = [OrientedBox(b.center, b.size + 2 * margin, b.rotation) for b in boxes]
    blocked = np.stack([g.contains(pts.reshape(-1, 3)).reshape(n, k) for g in grown]
                       + [pts[..., 2] < table_z + margin])
    first = np.where(blocked.any(axis=2), np.argmax(blocked, axis=2), k)  # (obstacles, n)
    ref_t = np.where(first.min(axis=0) < k, ts[np.minimum(first.min(axis=0), k - 1)], np.inf)
    step = ts[1] - ts[0]
    free = ~np.isfinite(ref_t)
    assert 20 < free.sum() < n - 20  # both outcomes are exercised
    clear = np.isfinite(t_hit) == ~free
    assert clear.mean() > 0.99  # grazing segments may differ by less than one sample
    both = np.isfinite(t_hit) & ~free
    assert np.all(np.abs(t_hit[both] - ref_t[both]) <= step + 1e-12)
    codes = np.append(np.arange(len(boxes)), TABLE)[np.argmin(first, axis=0)]
    assert np.mean(which[both] == codes[both]) > 0.99


class _Counting:
    """Records the actions that reach the wrapped probe."""

    def __init__(self, probe):
        self.probe, self.name, self.params, self.calls = probe, probe.name, probe.params, []

    def execute(self, action):
        self.calls.append(action)
        return self.probe.execute(action)


def test_poke_through_a_finger_is_infeasible_and_not_executed(mug, mug_scene):
    inner = _Counting(RayProbe(mug))
    probe = ObstructedProbe(inner, mug_scene.gripper_boxes, mug_scene.table_z)
    finger = mug_scene.gripper_boxes[1]
    a = finger.rotation[:, 1]
    target = finger.center - (finger.size[1] / 2 + 0.002) * a  # on the mug under the finger
    obs = probe.execute(Poke(target, -a))
    assert obs.status == "infeasible" and obs.message == "obstructed by gripper box 1"
    assert obs.n_contacts == 0 and inner.calls == []
    assert RayProbe(mug).execute(Poke(target, -a)).status == "contact"  # the bare probe would


def test_poke_from_below_the_table_is_infeasible(mug, mug_scene):
    probe = ObstructedProbe(RayProbe(mug), mug_scene.gripper_boxes, mug_scene.table_z)
    obs = probe.execute(Poke([-0.018, 0.0, 0.0], [0.0, 0.0, 1.0]))  # the mug's bottom, upwards
    assert obs.status == "infeasible" and obs.message == "below the table"
    obs = probe.execute(Poke([-0.018, 0.0, mug_scene.table_z - 0.01], [0.0, 0.0, -1.0]))
    assert obs.status == "infeasible" and obs.message == "below the table"


def test_free_poke_is_the_bare_probes_observation(mug, mug_scene):
    poke = Poke([0.03, 0.0, 0.08], [-1.0, 0.0, 0.0])  # the front, above the handle
    for bare in (RayProbe(mug), SphereProbe(mug)):
        obs = ObstructedProbe(bare, mug_scene.gripper_boxes, mug_scene.table_z).execute(poke)
        ref = bare.execute(poke)
        assert obs.status == "contact"
        np.testing.assert_array_equal(obs.contacts, ref.contacts)
        np.testing.assert_array_equal(obs.free_space, ref.free_space)


def test_travel_past_the_target_into_a_finger_touches_the_hand(mug, mug_scene):
    finger = mug_scene.gripper_boxes[1]
    a = finger.rotation[:, 1]
    outer = finger.center + finger.size[1] / 2 * a
    target = outer + 0.015 * a  # 1.5 cm in front of the finger: approach is free
    probe = ObstructedProbe(RayProbe(mug), mug_scene.gripper_boxes, mug_scene.table_z)
    obs = probe.execute(Poke(target, -a))
    assert obs.status == "infeasible" and obs.message == "touched gripper box 1"
    assert obs.n_contacts == 0 and len(obs.free_space) > 0
    # free space stops before the finger grown by the clearance; clearance measured to it
    start = target - probe.approach_distance * -a
    entry = np.linalg.norm(start - outer) - probe.clearance
    s = (obs.free_space - start) @ -a
    assert s.max() < entry
    np.testing.assert_allclose(obs.free_space_clearance, entry - s, atol=1e-9)
    assert not _in_any_box_mesh(obs.free_space, mug_scene.gripper_boxes, grow=0.005).any()


def test_sphere_tip_radius_is_part_of_the_obstacle(mug, mug_scene):
    finger = mug_scene.gripper_boxes[1]
    z = finger.center[2] + finger.size[2] / 2 + 0.012  # ray passes 12 mm above the finger
    poke = Poke([-0.018, 0.035, z], [0.0, -1.0, 0.0])
    boxes, table_z = mug_scene.gripper_boxes, mug_scene.table_z
    assert ObstructedProbe(RayProbe(mug), boxes, table_z).execute(poke).status == "contact"
    obs = ObstructedProbe(SphereProbe(mug), boxes, table_z).execute(poke)
    assert obs.status == "infeasible" and "gripper box 1" in obs.message


def test_slide_drops_obstructed_waypoints_and_keeps_the_rest(mug, mug_scene):
    # Around the mug's body at grasp height, from the front (+x) to under the +y finger.
    centre = np.array([-0.018, 0.0, 0.05])
    angles = np.radians(np.linspace(-40, 100, 15))
    ring = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
    slide = Slide(centre + 0.04 * ring, -ring)
    boxes, table_z = mug_scene.gripper_boxes, mug_scene.table_z
    inner = _Counting(RayProbe(mug, ProbeParams(report_normals=True)))
    obs = ObstructedProbe(inner, boxes, table_z).execute(slide)
    assert obs.contact_normals is not None and obs.contact_normals.shape == obs.contacts.shape
    free = reachable_mask(slide.waypoints, boxes, table_z, slide.directions, 0.05)
    assert 3 <= np.count_nonzero(~free) <= 12
    assert obs.status == "contact" and f"dropped {np.count_nonzero(~free)} of 15" in obs.message
    executed = np.concatenate([c.waypoints for c in inner.calls])
    np.testing.assert_array_equal(executed, slide.waypoints[free])
    assert obs.n_contacts > 0
    assert not _in_any_box_mesh(obs.contacts, boxes, grow=0.005).any()
    # everything blocked: nothing executed
    inner.calls.clear()
    blocked = Slide(slide.waypoints[~free], slide.directions[~free])
    obs = ObstructedProbe(inner, boxes, table_z).execute(blocked)
    assert obs.status == "infeasible" and inner.calls == []


def test_wrapped_probe_errors_pass_through(mug_scene):
    class Failing:
        name = "failing"

        def execute(self, action):
            return Observation(status="error", message="driver fault")

    probe = ObstructedProbe(Failing(), mug_scene.gripper_boxes, mug_scene.table_z,
                            approach_distance=0.05)
    obs = probe.execute(Poke([0.03, 0.0, 0.08], [-1.0, 0.0, 0.0]))
    assert obs.status == "error" and obs.message == "driver fault"
    with pytest.raises(ValueError, match="approach_distance"):
        ObstructedProbe(Failing(), mug_scene.gripper_boxes, mug_scene.table_z)


def test_reachable_mask_marks_the_surface_under_the_fingers(mug, mug_scene):
    points, faces = trimesh.sample.sample_surface(mug, 20_000, seed=np.random.default_rng(6))
    dirs = -mug.face_normals[faces]
    boxes, table_z = mug_scene.gripper_boxes, mug_scene.table_z
    reach = reachable_mask(points, boxes, table_z, dirs, 0.05)
    under = _in_any_box_mesh(points, boxes[1:], grow=0.005)
    assert under.sum() > 50 and not reach[under].any()
    bottom = (dirs[:, 2] > 0.99) & (points[:, 2] < 1e-3)  # the base, touched upwards
    assert bottom.sum() > 50 and not reach[bottom].any()
    front = (points[:, 0] > 0.0) & (dirs[:, 0] < -0.9) & (points[:, 2] > 0.07)
    assert front.sum() > 20 and reach[front].all()
    assert 0.3 < reach.mean() < 0.98
    # the same rule as ObstructedProbe's pre-check
    probe = ObstructedProbe(RayProbe(mug), boxes, table_z)
    sample = np.random.default_rng(7).choice(len(points), 40, replace=False)
    for i in sample:
        obs = probe.execute(Poke(points[i], dirs[i]))
        prechecked = obs.status == "infeasible" and obs.message.startswith(("obstructed", "below"))
        assert prechecked == (not reach[i])


# ----------------------------------------------------------------------------- CLI


def test_cli_scene_then_segment_round_trip(tmp_path):
    runner = CliRunner()
    folder = tmp_path / "scene"
    res = runner.invoke(app, ["scene", "--object", "mug", "--out", str(folder), "--seed", "3"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    points = read_cloud(folder / "scene.pcd")
    labels = np.load(folder / "labels.npy")
    assert len(points) == len(labels) == info["points"]
    assert info["by_part"]["object"] == np.count_nonzero(labels == PART_OBJECT) > 0
    assert len(read_boxes(folder / "boxes.json")) == 3
    out = tmp_path / "object.ply"
    args = info["segment"].split()[1:]
    args[args.index("--out") + 1] = str(out)
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    obj = read_cloud(out)
    assert summary["object_points"] == len(obj) > 100
    assert sum(summary["removed"].values()) + len(obj) == len(points)
    assert summary["removed"]["robot"] > 0 and summary["removed"]["plane"] > 0
    # the object cloud is the mug: every point near its surface (noise, voxel centroids)
    _, dist, _ = trimesh.proximity.closest_point(make_object("mug"), obj)
    assert np.quantile(dist, 0.98) < 0.004


def test_cli_segment_bad_boxes_file_exits_2(tmp_path):
    runner = CliRunner()
    cloud = tmp_path / "scene.xyz"
    np.savetxt(cloud, np.random.default_rng(0).normal(size=(50, 3)))
    boxes = tmp_path / "boxes.json"
    boxes.write_text('{"boxes": [{"center": [0, 0, 0], "size": [0.1, -1, 0.1]}]}')
    res = runner.invoke(app, ["segment", "--scene", str(cloud), "--boxes", str(boxes),
                              "--out", str(tmp_path / "o.pcd")])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "boxes.json: boxes[0]" in lines[0] and "size" in lines[0]
    assert not (tmp_path / "o.pcd").exists()
    boxes.write_bytes(b"\xb0\x00\xff")
    res = runner.invoke(app, ["segment", "--scene", str(cloud), "--boxes", str(boxes),
                              "--out", str(tmp_path / "o.pcd")])
    assert res.exit_code == 2 and "not a UTF-8 JSON text file" in res.stderr
