"""Tests of gpatlas.perception.segment on synthetic scenes with known labels."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from gpatlas.geometry import OrientedBox
from gpatlas.perception.segment import (
    REASONS,
    SegmentParams,
    ransac_plane,
    read_boxes,
    segment_in_hand,
    segment_tabletop,
)

RADIUS = 0.06
CENTER = np.array([0.02, -0.01, 0.30])
TABLE_Z = CENTER[2] - 0.07  # 1 cm below the sphere
OBJECT, GRIPPER, TABLE, CLUTTER, BELOW, NONFINITE = range(6)


def _sphere(rng, n, center):
    v = rng.normal(size=(n, 3))
    return center + RADIUS * v / np.linalg.norm(v, axis=1, keepdims=True)


def _box_surface(rng, box, n):
    """``n`` points uniformly on the faces of ``box`` (area-weighted)."""
    s = box.size
    areas = np.array([s[1] * s[2], s[0] * s[2], s[0] * s[1]])
    axis = rng.choice(3, size=n, p=areas / areas.sum())
    local = (rng.random((n, 3)) - 0.5) * s
    side = rng.choice([-0.5, 0.5], size=n)
    local[np.arange(n), axis] = side * s[axis]
    return box.center + local @ box.rotation.T


def _gripper():
    """Two fingers squeezing the sphere from ±x (3 mm into it), a palm above."""
    fx, fy, fz, pen = 0.015, 0.02, 0.10, 0.003
    boxes = []
    for sign, angle in ((1, 20.0), (-1, -15.0)):
        rot = Rotation.from_euler("x", angle, degrees=True).as_matrix()
        c = CENTER + [sign * (RADIUS - pen + fx / 2), 0.0, 0.0] + rot @ [0.0, 0.0, 0.015]
        boxes.append(OrientedBox(c, [fx, fy, fz], rot))
    boxes.append(OrientedBox(CENTER + np.array([0.0, 0.0, RADIUS + 0.02]), [0.16, 0.04, 0.03]))
    return boxes


def _table(rng, n, z, noise=0.001, half=0.3):
    xy = CENTER[:2] + (rng.random((n, 2)) - 0.5) * 2 * half
    return np.column_stack([xy, z + rng.normal(0.0, noise, n)])


def _blobs(rng, centers, n_each, sigma=0.01):
    return np.concatenate([c + rng.normal(0.0, sigma, (n_each, 3)) for c in centers])


def _in_hand_scene(seed):
    """Scene points and labels; object points hidden inside a finger are never seen."""
    rng = np.random.default_rng(seed)
    boxes = _gripper()
    obj = _sphere(rng, 4000, CENTER)
    obj = obj[~np.any([b.contains(obj) for b in boxes], axis=0)]
    grip = np.concatenate([_box_surface(rng, b, 1500) for b in boxes])
    table = _table(rng, 8000, TABLE_Z)
    clutter = _blobs(rng, CENTER + np.array([[0.2, 0, -0.055], [-0.15, 0.12, -0.055]]), 400)
    bad = CENTER + rng.normal(0.0, 0.02, (21, 3))  # one bad coordinate per row, any column
    bad[np.arange(21), np.arange(21) % 3] = np.tile([np.nan, np.inf, -np.inf], 7)
    parts = [obj, grip, table, clutter, bad]
    labels = np.concatenate([np.full(len(p), k) for k, p in zip(
        (OBJECT, GRIPPER, TABLE, CLUTTER, NONFINITE), parts, strict=True)])
    scene = np.concatenate(parts)
    order = rng.permutation(len(scene))
    return scene[order], labels[order], boxes


def _full_params(**kw):
    return SegmentParams(remove_plane=True, workspace_center=CENTER, workspace_radius=0.1, **kw)


def _precision_recall(kept, is_object):
    hit = np.count_nonzero(kept & is_object)
    return hit / np.count_nonzero(kept), hit / np.count_nonzero(is_object)


def _in_any(points, boxes, inflate):
    return np.any([b.contains(points, inflate) for b in boxes], axis=0)


# --------------------------------------------------------------------------- boxes files


def test_read_boxes_reads_file(tmp_path):
    boxes = _gripper()
    path = tmp_path / "boxes.json"
    path.write_text(json.dumps({"boxes": [b.to_dict() for b in boxes]}))
    assert read_boxes(path) == boxes


_GOOD = {"center": [0, 0, 0], "size": [1, 1, 1]}
_FLIP = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{"boxes": [', "invalid JSON"),
        ("[1, 2]", "expected a JSON object"),
        ('{"box": []}', "expected a JSON object"),
        (json.dumps({"boxes": [_GOOD, {"size": [1, 1, 1]}]}), r"boxes\[1\]: missing key 'center'"),
        (json.dumps({"boxes": [_GOOD, {**_GOOD, "size": [1, 1]}]}), r"boxes\[1\]: size .*shape"),
        (json.dumps({"boxes": [_GOOD, {**_GOOD, "size": [1, 0, 1]}]}), r"boxes\[1\]: size .*> 0"),
        (json.dumps({"boxes": [_GOOD, {**_GOOD, "center": "abc"}]}), r"boxes\[1\]: center"),
        (json.dumps({"boxes": [{**_GOOD, "rotation": [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]}]}),
         r"boxes\[0\]: rotation must be orthonormal"),
        (json.dumps({"boxes": [{**_GOOD, "rotation": _FLIP}]}), r"boxes\[0\]: .*det \+1"),
        (json.dumps({"boxes": [{**_GOOD, "rotation": [[1, 0, 0], [0, 1, 0]]}]}),
         r"boxes\[0\]: rotation must have shape"),
        (json.dumps({"boxes": [{**_GOOD, "rot": np.eye(3).tolist()}]}), r"unknown key.*'rot'"),
        (json.dumps({"boxes": [[0, 0, 0]]}), r"boxes\[0\]: a box must be a JSON object"),
    ],
)
def test_read_boxes_bad_files_name_file_and_entry(tmp_path, text, match):
    path = tmp_path / "robot_boxes.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        read_boxes(path)
    assert "robot_boxes.json" in str(info.value)


# --------------------------------------------------------------------------- parameters


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"inflate": 0.9}, "inflate"),
        ({"voxel_size": 0.0}, "voxel_size"),
        ({"plane_distance": -1.0}, "plane_distance"),
        ({"plane_iterations": 0}, "plane_iterations"),
        ({"min_points": 2.5}, "min_points"),
        ({"remove_plane": "yes"}, "remove_plane"),
        ({"workspace_radius": 0.1}, "together"),
        ({"workspace_center": [0, 0], "workspace_radius": 0.1}, "workspace_center"),
        ({"workspace_center": [0, 0, 0], "workspace_radius": 0.0}, "workspace_radius"),
    ],
)
def test_params_validate(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SegmentParams(**kwargs)


# --------------------------------------------------------------------------- RANSAC


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_finds_tilted_plane_among_outliers(seed):
    rng = np.random.default_rng(seed)
    normal = Rotation.random(random_state=seed).apply([0.0, 0.0, 1.0])
    u, v = np.linalg.svd(normal[None, :])[2][1:]
    ab = rng.uniform(-0.3, 0.3, (2000, 2))
    on_plane = 0.5 * normal + ab @ np.stack([u, v]) + rng.normal(0, 0.001, 2000)[:, None] * normal
    above = 0.5 * normal + rng.uniform(-0.3, 0.3, (1500, 3)) + 0.4 * normal  # 43 % outliers
    plane = ransac_plane(np.concatenate([on_plane, above]), 0.005, 200, rng)
    assert np.degrees(np.arccos(min(1.0, plane[:3] @ normal))) < 2.0  # oriented towards `above`
    assert abs(plane[3] + 0.5) < 0.003


def test_ransac_degenerate_inputs_return_none():
    rng = np.random.default_rng(0)
    assert ransac_plane(np.zeros((2, 3)), 0.01, 10, rng) is None
    assert ransac_plane(np.ones((50, 3)), 0.01, 10, rng) is None


# --------------------------------------------------------------------------- in-hand


@pytest.mark.parametrize("seed", range(5))
def test_in_hand_precision_recall(seed):
    scene, labels, boxes = _in_hand_scene(seed)
    seg = segment_in_hand(scene, boxes, _full_params(), np.random.default_rng(seed))
    precision, recall = _precision_recall(seg.kept_mask, labels == OBJECT)
    assert precision >= 0.98 and recall >= 0.98, (precision, recall)
    assert seg.plane is not None and abs(seg.plane[2]) > np.cos(np.radians(2.0))


def test_in_hand_every_stage_is_needed():
    scene, labels, boxes = _in_hand_scene(7)
    rng = np.random.default_rng(7)
    partial = [
        SegmentParams(workspace_center=CENTER, workspace_radius=0.1),  # no plane removal
        SegmentParams(remove_plane=True),  # no workspace crop
    ]
    for params in partial:
        precision, _ = _precision_recall(segment_in_hand(scene, boxes, params, rng).kept_mask,
                                         labels == OBJECT)
        assert precision < 0.95
    precision, _ = _precision_recall(segment_in_hand(scene, [boxes[0]], _full_params(), rng)
                                     .kept_mask, labels == OBJECT)
    assert precision < 0.95  # the other boxes' points remain


def test_in_hand_counts_reference_twin():
    scene, labels, boxes = _in_hand_scene(3)
    params = _full_params()
    seg = segment_in_hand(scene, boxes, params, np.random.default_rng(3))
    assert set(seg.removed) == set(REASONS)
    assert sum(seg.removed.values()) + len(seg.points) == len(scene)
    assert seg.removed["nonfinite"] == np.count_nonzero(labels == NONFINITE)
    finite = scene[labels != NONFINITE]
    robot = np.zeros(len(finite), dtype=bool)  # slow twin: each point against trimesh meshes
    for b in boxes:
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = b.rotation, b.center
        robot |= trimesh.creation.box(extents=b.size * params.inflate, transform=transform) \
            .contains(finite)
    assert seg.removed["robot"] == np.count_nonzero(robot)
    rest = finite[~robot]
    signed = rest @ seg.plane[:3] + seg.plane[3]
    assert seg.removed["plane"] == np.count_nonzero(np.abs(signed) <= params.plane_distance)
    rest = rest[np.abs(signed) > params.plane_distance]
    outside = np.linalg.norm(rest - CENTER, axis=1) > 0.1
    assert seg.removed["workspace"] == np.count_nonzero(outside)
    assert seg.removed["cluster"] == 0
    assert seg.kept_mask.sum() == len(rest) - outside.sum()


def test_in_hand_box_points_never_survive_and_voxels_respected():
    scene, _, boxes = _in_hand_scene(4)
    params = _full_params(voxel_size=0.004)
    seg = segment_in_hand(scene, boxes, params, np.random.default_rng(4))
    kept = scene[seg.kept_mask]
    assert not _in_any(kept, boxes, params.inflate).any()
    keys = np.floor(seg.points / params.voxel_size).astype(np.int64)
    occupied = np.unique(np.floor(kept / params.voxel_size).astype(np.int64), axis=0)
    assert len(np.unique(keys, axis=0)) == len(seg.points) == len(occupied)
    assert len(seg.points) < 0.8 * len(kept)
    assert seg.removed["downsample"] == len(kept) - len(seg.points)


def test_in_hand_nothing_left_raises():
    scene, _, _ = _in_hand_scene(0)
    everything = OrientedBox(CENTER, [5.0, 5.0, 5.0])
    with pytest.raises(ValueError, match=r"segmentation left 0 object points: .*robot="):
        segment_in_hand(scene, [everything], SegmentParams(), np.random.default_rng(0))
    few = CENTER + np.random.default_rng(0).normal(0, 0.05, (5, 3))
    with pytest.raises(ValueError, match="min_points=10"):
        segment_in_hand(few, [everything], SegmentParams(), np.random.default_rng(0))


def test_in_hand_without_boxes_warns_and_keeps_robot():
    scene, labels, _ = _in_hand_scene(1)
    with pytest.warns(UserWarning, match="no robot boxes given"):
        seg = segment_in_hand(scene, [], _full_params(), np.random.default_rng(1))
    assert seg.removed["robot"] == 0
    assert np.all(seg.kept_mask[labels == GRIPPER] | (np.linalg.norm(
        scene[labels == GRIPPER] - CENTER, axis=1) > 0.1))


def test_in_hand_rejects_bad_arguments():
    scene, _, boxes = _in_hand_scene(0)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"scene must have shape \(n, 3\)"):
        segment_in_hand(scene[:, :2], boxes, SegmentParams(), rng)
    with pytest.raises(TypeError, match="Generator"):
        segment_in_hand(scene, boxes, SegmentParams(), 0)
    with pytest.raises(TypeError, match="OrientedBox"):
        segment_in_hand(scene, [{"center": [0, 0, 0]}], SegmentParams(), rng)


# --------------------------------------------------------------------------- tabletop


def _tabletop_scene(seed):
    """Sphere resting on a tilted table, clutter on it, a larger blob below it (the floor)."""
    rng = np.random.default_rng(seed)
    tilt = Rotation.from_euler("xy", [8.0, -5.0], degrees=True)
    obj = _sphere(rng, 2000, CENTER)
    table = _table(rng, 6000, CENTER[2] - RADIUS)
    clutter = _blobs(rng, CENTER + np.array([[0.15, 0.05, -0.04], [-0.1, -0.15, -0.04],
                                             [0.0, 0.2, -0.04]]), 400)
    below = _blobs(rng, [CENTER - [0.0, 0.0, 0.3]], 2500, sigma=0.03)
    parts = [obj, table, clutter, below]
    labels = np.concatenate([np.full(len(p), k) for k, p in zip(
        (OBJECT, TABLE, CLUTTER, BELOW), parts, strict=True)])
    scene = tilt.apply(np.concatenate(parts) - CENTER) + CENTER
    return scene, labels, tilt.apply([0.0, 0.0, 1.0])


@pytest.mark.parametrize("seed", range(3))
def test_tabletop_recovers_object_cluster(seed):
    scene, labels, up = _tabletop_scene(seed)
    params = SegmentParams()
    for seed_point in (None, CENTER + 0.01):
        seg = segment_tabletop(scene, params, np.random.default_rng(seed), seed_point=seed_point)
        assert np.degrees(np.arccos(seg.plane[:3] @ up)) < 2.0
        height = scene @ seg.plane[:3] + seg.plane[3]
        clear = (labels == OBJECT) & (height > 2 * params.plane_distance)
        assert np.count_nonzero(seg.kept_mask & clear) >= 0.99 * np.count_nonzero(clear)
        assert np.count_nonzero(seg.kept_mask & (labels != OBJECT)) <= 0.01 * seg.kept_mask.sum()
        assert np.all(~seg.kept_mask[labels == BELOW])
        assert sum(seg.removed.values()) + len(seg.points) == len(scene)
        on_table = (labels == CLUTTER) & (height > params.plane_distance)
        assert seg.removed["cluster"] == np.count_nonzero(on_table)


def test_tabletop_seed_point_selects_cluster():
    scene, labels, _ = _tabletop_scene(0)
    blob = scene[labels == CLUTTER][:400].mean(axis=0)
    seg = segment_tabletop(scene, SegmentParams(), np.random.default_rng(0), seed_point=blob)
    assert np.all(labels[seg.kept_mask] == CLUTTER)
    assert 350 < seg.kept_mask.sum() <= 400


def test_plane_removal_skipped_with_warning_when_no_plane_fits():
    two = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    params = SegmentParams(remove_plane=True, min_points=1)
    with pytest.warns(UserWarning, match="plane removal skipped"):
        seg = segment_in_hand(two, [OrientedBox([5, 5, 5], [1, 1, 1])], params,
                              np.random.default_rng(0))
    assert seg.plane is None and len(seg.points) == 2 and seg.removed["plane"] == 0
