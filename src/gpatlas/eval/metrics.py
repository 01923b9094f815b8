"""Surface-reconstruction metrics against a ground truth (all lengths in metres).

The paper (ALGORITHM.md §6) reported as "RMSE" a pooled mean of unsquared nearest-neighbour
distances between a lattice reconstruction and the ground-truth cloud: :func:`paper_rmse`
computes it exactly as the original code did (:func:`paper_reconstruction` builds that
reconstruction, with the slow, obviously-correct twin :func:`paper_reconstruction_reference`).
:class:`SurfaceMetrics` compares mesh samples: ``mean_nn_m`` is the symmetric mean of the two
directional means (≈ 1.8 mm above the paper's number for the same surface), ``rmse_m`` the true
root-mean-square, ``within_tolerance`` the share of ground-truth points within a tolerance of
the reconstruction. Chamfer, Hausdorff and F-scores complete the picture, and
:func:`ci95_coverage` and :func:`z_rms` measure how well the GP's uncertainty is calibrated.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gpatlas._validate import as_points, positive
from gpatlas.gp.band import Z95

__all__ = [
    "SurfaceMetrics",
    "ci95_coverage",
    "ci_coverage",
    "distances",
    "ground_truth_points",
    "paper_reconstruction",
    "paper_reconstruction_reference",
    "paper_rmse",
    "reconstruction_points",
    "sample_surface",
    "spatial_order",
    "surface_metrics",
    "view_distance_to_mesh",
    "warn_if_view_off_mesh",
    "z_rms",
]

#: Thresholds (metres) of the F-scores that have named fields in :class:`SurfaceMetrics`.
FSCORE_1MM_M = 0.001
FSCORE_5MM_M = 0.005
#: Tolerance of ``within_tolerance`` when the goal gives none (an implicit V_max): 3 mm.
DEFAULT_TOLERANCE_M = 0.003
#: A given initial view whose points lie a median farther than this from the object's mesh
#: is in another frame or unit (a registration error is millimetres): warned about.
VIEW_OFF_MESH_M = 0.01
#: Mesh samples of :func:`view_distance_to_mesh` (about half their spacing adds to the
#: distance: 0.6 mm on a 10 cm sphere, 1-1.5 mm on a 20 cm object).
VIEW_DISTANCE_SAMPLES = 20000


def _count(n, name: str) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"{name} must be a positive integer, got {n!r}")
    return int(n)


def _mesh_area(mesh, name: str) -> float:
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"{name} must be a trimesh.Trimesh, got {type(mesh).__name__}")
    return float(mesh.area) if len(mesh.faces) else 0.0


def sample_surface(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> np.ndarray:
    """Draw points uniformly (area-weighted) on the surface of ``mesh``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Mesh with at least one face of positive area, in metres.
    n : int
        Number of samples (> 0).
    rng : numpy.random.Generator
        Source of randomness; trimesh receives an integer seed drawn from it.

    Returns
    -------
    points : (n, 3) float
    """
    n = _count(n, "n")
    area = _mesh_area(mesh, "mesh")
    if not np.isfinite(area) or area <= 0:
        raise ValueError(f"mesh has no surface to sample (area {area!r}, {len(mesh.faces)} faces)")
    seed = int(rng.integers(np.iinfo(np.int64).max))
    points, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points, dtype=float)


def view_distance_to_mesh(points, mesh: trimesh.Trimesh) -> float:
    """Median distance (metres) from a camera view's points to the mesh's surface, measured to
    :data:`VIEW_DISTANCE_SAMPLES` seeded area-weighted samples of it (an upper bound, by
    about half their spacing).

    Parameters
    ----------
    points : (n, 3) float, metres
    mesh : trimesh.Trimesh, metres
    """
    pts = as_points(points, "points", allow_empty=False)
    samples = sample_surface(mesh, VIEW_DISTANCE_SAMPLES, np.random.default_rng(0))
    return float(np.median(cKDTree(samples).query(pts)[0]))


def warn_if_view_off_mesh(points, mesh: trimesh.Trimesh, name: str) -> float:
    """:func:`view_distance_to_mesh`, with a ``UserWarning`` naming ``name`` when it exceeds
    :data:`VIEW_OFF_MESH_M` (the view is then not of this object in this frame and unit, and
    every metric of the run would measure that). Returns the distance."""
    distance = view_distance_to_mesh(points, mesh)
    if distance > VIEW_OFF_MESH_M:
        warnings.warn(f"{name}: the initial view lies a median {distance * 1e3:.1f} mm from "
                      f"the object's surface (more than {VIEW_OFF_MESH_M * 1e3:.0f} mm): is it "
                      "in the mesh's frame and units?", UserWarning, stacklevel=2)
    return distance


def ground_truth_points(
    mesh_or_points, n: int = 20000, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Ground-truth points: ``n`` surface samples of a mesh, or a given cloud as is.

    Parameters
    ----------
    mesh_or_points : trimesh.Trimesh or (m, 3) float
        Ground-truth mesh (metres) or a ground-truth cloud (returned validated, not resampled).
    n : int
        Number of samples when a mesh is given.
    rng : numpy.random.Generator
        Required when a mesh is given.

    Returns
    -------
    points : (n, 3) or (m, 3) float
    """
    if isinstance(mesh_or_points, trimesh.Trimesh):
        if rng is None:
            raise ValueError("rng (numpy.random.Generator) is required to sample a mesh")
        return sample_surface(mesh_or_points, n, rng)
    if isinstance(mesh_or_points, trimesh.PointCloud):
        mesh_or_points = mesh_or_points.vertices
    return as_points(mesh_or_points, "ground truth", allow_empty=False)


def reconstruction_points(
    mesh: trimesh.Trimesh, n: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` uniform surface samples of a reconstructed mesh; (0, 3) for an empty mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Reconstruction (e.g. marching cubes), metres. No faces / zero area counts as empty.
    n : int
        Number of samples (> 0).
    rng : numpy.random.Generator

    Returns
    -------
    points : (n, 3) or (0, 3) float
    """
    n = _count(n, "n")
    area = _mesh_area(mesh, "reconstruction mesh")
    if not np.isfinite(area) or area <= 0:
        return np.zeros((0, 3))
    return sample_surface(mesh, n, rng)


def distances(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour distances from ``a`` to ``b`` and from ``b`` to ``a``.

    Parameters
    ----------
    a : (n, 3) float
    b : (m, 3) float

    Returns
    -------
    d_ab : (n,) float
        Distance of each point of ``a`` to its nearest point of ``b`` (inf if ``b`` is empty).
    d_ba : (m,) float
        Distance of each point of ``b`` to its nearest point of ``a`` (inf if ``a`` is empty).
    """
    a = as_points(a, "a")
    b = as_points(b, "b")

    def _nn(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        if len(dst) == 0:
            return np.full(len(src), np.inf)
        if len(src) == 0:
            return np.zeros(0)
        d, _ = cKDTree(dst).query(src, k=1)
        return np.asarray(d, dtype=float)

    return _nn(a, b), _nn(b, a)


#: Leaf size of KD-trees of surface samples queried from points far from them (a
#: reconstruction's parts that are still wrong open many leaves; bigger leaves cost less per
#: point opened: 64 measured 1.2-1.5× faster than scipy's 16 on 20,000 jug samples; the
#: distances are the same, exact).
LEAF_SIZE = 64
#: Bits per axis of the Morton code of :func:`spatial_order` (a 1024³ grid).
_MORTON_BITS = 10


def _spread_bits(q: np.ndarray) -> np.ndarray:
    """Insert two zero bits after each of the low ``_MORTON_BITS`` bits of ``q`` (uint64)."""
    q = q & np.uint64(0x3FF)
    for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
        q = (q | (q << np.uint64(shift))) & np.uint64(mask)
    return q


def spatial_order(points) -> np.ndarray:
    """Indices that visit ``points`` (n, 3) along a Morton (Z-order) curve over their bounding
    box, so that consecutive points are near each other; (n,) int."""
    p = as_points(points, "points")
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    lo, span = p.min(axis=0), np.ptp(p, axis=0)
    scale = (2**_MORTON_BITS - 1) / np.where(span > 0, span, 1.0)
    q = ((p - lo) * scale).astype(np.uint64)
    code = (_spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1))
            | (_spread_bits(q[:, 2]) << np.uint64(2)))
    return np.argsort(code, kind="stable")


def _prf(d_ab: np.ndarray, d_ba: np.ndarray, tau: float) -> tuple[float, float, float]:
    precision = float(np.mean(d_ab < tau)) if len(d_ab) else 0.0
    recall = float(np.mean(d_ba < tau))
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return precision, recall, f


def _mm_key(tau: float) -> str:
    return f"{tau * 1000:g}mm"


@dataclass(frozen=True)
class SurfaceMetrics:
    """Distances between a reconstruction R and a ground truth G (metres unless stated).

    With ``d_RG`` the distance of each point of R to its nearest point of G and ``d_GR`` the
    reverse, and each mean taken over its own point set:

    Attributes
    ----------
    mean_nn_m : float
        ``0.5 * (mean(d_RG) + mean(d_GR))``, the symmetric average of the two directional means
        over mesh samples (not the paper's number: :func:`paper_rmse` is that).
    rmse_m : float
        ``sqrt(0.5 * (mean(d_RG²) + mean(d_GR²)))``, a true root-mean-square.
    chamfer_m : float
        Chamfer-L1: ``mean(d_RG) + mean(d_GR)`` (= 2 · mean_nn_m), metres.
    chamfer_l2_m2 : float
        Chamfer-L2: ``mean(d_RG²) + mean(d_GR²)``, square metres.
    hausdorff_m : float
        ``max(max d_RG, max d_GR)``.
    precision_1mm, recall_1mm, fscore_1mm, precision_5mm, recall_5mm, fscore_5mm : float
        At threshold τ: precision = share of R with ``d_RG < τ``, recall = share of G with
        ``d_GR < τ``, F = 2PR / (P + R) (0 when P = R = 0).
    within_tolerance : float
        Share of G with ``d_GR <= tolerance_m``: how much of the true surface the
        reconstruction reproduces within the tolerance.
    tolerance_m : float
    n_reconstruction, n_ground_truth : int
        Sizes of R and G.
    fscores : tuple of (tau_m, precision, recall, fscore)
        The same triple at every threshold requested from :func:`surface_metrics`.

    An empty reconstruction gives inf distances and zero precision, recall and F-scores.
    """

    mean_nn_m: float
    rmse_m: float
    chamfer_m: float
    chamfer_l2_m2: float
    hausdorff_m: float
    precision_1mm: float
    recall_1mm: float
    fscore_1mm: float
    precision_5mm: float
    recall_5mm: float
    fscore_5mm: float
    within_tolerance: float
    tolerance_m: float
    n_reconstruction: int
    n_ground_truth: int
    fscores: tuple[tuple[float, float, float, float], ...] = ()

    def to_dict(self) -> dict[str, float | int]:
        """Flat dict of scalars; ``fscores`` become ``precision_/recall_/fscore_<τ>mm`` keys."""
        out = asdict(self)
        del out["fscores"]
        for tau, p, r, f in self.fscores:
            key = _mm_key(tau)
            out[f"precision_{key}"], out[f"recall_{key}"], out[f"fscore_{key}"] = p, r, f
        return out


def surface_metrics(
    reconstruction, ground_truth, thresholds: tuple[float, ...] = (0.001, 0.005),
    tolerance: float = DEFAULT_TOLERANCE_M,
) -> SurfaceMetrics:
    """Compare reconstruction points with ground-truth points; see :class:`SurfaceMetrics`.

    Parameters
    ----------
    reconstruction : (n, 3) float
        Points on the reconstructed surface, metres (may be empty: a warning, inf distances, F = 0).
    ground_truth : (m, 3) float
        Ground-truth surface points, metres (m ≥ 1).
    thresholds : tuple of float
        F-score thresholds (metres, > 0) reported in ``SurfaceMetrics.fscores``; the 1 mm and
        5 mm values always fill the named fields.
    tolerance : float
        Of ``within_tolerance`` (metres, > 0; default 3 mm).

    Returns
    -------
    SurfaceMetrics
    """
    rec = as_points(reconstruction, "reconstruction")
    gt = as_points(ground_truth, "ground truth", allow_empty=False)
    taus = tuple(float(t) for t in thresholds)
    if any(not np.isfinite(t) or t <= 0 for t in taus):
        raise ValueError(f"thresholds must be positive and finite, got {thresholds!r}")
    tolerance = positive(tolerance, "tolerance")
    d_ab, d_ba = distances(rec, gt)
    if len(rec) == 0:
        warnings.warn(
            "empty reconstruction: distances are inf and F-scores 0", UserWarning, stacklevel=2
        )
        mean_ab = mean_ab2 = max_ab = np.inf
    else:
        mean_ab, mean_ab2, max_ab = np.mean(d_ab), np.mean(d_ab**2), np.max(d_ab)
    mean_ba, mean_ba2 = np.mean(d_ba), np.mean(d_ba**2)
    p1, r1, f1 = _prf(d_ab, d_ba, FSCORE_1MM_M)
    p5, r5, f5 = _prf(d_ab, d_ba, FSCORE_5MM_M)
    return SurfaceMetrics(
        mean_nn_m=float(0.5 * (mean_ab + mean_ba)),
        rmse_m=float(np.sqrt(0.5 * (mean_ab2 + mean_ba2))),
        chamfer_m=float(mean_ab + mean_ba),
        chamfer_l2_m2=float(mean_ab2 + mean_ba2),
        hausdorff_m=float(max(max_ab, np.max(d_ba))),
        precision_1mm=p1,
        recall_1mm=r1,
        fscore_1mm=f1,
        precision_5mm=p5,
        recall_5mm=r5,
        fscore_5mm=f5,
        within_tolerance=float(np.mean(d_ba <= tolerance)),
        tolerance_m=tolerance,
        n_reconstruction=len(rec),
        n_ground_truth=len(gt),
        fscores=tuple((t, *_prf(d_ab, d_ba, t)) for t in taus),
    )


def ci_coverage(mean, std, z: float) -> float:
    """Share of points whose interval ``[mean − z·std, mean + z·std]`` contains 0.

    Parameters
    ----------
    mean : (m,) float
        GP mean evaluated at the ground-truth surface points (true value 0 there).
    std : (m,) float
        GP standard deviation (not variance) at the same points, ≥ 0.
    z : float
        Half-width in standard deviations (> 0).

    Returns
    -------
    coverage : float in [0, 1]
    """
    z = float(z)
    if not np.isfinite(z) or z <= 0:
        raise ValueError(f"z must be positive and finite, got {z!r}")
    mean, std = _mean_std(mean, std)
    return float(np.mean(np.abs(mean) <= z * std))


def z_rms(mean, std) -> float:
    """Root mean square of the standardised error ``mean / std`` at ground-truth points.

    The true value of f there is 0, so for a calibrated GP ``mean / std`` is standard normal
    and ``z_rms`` ≈ 1; below 1 the model is under-confident (σ too wide), above 1 over-confident.
    Unlike a coverage share it does not saturate at 1 when σ is wide. Points where σ is 0
    (a variance rounded to 0 at a training point) are left out.

    Parameters
    ----------
    mean : (m,) float
    std : (m,) float, >= 0

    Returns
    -------
    float
        NaN when σ is 0 everywhere.
    """
    mean, std = _mean_std(mean, std)
    positive = std > 0
    if not np.any(positive):
        return float("nan")
    return float(np.sqrt(np.mean((mean[positive] / std[positive]) ** 2)))


def _mean_std(mean, std) -> tuple[np.ndarray, np.ndarray]:
    mean = np.asarray(mean, dtype=float)
    std = np.asarray(std, dtype=float)
    if mean.ndim != 1 or mean.shape != std.shape or mean.size == 0:
        raise ValueError(
            f"mean and std must be non-empty 1-D arrays of equal length, got {mean.shape} "
            f"and {std.shape}"
        )
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
        raise ValueError("mean and std must be finite (found NaN or inf)")
    if np.any(std < 0):
        raise ValueError(f"std must be >= 0, got minimum {std.min()!r}")
    return mean, std


def ci95_coverage(mean, std) -> float:
    """Share of ground-truth points whose GP value lies within ±1.96 σ of 0.

    See :func:`ci_coverage` (``z`` = 1.959964) for the parameters.
    """
    return ci_coverage(mean, std, Z95)


# --------------------------------------------------------------------------- the paper's metric
#: The original code's reconstruction (ALGORITHM.md §6), in the normalised frame: seed points
#: on a grid of this step over [−PAPER_BOX, PAPER_BOX]³, lattice pitch, and the band |f| ≤ level.
PAPER_SEED_STEP = 0.1
PAPER_BOX = 1.1
PAPER_PITCH = 0.02
PAPER_LEVEL = 0.01
#: Lattice points per cube edge (4 × 0.02 spans a 0.06-wide cube; neighbours share a face).
_CUBE_POINTS = 4
#: Cube centres step by the cube's width in lattice pitches (adjacent cubes share boundary
#: lattice points, which the original's 0.02 voxel filter merged).
_CUBE_STRIDE = _CUBE_POINTS - 1
_NEIGHBOURS = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)])
#: Rounding allowance (in cube widths) when deciding whether a cube centre lies in the box.
_BOX_SLACK = 1e-9


def _paper_seed(value: Callable, step: float, box: float, level: float) -> np.ndarray | None:
    """The first point (x-major, then y, then z, as the original's nested loops) of the seed
    grid with |f| ≤ ``level``; None if there is none."""
    axis = np.linspace(-box, box, round(2 * box / step) + 1)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    hit = np.flatnonzero(np.abs(value(grid)) <= level)
    return grid[hit[0]] if hit.size else None


def _cube_lattice(cubes: np.ndarray) -> np.ndarray:
    """Integer lattice indices (k, 4³, 3) of the points of cubes with integer centres ``cubes``."""
    m = np.stack(np.meshgrid(*[np.arange(_CUBE_POINTS)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return _CUBE_STRIDE * cubes[:, None, :] + m[None, :, :]


def _lattice_to_points(start, indices, pitch):
    # cube centre c_k = start + 3·pitch·k; its points are c_k + pitch·(m − 1.5), m = 0..3
    return start + pitch * (np.asarray(indices, dtype=float) - (_CUBE_POINTS - 1) / 2)


def paper_reconstruction(value: Callable, *, pitch: float = PAPER_PITCH,
                         level: float = PAPER_LEVEL, seed_step: float = PAPER_SEED_STEP,
                         box: float = PAPER_BOX) -> np.ndarray:
    """The original code's reconstruction of the zero level set (ALGORITHM.md §6).

    From the first point of a ``seed_step`` grid over [−box, box]³ with |f| ≤ ``level``, cubes
    of width 3·``pitch`` are flood-filled (26-neighbours): each cube is sampled on a 4×4×4
    lattice of ``pitch``, its points with |f| ≤ ``level`` are kept, and a cube with a kept point
    passes the fill on to its neighbours. Cube centres stay inside the box. The result is one
    connected piece; points shared by adjacent cubes are kept once (the original's voxel
    filter at ``pitch``). Each flood-fill front is evaluated in one call of ``value``.

    Parameters
    ----------
    value : callable
        ``value(points (n, 3)) -> (n,)``: the implicit function in the frame of the lattice
        (the shape model's normalised frame).
    pitch, level, seed_step, box : float
        The original's 0.02, 0.01, 0.1 and 1.1.

    Returns
    -------
    (k, 3) float
        The kept lattice points (empty when no seed point lies in the band).
    """
    start = _paper_seed(value, seed_step, box, level)
    if start is None:
        return np.zeros((0, 3))
    width = _CUBE_STRIDE * pitch
    lo = np.ceil((-box - start) / width - _BOX_SLACK).astype(np.int64)  # centres in the box
    hi = np.floor((box - start) / width + _BOX_SLACK).astype(np.int64)
    # Lattice points shared by adjacent cubes are evaluated once: the state of every lattice
    # index in the box (0 unknown, 1 in the band, 2 not) is kept in a dense array.
    base = _CUBE_STRIDE * lo
    state = np.zeros(tuple(_CUBE_STRIDE * (hi - lo) + _CUBE_POINTS), dtype=np.int8)
    visited = {(0, 0, 0)}
    front = np.zeros((1, 3), dtype=np.int64)
    kept = []
    while front.size:
        idx = _cube_lattice(front)  # (k, 64, 3)
        cell = tuple((idx - base).reshape(-1, 3).T)
        flat = np.ravel_multi_index(cell, state.shape)
        unknown = np.unique(flat[state.reshape(-1)[flat] == 0])  # shared points once
        if unknown.size:
            pts = np.stack(np.unravel_index(unknown, state.shape), axis=1) + base
            band = np.abs(value(_lattice_to_points(start, pts, pitch))) <= level
            state.reshape(-1)[unknown] = np.where(band, 1, 2)
        inside = (state[cell] == 1).reshape(idx.shape[:2])
        kept.append(idx[inside])
        grown = front[inside.any(axis=1)]
        nxt = (grown[:, None, :] + _NEIGHBOURS[None]).reshape(-1, 3)
        nxt = nxt[np.all((nxt >= lo) & (nxt <= hi), axis=1)]
        new = []
        for cube in map(tuple, np.unique(nxt, axis=0)):
            if cube not in visited:
                visited.add(cube)
                new.append(cube)
        front = np.array(new, dtype=np.int64).reshape(-1, 3)
    lattice = np.unique(np.concatenate(kept), axis=0)
    return _lattice_to_points(start, lattice, pitch)


def paper_reconstruction_reference(value: Callable, *, pitch: float = PAPER_PITCH,
                                   level: float = PAPER_LEVEL,
                                   seed_step: float = PAPER_SEED_STEP,
                                   box: float = PAPER_BOX) -> np.ndarray:
    """Slow twin of :func:`paper_reconstruction`: the same flood fill one cube at a time,
    one point at a time, with a queue and a set of points (for the tests)."""
    axis = [-box + i * seed_step for i in range(round(2 * box / seed_step) + 1)]
    start = next((np.array(p) for p in itertools.product(axis, axis, axis)
                  if abs(float(value(np.array([p]))[0])) <= level), None)
    if start is None:
        return np.zeros((0, 3))
    width = _CUBE_STRIDE * pitch
    offsets = [pitch * (m - 1.5) for m in range(_CUBE_POINTS)]
    queue, seen, points = [(0, 0, 0)], {(0, 0, 0)}, set()
    while queue:
        cube = queue.pop(0)
        centre = start + width * np.array(cube, dtype=float)
        found = False
        for o in itertools.product(offsets, offsets, offsets):
            p = centre + np.array(o)
            if abs(float(value(p[None])[0])) <= level:
                found = True
                points.add(tuple(round(3 * c + (oi / pitch + 1.5))
                                 for c, oi in zip(cube, o, strict=True)))
        if not found:
            continue
        for d in itertools.product((-1, 0, 1), repeat=3):
            nb = tuple(c + di for c, di in zip(cube, d, strict=True))
            nb_centre = start + width * np.array(nb, dtype=float)
            if nb not in seen and np.all(np.abs(nb_centre) <= box + _BOX_SLACK * width):
                seen.add(nb)
                queue.append(nb)
    if not points:
        return np.zeros((0, 3))
    return _lattice_to_points(start, np.array(sorted(points)), pitch)


def paper_rmse(reconstruction, ground_truth) -> float:
    """The paper's "RMSE" exactly as the original code computed it (ALGORITHM.md §6)::

        (Σ_g d(g, R) + Σ_r d(r, G)) / (N_G + N_R)

    the sum of unsquared nearest-neighbour distances from every ground-truth point to the
    reconstruction and from every reconstruction point to the ground truth, over the number of
    points of both (a pooled mean: with N_G > N_R the completeness direction weighs more).

    Parameters
    ----------
    reconstruction : (n, 3) float
        :func:`paper_reconstruction`'s points in metres.
    ground_truth : (m, 3) float
        The dense ground-truth cloud, metres, as is (m ≥ 1).

    Returns
    -------
    float
        Metres; inf for an empty reconstruction.
    """
    rec = as_points(reconstruction, "reconstruction")
    gt = as_points(ground_truth, "ground truth", allow_empty=False)
    if len(rec) == 0:
        return float("inf")
    d_rg, d_gr = distances(rec, gt)
    return float((d_rg.sum() + d_gr.sum()) / (len(rec) + len(gt)))
