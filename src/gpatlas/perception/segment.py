"""Isolate the object's points in a scene cloud (paper Algorithm 1, plus a tabletop variant).

``segment_in_hand`` is Algorithm 1: points inside the robot's geometry boxes, inflated by κ,
are removed (a pass-through filter), optionally also the dominant plane (the table) and
everything outside a workspace ball, and the rest is voxel-downsampled at δ.
``segment_tabletop`` is the classic tabletop segmentation for an object lying on a table:
dominant plane, points below it, Euclidean clustering, keep one cluster.

Every point of the input is accounted for: ``Segmentation.removed`` counts the points dropped
by each stage and ``sum(removed.values()) + len(points) == len(scene)``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gpatlas._params import POSITIVE, Boolean, Integer, Params, Real, Rule, maybe, param
from gpatlas._params import Sequence as SequenceOf
from gpatlas._validate import as_points, integer_at_least, positive
from gpatlas.geometry import OrientedBox, as_array, unit_rows, voxel_downsample

__all__ = [
    "REASONS",
    "SegmentParams",
    "Segmentation",
    "ransac_plane",
    "read_boxes",
    "segment_in_hand",
    "segment_tabletop",
]

#: Keys of ``Segmentation.removed``, in the order the stages run.
REASONS = ("nonfinite", "robot", "plane", "workspace", "cluster", "downsample")
#: A RANSAC sample is degenerate when |cross product| < this × (cloud extent)².
_DEGENERATE = 1e-12
#: Memory bound: at most this many point-to-hypothesis distances are evaluated at once.
_RANSAC_BLOCK = 2_000_000


def read_boxes(path) -> list[OrientedBox]:
    """Read robot geometry boxes from a JSON file ``{"boxes": [{box}, ...]}``.

    Raises
    ------
    ValueError
        Naming the file and the bad entry (invalid JSON, missing key, wrong shape,
        non-orthonormal rotation, non-positive size).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: invalid JSON: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("boxes"), list):
        raise ValueError(f'{path}: expected a JSON object {{"boxes": [...]}}, got {data!r:.80}')
    boxes = []
    for i, entry in enumerate(data["boxes"]):
        try:
            boxes.append(OrientedBox.from_dict(entry))
        except ValueError as exc:
            raise ValueError(f"{path}: boxes[{i}]: {exc}") from None
    return boxes


@dataclass(frozen=True)
class SegmentParams(Params):
    """Parameters of the segmentation stages.

    Parameters
    ----------
    inflate : float
        κ, scale factor (>= 1) of the robot boxes about their centres.
    voxel_size : float
        δ, edge of the downsampling voxel (m).
    remove_plane : bool
        ``segment_in_hand`` only: also remove the dominant plane (``segment_tabletop`` always does).
    plane_distance : float
        RANSAC inlier threshold: points within this distance of the plane are removed (m).
    plane_iterations : int
        Number of RANSAC hypotheses.
    workspace_center : (3,) float or None
        With ``workspace_radius``: keep only points within the radius of this centre.
    workspace_radius : float or None
        Radius (m) of the workspace ball; given together with ``workspace_center``.
    min_points : int
        Fewest object points (after downsampling) accepted; fewer raise ``ValueError``.
    """

    inflate: float = param(1.1, Real(low=1))
    voxel_size: float = param(0.005, POSITIVE)
    remove_plane: bool = param(False, Boolean())
    plane_distance: float = param(0.005, POSITIVE)
    plane_iterations: int = param(200, Integer(low=1))
    workspace_center: tuple[float, float, float] | None = param(
        None, maybe(SequenceOf(Real(), length=3)))
    workspace_radius: float | None = param(None, maybe(POSITIVE))
    min_points: int = param(10, Integer(low=1))

    _relations = (Rule(lambda p: (p.workspace_center is None) == (p.workspace_radius is None),
                       "workspace_center and workspace_radius must be given together, got "
                       "center={workspace_center!r}, radius={workspace_radius!r}"),)


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Result of a segmentation.

    Attributes
    ----------
    points : (m, 3) float
        The object cloud, downsampled.
    removed : dict[str, int]
        Points dropped per stage, keys :data:`REASONS` (all present).
    plane : (4,) float or None
        Plane (a, b, c, d), unit normal, a·x + b·y + c·z + d = 0, normal towards the side
        holding most of the non-plane points; None when no plane was removed.
    kept_mask : (n,) bool
        Over the input points: which survived every stage before downsampling.
    """

    points: np.ndarray
    removed: dict[str, int]
    plane: np.ndarray | None
    kept_mask: np.ndarray


def ransac_plane(points, distance: float, iterations: int, rng: np.random.Generator):
    """Dominant plane of a cloud by RANSAC, refined by least squares on its inliers.

    Parameters
    ----------
    points : (n, 3) float
    distance : float
        Inlier threshold (same unit as ``points``).
    iterations : int
        Number of three-point hypotheses, scored all together.
    rng : numpy.random.Generator

    Returns
    -------
    (4,) float or None
        (a, b, c, d) with unit normal pointing to the side holding most non-inliers; None when
        fewer than 3 points or every sample is degenerate.
    """
    pts = as_points(points, "points")
    distance = positive(distance, "distance")
    integer_at_least(iterations, "iterations", 1)
    if pts.shape[0] < 3:
        return None
    normals, offsets = _plane_hypotheses(pts, iterations, rng)
    if normals.shape[0] == 0:
        return None
    best = int(np.argmax(_inlier_counts(pts, normals, offsets, distance)))
    inliers = pts[np.abs(pts @ normals[best] + offsets[best]) <= distance]
    return _orient(_least_squares_plane(inliers), pts, distance)


def _plane_hypotheses(pts, iterations, rng):
    tri = pts[rng.integers(0, pts.shape[0], size=(iterations, 3))]
    normals, norms = unit_rows(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    ok = norms > _DEGENERATE * float(np.ptp(pts, axis=0).max()) ** 2
    normals = normals[ok]
    return normals, -np.einsum("ij,ij->i", normals, tri[ok, 0])


def _inlier_counts(pts, normals, offsets, distance):
    step = max(1, _RANSAC_BLOCK // pts.shape[0])
    counts = []
    for i in range(0, normals.shape[0], step):
        dist = np.abs(pts @ normals[i : i + step].T + offsets[i : i + step])
        counts.append(np.count_nonzero(dist <= distance, axis=0))
    return np.concatenate(counts)


def _least_squares_plane(inliers):
    centroid = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centroid, full_matrices=False)[2][-1]
    return np.append(normal, -normal @ centroid)


def _orient(plane, pts, distance):
    signed = pts @ plane[:3] + plane[3]
    off = signed[np.abs(signed) > distance]
    return -plane if np.count_nonzero(off < 0) > np.count_nonzero(off > 0) else plane


def _check_args(params, rng):
    if not isinstance(params, SegmentParams):
        raise TypeError(f"params must be a SegmentParams, got {type(params).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")


def _start(scene):
    """Scene as float (n, 3), the finite-point mask and the removal counters."""
    pts = np.asarray(scene, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"scene must have shape (n, 3), got {pts.shape}")
    keep = np.all(np.isfinite(pts), axis=1)
    removed = dict.fromkeys(REASONS, 0)
    removed["nonfinite"] = int(np.count_nonzero(~keep))
    return pts, keep, removed


def _drop(pts, keep, removed, reason: str, drop_fn: Callable[[np.ndarray], np.ndarray]):
    """Clear ``keep`` where ``drop_fn(kept points)`` is True, counting under ``reason``."""
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return
    drop = drop_fn(pts[idx])
    keep[idx[drop]] = False
    removed[reason] += int(np.count_nonzero(drop))


def _remove_plane(pts, keep, removed, params, rng, *, below: bool):
    """Drop the dominant plane's inliers (and with ``below``, points under it); return it."""
    n_kept = int(np.count_nonzero(keep))
    plane = ransac_plane(pts[keep], params.plane_distance, params.plane_iterations, rng)
    if plane is None:
        warnings.warn(f"plane removal skipped: no plane fits {n_kept} point(s)", stacklevel=3)
        return None

    def drop(p):
        signed = p @ plane[:3] + plane[3]
        return (np.abs(signed) <= params.plane_distance) | (below & (signed < 0))

    _drop(pts, keep, removed, "plane", drop)
    return plane


def _crop_workspace(pts, keep, removed, params):
    if params.workspace_center is None:
        return
    center = np.asarray(params.workspace_center)
    radius = params.workspace_radius
    _drop(pts, keep, removed, "workspace", lambda p: np.linalg.norm(p - center, axis=1) > radius)


def _finish(pts, keep, removed, plane, params) -> Segmentation:
    kept = pts[keep]
    out = voxel_downsample(kept, params.voxel_size)
    removed["downsample"] = kept.shape[0] - out.shape[0]
    if out.shape[0] < params.min_points:
        counts = ", ".join(f"{k}={v}" for k, v in removed.items())
        raise ValueError(
            f"segmentation left {out.shape[0]} object points: removed {counts} of "
            f"{pts.shape[0]} (min_points={params.min_points})"
        )
    return Segmentation(out, removed, plane, keep)


def segment_in_hand(
    scene, boxes: Sequence[OrientedBox], params: SegmentParams, rng: np.random.Generator
) -> Segmentation:
    """Object held by the robot: remove the robot's boxes inflated by κ, downsample at δ.

    Stages, in order: non-finite points, points in any box (``params.inflate``), the dominant
    plane (if ``params.remove_plane``), points outside the workspace ball (if given), voxel
    downsampling (``params.voxel_size``).

    Parameters
    ----------
    scene : (n, 3) float
        Scene cloud (m); rows with NaN/inf are dropped and counted.
    boxes : sequence of OrientedBox
        Robot geometry at the measured robot state; may be empty (warns).
    params : SegmentParams
    rng : numpy.random.Generator
        Used by RANSAC.

    Returns
    -------
    Segmentation

    Raises
    ------
    ValueError
        If fewer than ``params.min_points`` object points are left.
    """
    _check_args(params, rng)
    boxes = list(boxes)
    if not all(isinstance(b, OrientedBox) for b in boxes):
        raise TypeError("boxes must be OrientedBox instances")
    pts, keep, removed = _start(scene)
    if not boxes:
        warnings.warn("no robot boxes given: nothing removed as robot geometry", stacklevel=2)

    def in_any_box(p):
        inside = np.zeros(p.shape[0], dtype=bool)
        for box in boxes:
            inside |= box.contains(p, params.inflate)
        return inside

    _drop(pts, keep, removed, "robot", in_any_box)
    plane = None
    if params.remove_plane:
        plane = _remove_plane(pts, keep, removed, params, rng, below=False)
    _crop_workspace(pts, keep, removed, params)
    return _finish(pts, keep, removed, plane, params)


def segment_tabletop(
    scene,
    params: SegmentParams,
    rng: np.random.Generator,
    seed_point=None,
    cluster_distance: float = 0.01,
) -> Segmentation:
    """Object on a table: remove the dominant plane and what lies below it, keep one cluster.

    Stages: non-finite points, the plane's inliers and the points on its far side from the
    majority of the rest (both counted as "plane"), workspace ball (if given), Euclidean
    clustering, voxel downsampling. ``params.inflate`` and ``params.remove_plane`` are unused.

    Parameters
    ----------
    scene : (n, 3) float
    params : SegmentParams
    rng : numpy.random.Generator
    seed_point : (3,) float or None
        Keep the cluster of the point nearest to it; None keeps the largest cluster.
    cluster_distance : float
        Points closer than this (m) are in the same cluster.

    Returns
    -------
    Segmentation
    """
    _check_args(params, rng)
    link = positive(cluster_distance, "cluster_distance")
    seed = None if seed_point is None else as_array(seed_point, "seed_point", (3,))
    pts, keep, removed = _start(scene)
    plane = _remove_plane(pts, keep, removed, params, rng, below=True)
    _crop_workspace(pts, keep, removed, params)
    _drop(pts, keep, removed, "cluster", lambda p: ~_chosen_cluster(p, link, seed))
    return _finish(pts, keep, removed, plane, params)


def _chosen_cluster(pts, link, seed):
    """(n,) bool: the connected component (edges shorter than ``link``) to keep."""
    n = pts.shape[0]
    tree = cKDTree(pts)
    pairs = tree.query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    target = labels[tree.query(seed)[1]] if seed is not None else np.argmax(np.bincount(labels))
    return labels == target
