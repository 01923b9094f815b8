"""A run folder loaded for the reports (:class:`RunData`), the numbers behind the convergence
plots, and the small geometric constructions the figures draw (chart discs, tree edges,
thinning)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from gpatlas.folders import run as run_folder
from gpatlas.folders.run import SurfaceSnapshot
from gpatlas.geometry import unit_rows

__all__ = ["RunData", "chart_discs", "coarsen_mesh", "convergence_series", "disc_outlines",
           "history_error_note", "load_run", "thin", "tree_edges"]


@dataclass(frozen=True, eq=False)
class RunData:
    """Everything a run folder holds, loaded; optional files are ``None`` or empty.

    Parameters
    ----------
    folder : Path
    result : dict
        ``result.json``.
    touches : list of dict
        ``touches.json`` records (empty if absent).
    frames : tuple of SurfaceSnapshot
        ``frames.npz``, ascending touch (empty if absent).
    plan : dict or None
        ``plan.json`` (the last atlas).
    initial_cloud : (n, 3) float
        ``initial_cloud.ply`` (n = 0 if absent).
    ground_truth : trimesh.Trimesh or None
        ``ground_truth.ply``.
    surface : SurfaceSnapshot or None
        ``surface.ply`` with its per-vertex variance (``None`` if absent or without variance).
    unreachable : (u, 3) float
        ``unreachable.ply``: ground-truth points no probe can reach past the gripper and the
        table (in-hand scenes; u = 0 otherwise).
    plans : dict
        Touch k (1-based) → the atlas that chose it, from ``session.sqlite`` ({} without a
        log: the report then shows ``plan`` on every frame).
    """

    folder: Path
    result: dict
    touches: list
    frames: tuple
    plan: dict | None
    initial_cloud: np.ndarray
    ground_truth: object
    surface: SurfaceSnapshot | None
    unreachable: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    plans: dict = field(default_factory=dict)

    @property
    def n_touches(self) -> int:
        return len(self.touches)

    def contacts(self, touch: int | None = None) -> np.ndarray:
        """Contacts felt in the first ``touch`` touches (all if None), (k, 3) float."""
        return _stack([_points(r.get("observation", {}).get("contacts"))
                       for r in self.touches[:touch]])

    def free_space(self, touch: int | None = None) -> np.ndarray:
        """Free-space points of the first ``touch`` touches (all if None), (j, 3) float."""
        return _stack([_points(r.get("observation", {}).get("free_space"))
                       for r in self.touches[:touch]])

    def action_points(self, touch: int, approach_length: float) -> np.ndarray:
        """The path of touch ``touch`` (1-based): a slide's waypoints, or for a poke the
        approach segment of length ``approach_length`` ending at its target; (k, 3) float."""
        if not 1 <= touch <= len(self.touches):
            return np.zeros((0, 3))
        action = self.touches[touch - 1].get("action", {})
        if action.get("kind") == "slide":
            return _points(action.get("waypoints"))
        target, direction = _points(action.get("target")), _points(action.get("direction"))
        if len(target) != 1 or len(direction) != 1:
            return target
        return np.vstack([target - approach_length * direction, target])

    @cached_property
    def scale(self) -> float:
        """A length for the object's size, metres (largest extent of what is known)."""
        parts = [self.initial_cloud, self.contacts()]
        parts += [f.vertices for f in self.frames[-1:]]
        if self.ground_truth is not None:
            parts.append(np.asarray(self.ground_truth.vertices))
        pts = _stack(parts)
        return float(np.ptp(pts, axis=0).max()) if len(pts) else 1.0


def _points(values) -> np.ndarray:
    if values is None:
        return np.zeros((0, 3))
    arr = np.asarray(values, dtype=float)
    return arr.reshape(-1, 3) if arr.size else np.zeros((0, 3))


def _stack(parts) -> np.ndarray:
    parts = [p for p in parts if len(p)]
    return np.vstack(parts) if parts else np.zeros((0, 3))


def load_run(folder) -> RunData:
    """Load a run folder (see :mod:`gpatlas.folders.run`); only ``result.json`` is required.

    Raises
    ------
    FileNotFoundError
        ``folder`` does not exist.
    ValueError
        No ``result.json`` in it, or a file that cannot be read (the message names it).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such run folder")
    return RunData(folder, run_folder.read_result(folder), run_folder.read_touches(folder),
                   run_folder.read_frames(folder), run_folder.read_plan(folder),
                   run_folder.read_initial_cloud(folder), run_folder.read_ground_truth(folder),
                   run_folder.read_surface(folder), run_folder.read_unreachable(folder),
                   run_folder.read_plans(folder))


def convergence_series(run: RunData) -> dict:
    """The numbers behind the convergence plots.

    Returns
    -------
    dict of (x, y) pairs of float arrays: ``surface_variance`` (max GP variance on the
    reconstructed surface after touch k, k = 0 from the initial frame), ``atlas_variance``
    (the planner's max variance when planning touch k + 1, at x = k), ``target`` (the variance
    target in force, step-wise, in the GP's own units like the variances: V_max times the
    amplitude of the plan that chose the touch, else of ``plan.json``; 1 without one),
    ``rmse_mm`` (the mean NN error after touch k, mm),
    ``final_rmse_mm`` (the result's mean NN error at the final resolution, at x = touches).
    """
    def arr(v):
        return np.array([np.nan if x is None else float(x) for x in v], dtype=float)

    history = run.result.get("history") or []
    hx = [h.get("touch") for h in history]
    sv_x, sv_y = hx, [h.get("max_variance") for h in history]
    first = next((f for f in run.frames if f.touch == 0), None)
    if first is not None:
        sv_x, sv_y = [0, *sv_x], [first.max_variance, *sv_y]
    ax = [r.get("index", i) for i, r in enumerate(run.touches)]
    av = [r.get("max_variance") for r in run.touches]
    # V_max is relative to the GP's amplitude (atlas.goal); the variances plotted are not
    tv = [None if r.get("variance_target") is None
          else r["variance_target"] * _amplitude(run, k + 1)
          for k, r in zip(ax, run.touches, strict=True)]
    n = int(run.result.get("touches") or len(run.touches))
    if tv:
        tx, ty = [*ax, max(n, ax[-1] + 1)], [*tv, tv[-1]]
    else:
        stop = (run.result.get("params") or {}).get("stop") or {}
        target = stop.get("variance_target")
        target = None if target is None else target * _amplitude(run, None)
        tx, ty = ([0, max(n, 1)], [target, target]) if target is not None else ([], [])
    # per touch the mesh-sample error (the paper's lattice metric is computed at the end only)
    rmse = [None if _history_error(h) is None else _history_error(h) * 1e3 for h in history]
    final = run.result.get("mean_nn_m", run.result.get("paper_rmse_m"))
    return {"surface_variance": (arr(sv_x), arr(sv_y)), "atlas_variance": (arr(ax), arr(av)),
            "target": (arr(tx), arr(ty)), "rmse_mm": (arr(hx), arr(rmse)),
            "final_rmse_mm": (arr([n] if final is not None else []),
                              arr([final * 1e3] if final is not None else []))}


def _amplitude(run: RunData, touch: int | None) -> float:
    """The GP amplitude of the plan that chose ``touch`` (1-based), else of ``plan.json``;
    1 (fixed hyperparameters, or runs before the amplitude was estimated) without either."""
    plan = run.plans.get(touch) if touch is not None else None
    plan = plan or run.plan or {}
    return float(plan.get("amplitude", 1.0))


def history_error_note(result: dict) -> str:
    """How a run's per-touch error was computed, to append to its labels: ``""`` (from every
    sample: runs before the estimate) or ``" (estimate: 1 in N points, evenly spread)"``
    (``history_mean_nn_stride`` of ``result.json``)."""
    stride = result.get("history_mean_nn_stride")
    return f" (estimate: 1 in {int(stride)} points, evenly spread)" if stride else ""


def _history_error(entry: dict) -> float | None:
    """The error of a history entry: ``mean_nn_m`` (runs before it recorded paper_rmse_m)."""
    return entry.get("mean_nn_m", entry.get("paper_rmse_m"))


# ----------------------------------------------------------------------------- geometry
def thin(points: np.ndarray, max_points: int) -> np.ndarray:
    """Every n-th point so that at most ``max_points`` remain (deterministic), (m, 3)."""
    n = len(points)
    if n <= max_points:
        return points
    return points[:: int(np.ceil(n / max_points))]


def _disc_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to each (unit) normal, (n, 3) each."""
    helper = np.zeros_like(normals)
    use_y = np.abs(normals[:, 0]) > 0.9
    helper[~use_y, 0] = 1.0
    helper[use_y, 1] = 1.0
    u, _ = unit_rows(np.cross(normals, helper))
    v = np.cross(normals, u)
    return u, v


def _rings(centres, normals, radii, segments: int) -> np.ndarray:
    """(n, segments, 3) points on the rim of each disc."""
    n, _ = unit_rows(np.asarray(normals, dtype=float).reshape(-1, 3))
    u, v = _disc_basis(n)
    theta = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    c, s = np.cos(theta)[None, :, None], np.sin(theta)[None, :, None]
    r = np.asarray(radii, dtype=float).reshape(-1, 1, 1)
    centres = np.asarray(centres, dtype=float).reshape(-1, 1, 3)
    return centres + r * (c * u[:, None] + s * v[:, None])


def chart_discs(centres, normals, radii, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Triangle fans of the chart discs (centre ``c``, unit normal ``n``, radius ``r``).

    Parameters
    ----------
    centres, normals : (n, 3) float
    radii : (n,) float
    segments : int
        Polygon sides per disc.

    Returns
    -------
    vertices : (n * (segments + 1), 3) float
        For each disc its centre, then its rim points.
    faces : (n * segments, 3) int
    """
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    rings = _rings(centres, normals, radii, segments)
    m = len(centres)
    vertices = np.concatenate([centres[:, None, :], rings], axis=1).reshape(-1, 3)
    base = (np.arange(m) * (segments + 1))[:, None]
    s = np.arange(segments)[None, :]
    faces = np.stack([np.broadcast_to(base, (m, segments)), base + 1 + s,
                      base + 1 + (s + 1) % segments], axis=-1).reshape(-1, 3)
    return vertices, faces


def disc_outlines(centres, normals, radii, segments: int) -> np.ndarray:
    """Closed rim of every disc as one NaN-separated polyline, (k, 3)."""
    rings = _rings(centres, normals, radii, segments)
    closed = np.concatenate([rings, rings[:, :1]], axis=1)
    gap = np.full((len(rings), 1, 3), np.nan)
    return np.concatenate([closed, gap], axis=1).reshape(-1, 3)[:-1] if len(rings) \
        else np.zeros((0, 3))


def tree_edges(centres, parents) -> np.ndarray:
    """Parent → child segments of the RRT tree as one NaN-separated polyline, (k, 3)."""
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    parents = np.asarray(parents, dtype=int).reshape(-1)
    child = np.flatnonzero((parents >= 0) & (parents < len(centres)))
    if child.size == 0:
        return np.zeros((0, 3))
    seg = np.stack([centres[parents[child]], centres[child],
                    np.full((child.size, 3), np.nan)], axis=1)
    return seg.reshape(-1, 3)[:-1]


def _row_codes(rows: np.ndarray) -> np.ndarray:
    """One int64 per row of non-negative integers (k, 3), ordered as the rows are
    lexicographically (what ``np.unique(rows, axis=0)`` sorts by, at a fraction of its
    cost); the rows themselves, viewed as one structured value each, when the codes would
    not fit in 63 bits."""
    size = rows.max(axis=0).astype(object) + 1 if len(rows) else np.ones(3, dtype=object)
    if size[0] * size[1] * size[2] >= 2**63:
        return np.ascontiguousarray(rows).view([("", rows.dtype)] * 3).reshape(-1)
    return (rows[:, 0] * int(size[1]) + rows[:, 1]) * int(size[2]) + rows[:, 2]


def coarsen_mesh(vertices, faces, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: snap vertices to a grid (coarser until at most ``max_faces`` faces
    remain), merge each cell's vertices to their mean, drop collapsed and repeated faces."""
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return vertices, faces
    extent = float(np.ptp(vertices, axis=0).max())
    cell = extent / np.sqrt(max_faces)  # a closed surface of area ~ extent² has ~ 2/cell² faces
    for _ in range(20):
        keys = np.floor(vertices / cell).astype(np.int64)
        _, inverse = np.unique(_row_codes(keys - keys.min(axis=0)), return_inverse=True)
        inverse = inverse.reshape(-1)
        f = inverse[faces]
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        f = f[keep]
        if len(f):  # one copy of faces that became the same triangle, winding kept
            _, first = np.unique(_row_codes(np.sort(f, axis=1)), return_index=True)
            f = f[np.sort(first)]
        if len(f) <= max_faces:
            break
        cell *= 1.3
    counts = np.bincount(inverse)
    merged = np.stack([np.bincount(inverse, weights=vertices[:, i]) for i in range(3)], 1)
    return merged / counts[:, None], f
