"""Make a raw sensor cloud fit for the shape model, and say what was done to it.

``clean_cloud(points)`` runs, in order:

1. **non-finite points** (NaN/inf: invalid pixels of an organised cloud) are dropped, or raise
   ``ValueError`` with ``CleanParams.drop_nonfinite = False``;
2. **duplicates**: points in the same cell of a grid of edge ``duplicate_distance_m`` are
   merged (the first is kept); exact duplicates make an exact GP's matrix singular;
3. **flying pixels** (off by default; ``flying_jump_m``, with the camera's position
   ``viewpoint``): points farther from the camera than the median of their
   ``flying_neighbours`` nearest neighbours *in viewing direction* (their neighbours in the
   image) by more than ``flying_jump_m`` (slow twin: :func:`depth_excess_reference`). At a
   depth edge a real camera's pixel mixes the near and the far surface and returns a depth
   between them: a veil behind the edge, too dense for the isolated-point rule. This is the
   depth-image edge filter of camera drivers, done on the cloud. It also takes the last
   pixels of a surface seen at a grazing angle (their neighbours in the image lie nearer);
4. **outliers**, two robust rules on the median and the median absolute deviation (MAD,
   scaled by 1.4826 to estimate a standard deviation):

   * *isolated* points: the distance d_k to the ``outlier_k``-th nearest neighbour exceeds
     both median(d_k) + ``outlier_mad`` · MAD(d_k) and ``outlier_ratio`` · median(d_k)
     (flying pixels, dust, sensor spikes);
   * *far* points: groups separated from the main group of points by a gap of more than
     about ``far_gap_ratio`` · the cloud's robust radius (median distance to the median
     point): a clump of points far away, e.g. a wall seen behind the object, too dense to be
     isolated (a single-linkage clustering on a grid of that cell size, so memory stays
     linear in the number of points);

   if more than ``max_outlier_fraction`` of the cloud would be rejected, nothing is rejected
   and a warning says so (the cloud is then not an object with a few outliers);
5. **units**: a largest extent above ``max_extent_m`` (5 m, as ``perception.io``) looks like
   millimetres given as metres: a warning, no rescaling (only the user knows the unit);
6. **size**: more than ``max_points`` points are voxel-downsampled (the voxel bisected to land
   within 1 % below the cap) with a warning, which bounds the memory of the exact GP (O(n²)).

Every step is counted in the returned :class:`CleanReport`. Fallbacks warn (``UserWarning``).
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from gpatlas._params import FRACTION, NON_NEGATIVE, POSITIVE, Boolean, Integer, Params, param
from gpatlas.geometry import voxel_downsample_to

__all__ = ["CleanParams", "CleanReport", "clean_cloud", "depth_excess_reference"]

#: MAD → standard deviation of a normal distribution.
_MAD_TO_STD = 1.4826


@dataclass(frozen=True)
class CleanParams(Params):
    """Parameters of :func:`clean_cloud` (metres).

    Parameters
    ----------
    drop_nonfinite : bool
        Drop points with NaN/inf coordinates (True) or raise ``ValueError`` (False).
    duplicate_distance_m : float
        Edge of the grid cells within which points are merged (0: only exact duplicates).
    outlier_k : int
        Neighbour rank of the isolated-point rule (0: no isolated-point rule).
    outlier_mad : float
        Threshold of the isolated-point rule above the median, in MADs.
    outlier_ratio : float
        The isolated-point rule also requires d_k > ``outlier_ratio`` · median(d_k), so that a
        very uniform cloud (tiny MAD) keeps its border points.
    far_gap_ratio : float
        Far-point rule: groups of points separated from the main group by a gap of more than
        about ``far_gap_ratio`` · the cloud's robust radius (median distance to the median
        point) are rejected (0: no far-point rule).
    max_outlier_fraction : float
        Reject outliers only if they are at most this fraction of the cloud.
    min_points_for_outliers : int
        Smaller clouds are not screened for outliers (too few for robust statistics).
    max_extent_m : float
        Largest plausible object extent; above it a units warning is issued.
    max_points : int
        Larger clouds are voxel-downsampled to at most this many points.
    flying_jump_m : float
        Flying-pixel rule: the depth (distance from ``viewpoint``) by which a point may exceed
        the median of its neighbours in viewing direction (0: no flying-pixel rule).
    flying_neighbours : int
        How many neighbours in viewing direction the flying-pixel rule compares with.
    """

    drop_nonfinite: bool = param(True, Boolean())
    duplicate_distance_m: float = param(1e-6, NON_NEGATIVE)
    outlier_k: int = param(4, Integer(low=0))
    outlier_mad: float = param(8.0, POSITIVE)
    outlier_ratio: float = param(10.0, POSITIVE)
    far_gap_ratio: float = param(1.0, NON_NEGATIVE)
    max_outlier_fraction: float = param(0.1, FRACTION)
    min_points_for_outliers: int = param(20, Integer(low=2))
    max_extent_m: float = param(5.0, POSITIVE)
    max_points: int = param(3000, Integer(low=3))
    flying_jump_m: float = param(0.0, NON_NEGATIVE)
    flying_neighbours: int = param(8, Integer(low=1))


@dataclass(frozen=True)
class CleanReport:
    """What :func:`clean_cloud` did. Counts are points removed by each step, in order;
    ``n_in - sum of the removals == n_out``."""

    n_in: int
    n_out: int
    nonfinite: int
    duplicates: int
    flying: int
    isolated: int
    far: int
    downsampled: int
    outliers_kept: int
    units_suspect: bool
    extent_m: float
    messages: tuple[str, ...]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["messages"] = list(self.messages)
        return d


def _mad(x: np.ndarray) -> tuple[float, float]:
    med = float(np.median(x))
    return med, _MAD_TO_STD * float(np.median(np.abs(x - med)))


def _inside_hull(pts: np.ndarray, eye: np.ndarray) -> bool:
    """Whether ``eye`` lies strictly inside the convex hull of ``pts`` (False for a flat
    cloud, whose hull has no inside). A camera sees every point of its cloud in front of it,
    in one half-space, so it lies outside that hull."""
    if pts.shape[0] < 4:
        return False
    try:
        planes = ConvexHull(pts).equations
    except QhullError:  # flat or degenerate
        return False
    return bool(np.all(planes[:, :3] @ eye + planes[:, 3] < 0))


def _depth_excess(pts: np.ndarray, eye: np.ndarray, neighbours: int) -> np.ndarray:
    """How much farther from ``eye`` each point lies than the median of its ``neighbours``
    nearest points in viewing direction (chord distance of the unit rays, the angle to
    second order), metres."""
    rays = pts - eye
    depth = np.linalg.norm(rays, axis=1)
    k = min(neighbours, len(pts) - 1)
    if k < 1:
        return np.zeros(len(pts))
    directions = rays / np.maximum(depth, np.finfo(float).tiny)[:, None]
    _, idx = cKDTree(directions).query(directions, k + 1)  # column 0 is the point itself
    return depth - np.median(depth[idx[:, 1:]], axis=1)


def depth_excess_reference(points, viewpoint, neighbours: int) -> np.ndarray:
    """Slow, obviously-correct twin of the flying-pixel rule's measure: for each point, the
    angles between its ray from ``viewpoint`` and every other point's, the ``neighbours``
    smallest, and its depth minus the median depth of those points."""
    pts, eye = np.asarray(points, float), np.asarray(viewpoint, float)
    depth = np.linalg.norm(pts - eye, axis=1)
    unit = (pts - eye) / depth[:, None]
    out = np.empty(len(pts))
    for i in range(len(pts)):
        angle = np.arccos(np.clip(unit @ unit[i], -1.0, 1.0))
        angle[i] = np.inf
        nearest = np.argsort(angle, kind="stable")[:min(neighbours, len(pts) - 1)]
        out[i] = depth[i] - np.median(depth[nearest])
    return out


def _outliers(pts: np.ndarray, p: CleanParams) -> tuple[np.ndarray, np.ndarray]:
    """(isolated, far) boolean masks."""
    n = pts.shape[0]
    isolated = np.zeros(n, dtype=bool)
    far = np.zeros(n, dtype=bool)
    if n < max(p.min_points_for_outliers, p.outlier_k + 2):
        return isolated, far
    if p.outlier_k:
        d, _ = cKDTree(pts).query(pts, k=p.outlier_k + 1)  # column 0 is the point itself
        dk = d[:, -1]
        med, mad = _mad(dk)
        isolated = (dk > med + p.outlier_mad * mad) & (dk > p.outlier_ratio * med)
    rest = pts[~isolated]
    radius = float(np.median(np.linalg.norm(rest - np.median(rest, axis=0), axis=1)))
    if p.far_gap_ratio > 0 and radius > 0:
        far = ~isolated & ~_main_group(pts, p.far_gap_ratio * radius, ~isolated)
    return isolated, far


def _main_group(pts: np.ndarray, link: float, use: np.ndarray) -> np.ndarray:
    """Points in the largest group of grid cells of edge ``link`` connected through
    occupied neighbouring cells (26-neighbourhood), counting only points with ``use``.

    Points of different groups are more than ``link`` apart; points of one group can be
    chained with steps shorter than 2·√3·``link``.
    """
    cells = np.floor((pts - pts.min(axis=0)) / link).astype(np.int64)
    all_cells, inverse = np.unique(cells, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    used = np.zeros(all_cells.shape[0], dtype=bool)
    used[inverse[use]] = True
    occupied = all_cells[used]
    m = occupied.shape[0]
    position = np.full(all_cells.shape[0], -1)
    position[used] = np.arange(m)
    pairs = cKDTree(occupied).query_pairs(np.sqrt(3.0) + 1e-9, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, label = connected_components(graph, directed=False)
    counts = np.bincount(label[position[inverse[use]]], minlength=int(label.max()) + 1)
    in_main = np.zeros(all_cells.shape[0], dtype=bool)
    in_main[used] = label == np.argmax(counts)
    return in_main[inverse]


def clean_cloud(points, params: CleanParams | None = None, name: str = "cloud",
                viewpoint=None) -> tuple[np.ndarray, CleanReport]:
    """Drop invalid points, merge duplicates, reject flying pixels and outliers, check units,
    bound the size.

    Parameters
    ----------
    points : (n, 3) float
        Raw cloud, metres (n may be 0).
    params : CleanParams, optional
    name : str
        Used in warnings (e.g. the file name).
    viewpoint : (3,) float, metres, optional
        The camera's position in the cloud's frame (the origin for a cloud in the camera's
        own frame); needed by the flying-pixel rule (``CleanParams.flying_jump_m`` > 0).

    Returns
    -------
    points : (m, 3) float, finite, m <= n, in input order (except after downsampling)
    report : CleanReport

    Raises
    ------
    ValueError
        ``points`` is not (n, 3) numbers, or has NaN/inf with ``drop_nonfinite = False``, or
        the flying-pixel rule is on without a finite ``viewpoint`` (3,) or with one inside
        the cloud's convex hull (where no camera sees the cloud from).
    """
    p = params or CleanParams()
    eye = _viewpoint(viewpoint, p, name)
    try:
        pts = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers of shape (n, 3)") from None
    if pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim == 1 and pts.shape[0] == 3:
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {pts.shape}")
    n_in = pts.shape[0]
    messages = []

    finite = np.all(np.isfinite(pts), axis=1)
    n_bad = int(np.sum(~finite))
    if n_bad and not p.drop_nonfinite:
        raise ValueError(f"{name} has {n_bad} of {n_in} points with NaN or inf coordinates")
    if n_bad:
        messages.append(f"dropped {n_bad} of {n_in} points with NaN/inf coordinates")
        pts = pts[finite]

    n_dup = 0
    if pts.shape[0]:
        if p.duplicate_distance_m > 0:
            keys = np.floor(pts / p.duplicate_distance_m)
            if not np.all(np.isfinite(keys)) or np.max(np.abs(keys)) > 2**62:
                keys = pts  # coordinates too large for the grid: exact duplicates only
        else:
            keys = pts
        _, first = np.unique(keys, axis=0, return_index=True)
        keep = np.sort(first)
        n_dup = pts.shape[0] - keep.shape[0]
        if n_dup:
            messages.append(f"merged {n_dup} duplicate point(s)")
            pts = pts[keep]

    n_flying = 0
    if eye is not None and pts.shape[0] > 1:
        at = ", ".join(f"{v:.4g}" for v in eye)
        if _inside_hull(pts, eye):
            raise ValueError(f"{name}: the camera's position ({at}) m lies inside the cloud's "
                             "convex hull, where no camera sees it from; give the position "
                             "in the cloud's frame")
        flying = _depth_excess(pts, eye, p.flying_neighbours) > p.flying_jump_m
        n_flying = int(flying.sum())
        if n_flying:
            messages.append(f"rejected {n_flying} flying pixel(s) (more than "
                            f"{p.flying_jump_m:g} m behind their neighbours in the image "
                            f"seen from ({at}) m)")
            pts = pts[~flying]

    isolated, far = _outliers(pts, p)
    n_out = int(np.sum(isolated | far))
    kept = 0
    if n_out and n_out > p.max_outlier_fraction * pts.shape[0]:
        kept = n_out
        msg = (f"{n_out} of {pts.shape[0]} points look like outliers, more than "
               f"max_outlier_fraction = {p.max_outlier_fraction:g}: kept them all")
        messages.append(msg)
        warnings.warn(f"{name}: {msg}", UserWarning, stacklevel=2)
        isolated[:], far[:] = False, False
    elif n_out:
        messages.append(f"rejected {int(isolated.sum())} isolated and {int(far.sum())} far "
                        "outlier(s)")
        pts = pts[~(isolated | far)]

    extent = float(np.max(np.ptp(pts, axis=0))) if pts.shape[0] else 0.0
    suspect = extent > p.max_extent_m
    if suspect:
        msg = (f"largest extent {extent:.3g} m looks like millimetres given as metres; check "
               "the units (scale by 1e-3 to get metres)")
        messages.append(msg)
        warnings.warn(f"{name}: {msg}", UserWarning, stacklevel=2)

    n_down = 0
    if pts.shape[0] > p.max_points:
        before = pts.shape[0]
        pts, voxel = voxel_downsample_to(pts, p.max_points)
        n_down = before - pts.shape[0]
        msg = (f"{before} points exceed max_points = {p.max_points}: voxel-downsampled to "
               f"{pts.shape[0]} (voxel {voxel:.3g} m)")
        messages.append(msg)
        warnings.warn(f"{name}: {msg}", UserWarning, stacklevel=2)

    report = CleanReport(n_in=n_in, n_out=int(pts.shape[0]), nonfinite=n_bad, duplicates=n_dup,
                         flying=n_flying, isolated=int(isolated.sum()), far=int(far.sum()),
                         downsampled=n_down, outliers_kept=kept, units_suspect=bool(suspect),
                         extent_m=extent, messages=tuple(messages))
    return pts, report


def _viewpoint(viewpoint, p: CleanParams, name: str) -> np.ndarray | None:
    """The camera position the flying-pixel rule needs, (3,), or None when the rule is off."""
    if p.flying_jump_m == 0:
        return None
    if viewpoint is None:
        raise ValueError(f"{name}: the flying-pixel rule (CleanParams.flying_jump_m = "
                         f"{p.flying_jump_m:g}) needs the camera's position: pass viewpoint")
    eye = np.asarray(viewpoint, dtype=float)
    if eye.shape != (3,) or not np.all(np.isfinite(eye)):
        raise ValueError(f"{name}: viewpoint must be 3 finite coordinates, got {viewpoint!r}")
    return eye
