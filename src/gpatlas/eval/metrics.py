"""Surface-reconstruction metrics against a ground truth (all lengths in metres).

The paper (ALGORITHM.md §6) reported as "RMSE" the mean of nearest-neighbour distances in both
directions between the reconstruction and the ground-truth cloud. That number is
``paper_rmse_m`` here; ``rmse_m`` is the true root-mean-square of the same distances. Chamfer,
Hausdorff and F-scores complete the picture, and :func:`ci95_coverage` measures how well the
GP's uncertainty is calibrated.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gpatlas._validate import as_points

__all__ = [
    "SurfaceMetrics",
    "ci95_coverage",
    "ci_coverage",
    "distances",
    "ground_truth_points",
    "reconstruction_points",
    "sample_surface",
    "surface_metrics",
    "z_rms",
]

#: Thresholds (metres) of the F-scores that have named fields in :class:`SurfaceMetrics`.
FSCORE_1MM_M = 0.001
FSCORE_5MM_M = 0.005
#: Normal quantile of a two-sided 95 % interval.
Z95 = 1.959963984540054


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
    paper_rmse_m : float
        The paper's "RMSE": ``0.5 * (mean(d_RG) + mean(d_GR))``, the symmetric average of the two
        directional means (not the mean over the concatenation of both distance sets).
    rmse_m : float
        ``sqrt(0.5 * (mean(d_RG²) + mean(d_GR²)))``, a true root-mean-square.
    chamfer_m : float
        Chamfer-L1: ``mean(d_RG) + mean(d_GR)`` (= 2 · paper_rmse_m), metres.
    chamfer_l2_m2 : float
        Chamfer-L2: ``mean(d_RG²) + mean(d_GR²)``, square metres.
    hausdorff_m : float
        ``max(max d_RG, max d_GR)``.
    precision_1mm, recall_1mm, fscore_1mm, precision_5mm, recall_5mm, fscore_5mm : float
        At threshold τ: precision = share of R with ``d_RG < τ``, recall = share of G with
        ``d_GR < τ``, F = 2PR / (P + R) (0 when P = R = 0).
    n_reconstruction, n_ground_truth : int
        Sizes of R and G.
    fscores : tuple of (tau_m, precision, recall, fscore)
        The same triple at every threshold requested from :func:`surface_metrics`.

    An empty reconstruction gives inf distances and zero precision, recall and F-scores.
    """

    paper_rmse_m: float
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
    reconstruction, ground_truth, thresholds: tuple[float, ...] = (0.001, 0.005)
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

    Returns
    -------
    SurfaceMetrics
    """
    rec = as_points(reconstruction, "reconstruction")
    gt = as_points(ground_truth, "ground truth", allow_empty=False)
    taus = tuple(float(t) for t in thresholds)
    if any(not np.isfinite(t) or t <= 0 for t in taus):
        raise ValueError(f"thresholds must be positive and finite, got {thresholds!r}")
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
        paper_rmse_m=float(0.5 * (mean_ab + mean_ba)),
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
