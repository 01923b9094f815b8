"""Small geometric helpers used by several stages (no dependency on the rest of gpatlas)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from gpatlas._validate import as_points, positive

__all__ = ["OrientedBox", "as_array", "distance_to_polyline", "ellipsoid_view",
           "fibonacci_sphere", "spread_indices", "unit_rows", "voxel_downsample",
           "voxel_downsample_to"]

#: Largest accepted max |RᵀR − I| for a box rotation (JSON rotations are printed with few digits).
ORTHONORMAL_TOL = 1e-5
_BOX_KEYS = ("center", "size", "rotation")


def voxel_downsample(points, voxel_size: float) -> np.ndarray:
    """Replace the points in each cubic voxel of edge ``voxel_size`` by their centroid.

    Parameters
    ----------
    points : (n, 3) float
    voxel_size : float
        Voxel edge length, same unit as ``points``.

    Returns
    -------
    (m, 3) float, m <= n, in order of first occurrence of each voxel.
    """
    pts = as_points(points, "points")
    size = positive(voxel_size, "voxel_size")
    if pts.shape[0] == 0:
        return pts
    keys = np.floor(pts / size).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((first.shape[0], 3))
    np.add.at(sums, inverse, pts)
    counts = np.bincount(inverse, minlength=first.shape[0])[:, None]
    centroids = sums / counts
    return centroids[np.argsort(first)]


#: :func:`voxel_downsample_to` stops when the count is within this fraction below the cap.
_CAP_TOLERANCE = 0.01
_BISECTIONS = 40


def voxel_downsample_to(points, limit: int) -> tuple[np.ndarray, float]:
    """:func:`voxel_downsample` with the voxel chosen so that at most ``limit`` points remain,
    as close below it as found: bisection on the voxel edge (on its logarithm) between an
    edge that keeps too many and one that keeps few enough, stopped within 1 % below the
    limit or after 40 halvings (the count is not exactly monotone in the edge, so the
    result is the largest count ≤ ``limit`` met).

    Parameters
    ----------
    points : (n, 3) float
    limit : int
        At least 1.

    Returns
    -------
    points : (m, 3) float, m <= limit
        The input itself when n <= limit.
    voxel : float
        The edge used (0 when nothing was done).
    """
    pts = as_points(points, "points")
    if isinstance(limit, bool) or int(limit) != limit or limit < 1:
        raise ValueError(f"limit must be an integer >= 1, got {limit!r}")
    if pts.shape[0] <= limit:
        return pts, 0.0
    extent = float(np.max(np.ptp(pts, axis=0)))
    if extent <= 0:
        return pts[:1].copy(), 0.0
    # An edge of twice the extent leaves at most 8 voxels; a tiny edge keeps every point.
    small, large = extent * 1e-9, 2.0 * extent
    best, best_edge = voxel_downsample(pts, large), large
    for _ in range(_BISECTIONS):
        edge = float(np.sqrt(small * large))
        out = voxel_downsample(pts, edge)
        if len(out) > limit:
            small = edge
            continue
        large = edge
        if len(out) > len(best):
            best, best_edge = out, edge
        if len(best) >= (1 - _CAP_TOLERANCE) * limit:
            break
    return best, best_edge


def unit_rows(v: np.ndarray, eps: float = 1e-300) -> tuple[np.ndarray, np.ndarray]:
    """Return (v / |v|, |v|) row-wise; rows with |v| < eps are returned unchanged."""
    norms = np.linalg.norm(v, axis=-1)
    safe = np.where(norms < eps, 1.0, norms)
    return v / safe[..., None], norms


def distance_to_polyline(points, vertices) -> np.ndarray:
    """Distance from each point to a polyline (one vertex: to that point).

    Parameters
    ----------
    points : (n, 3) float
    vertices : (k, 3) float, k >= 1
        The polyline's vertices in order.

    Returns
    -------
    (n,) float
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    if len(v) == 1:
        return np.linalg.norm(p - v[0], axis=1)
    a, d = v[:-1], np.diff(v, axis=0)  # segments a + t d, t in [0, 1]
    length2 = np.einsum("ij,ij->i", d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("nij,ij->ni", p[:, None, :] - a[None], d) / length2
    t = np.clip(np.nan_to_num(t), 0.0, 1.0)  # a zero-length segment: its start
    nearest = a[None] + t[..., None] * d[None]
    return np.min(np.linalg.norm(p[:, None, :] - nearest, axis=2), axis=1)


def spread_indices(n: int, k: int) -> np.ndarray:
    """At most ``k`` indices evenly spread over ``range(n)``, first and last included."""
    if k <= 0 or n <= 0:
        return np.zeros(0, dtype=int)
    return np.unique(np.linspace(0, n - 1, min(k, n)).round().astype(int))


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (golden-angle spiral)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5.0**0.5) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def ellipsoid_view(rng: np.random.Generator, n: int, axes=(0.12, 0.08, 0.06),
                   noise: float = 5e-4, max_offset: float = 0.0) -> np.ndarray:
    """A synthetic partial view: noisy points on the half of a randomly posed ellipsoid that
    faces a random viewpoint (for tests and benchmarks of the model and the planner).

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Number of points.
    axes : (3,) float
        Semi-axes (metres).
    noise : float
        Standard deviation of the isotropic Gaussian noise (metres).
    max_offset : float
        If > 0, the view is shifted by a uniform random vector in [-max_offset, max_offset]³.

    Returns
    -------
    (n, 3) float
    """
    axes = np.asarray(axes, dtype=float)
    d = unit_rows(rng.normal(size=(8 * n, 3)))[0]
    normals = unit_rows(d / axes)[0]
    view = unit_rows(rng.normal(size=(1, 3)))[0][0]
    visible = np.flatnonzero(normals @ view > 0.1)
    pick = rng.choice(visible, n, replace=False)
    rot = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    points = (d[pick] * axes + rng.normal(scale=noise, size=(n, 3))) @ rot.T
    if max_offset > 0:
        points += rng.uniform(-max_offset, max_offset, 3)
    return points


def as_array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` (a copy), or ``ValueError``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}: {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class OrientedBox:
    """A box of robot geometry in the world frame.

    Parameters
    ----------
    center : (3,) float
        Box centre (m).
    size : (3,) float
        Full edge lengths along the box axes (m), all > 0.
    rotation : (3, 3) float
        Columns are the box axes in the world frame (orthonormal, det +1). Default identity.
    """

    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        center = as_array(self.center, "center", (3,))
        size = as_array(self.size, "size", (3,))
        if np.any(size <= 0):
            raise ValueError(f"size must be > 0 on every axis, got {size.tolist()}")
        rot = as_array(self.rotation, "rotation", (3, 3))
        err = float(np.abs(rot.T @ rot - np.eye(3)).max())
        if err > ORTHONORMAL_TOL:
            raise ValueError(
                f"rotation must be orthonormal (max |RᵀR − I| = {err:.3g} > {ORTHONORMAL_TOL}), "
                f"got {rot.tolist()}"
            )
        if np.linalg.det(rot) < 0:
            raise ValueError(f"rotation must have det +1 (not a reflection), got {rot.tolist()}")
        for name, arr in (("center", center), ("size", size), ("rotation", rot)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __eq__(self, other):
        if not isinstance(other, OrientedBox):
            return NotImplemented
        return all(np.array_equal(getattr(self, k), getattr(other, k)) for k in _BOX_KEYS)

    def __hash__(self):
        return hash(tuple(getattr(self, k).tobytes() for k in _BOX_KEYS))

    def contains(self, points, inflate: float = 1.0) -> np.ndarray:
        """Which points lie inside the box scaled by ``inflate`` about its centre.

        Parameters
        ----------
        points : (n, 3) float
        inflate : float
            Scale factor (> 0) applied to ``size``; boundary points count as inside.

        Returns
        -------
        (n,) bool
        """
        pts = as_points(points, "points")
        half = 0.5 * positive(inflate, "inflate") * self.size
        local = (pts - self.center) @ self.rotation
        return np.all(np.abs(local) <= half, axis=1)

    def to_dict(self) -> dict:
        """JSON-ready ``{"center": [..], "size": [..], "rotation": [[..], [..], [..]]}``."""
        return {k: getattr(self, k).tolist() for k in _BOX_KEYS}

    @classmethod
    def from_dict(cls, d) -> OrientedBox:
        """Inverse of :meth:`to_dict`; ``rotation`` (row-major 3×3) defaults to identity."""
        if not isinstance(d, dict):
            raise ValueError(f"a box must be a JSON object, got {d!r}")
        unknown = sorted(set(d) - set(_BOX_KEYS))
        if unknown:
            raise ValueError(f"unknown key(s) {unknown}; expected {list(_BOX_KEYS)}")
        missing = [k for k in ("center", "size") if k not in d]
        if missing:
            raise ValueError(f"missing key {missing[0]!r}")
        return cls(d["center"], d["size"], d.get("rotation", np.eye(3)))
