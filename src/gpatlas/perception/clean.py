"""Make a raw sensor cloud fit for the shape model, and say what was done to it.

``clean_cloud(points)`` runs, in order:

1. **non-finite points** (NaN/inf: invalid pixels of an organised cloud) are dropped, or raise
   ``ValueError`` with ``CleanParams.drop_nonfinite = False``;
2. **duplicates**: points in the same cell of a grid of edge ``duplicate_distance_m`` are
   merged (the first is kept); exact duplicates make an exact GP's matrix singular;
3. **outliers**, two robust rules on the median and the median absolute deviation (MAD,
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
4. **units**: a largest extent above ``max_extent_m`` (5 m, as ``perception.io``) looks like
   millimetres given as metres: a warning, no rescaling (only the user knows the unit);
5. **size**: more than ``max_points`` points are voxel-downsampled (the voxel bisected to land
   within 1 % below the cap) with a warning, which bounds the memory of the exact GP (O(n²)).

Every step is counted in the returned :class:`CleanReport`. Fallbacks warn (``UserWarning``).
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gpatlas._params import FRACTION, NON_NEGATIVE, POSITIVE, Boolean, Integer, Params, param
from gpatlas.geometry import voxel_downsample_to

__all__ = ["CleanParams", "CleanReport", "clean_cloud"]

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


@dataclass(frozen=True)
class CleanReport:
    """What :func:`clean_cloud` did. Counts are points removed by each step, in order;
    ``n_in - sum of the removals == n_out``."""

    n_in: int
    n_out: int
    nonfinite: int
    duplicates: int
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


def clean_cloud(points, params: CleanParams | None = None, name: str = "cloud"
                ) -> tuple[np.ndarray, CleanReport]:
    """Drop invalid points, merge duplicates, reject outliers, check units, bound the size.

    Parameters
    ----------
    points : (n, 3) float
        Raw cloud, metres (n may be 0).
    params : CleanParams, optional
    name : str
        Used in warnings (e.g. the file name).

    Returns
    -------
    points : (m, 3) float, finite, m <= n, in input order (except after downsampling)
    report : CleanReport

    Raises
    ------
    ValueError
        ``points`` is not (n, 3) numbers, or has NaN/inf with ``drop_nonfinite = False``.
    """
    p = params or CleanParams()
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
                         isolated=int(isolated.sum()), far=int(far.sum()), downsampled=n_down,
                         outliers_kept=kept, units_suspect=bool(suspect), extent_m=extent,
                         messages=tuple(messages))
    return pts, report
