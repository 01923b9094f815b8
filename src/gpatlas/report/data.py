"""Reading a run folder (written by :func:`gpatlas.eval.run.run_simulated`) for the reports,
and the small geometric constructions the figures draw (chart discs, tree edges, thinning)."""

from __future__ import annotations

import json
import re
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from gpatlas.geometry import unit_rows

__all__ = ["Frame", "RunData", "chart_discs", "coarsen_mesh", "disc_outlines", "load_run",
           "thin", "tree_edges"]

_FRAME_KEY = re.compile(r"^vertices_(\d+)$")


@dataclass(frozen=True, eq=False)
class Frame:
    """A reconstructed surface with its per-vertex GP variance.

    Parameters
    ----------
    touch : int
        The surface after this many touches (0: the initial model; -1: ``surface.ply``).
    vertices : (n, 3) float, metres
    faces : (m, 3) int
    variance : (n,) float
    """

    touch: int
    vertices: np.ndarray
    faces: np.ndarray
    variance: np.ndarray

    @property
    def max_variance(self) -> float:
        return float(np.max(self.variance)) if self.variance.size else float("nan")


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
    frames : tuple of Frame
        ``frames.npz``, ascending touch (empty if absent).
    plan : dict or None
        ``plan.json`` (the last atlas).
    initial_cloud : (n, 3) float
        ``initial_cloud.ply`` (n = 0 if absent).
    ground_truth : trimesh.Trimesh or None
        ``ground_truth.ply``.
    surface : Frame or None
        ``surface.ply`` with its per-vertex variance (``None`` if absent or without variance).
    unreachable : (u, 3) float
        ``unreachable.ply``: ground-truth points no probe can reach past the gripper and the
        table (in-hand scenes; u = 0 otherwise).
    """

    folder: Path
    result: dict
    touches: list
    frames: tuple
    plan: dict | None
    initial_cloud: np.ndarray
    ground_truth: object
    surface: Frame | None
    unreachable: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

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


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read JSON ({err})") from None


def _read_frames(path: Path) -> tuple[Frame, ...]:
    try:
        with np.load(path) as npz:
            data = {k: npz[k] for k in npz.files}
    except Exception as err:
        raise ValueError(f"{path}: cannot read frames ({err})") from None
    frames = []
    for key in data:
        match = _FRAME_KEY.match(key)
        if not match:
            continue
        k = int(match.group(1))
        try:
            vertices = np.asarray(data[key], dtype=float).reshape(-1, 3)
            faces = np.asarray(data[f"faces_{k}"], dtype=np.int64).reshape(-1, 3)
            variance = np.asarray(data[f"variance_{k}"], dtype=float).reshape(-1)
        except KeyError as err:
            raise ValueError(f"{path}: frame {k} has no {err.args[0]}") from None
        if variance.shape[0] != vertices.shape[0] or (
                faces.size and (faces.min() < 0 or faces.max() >= len(vertices))):
            raise ValueError(f"{path}: frame {k} is inconsistent ({len(vertices)} vertices, "
                             f"{len(variance)} variances, face indices out of range?)")
        frames.append(Frame(k, vertices, faces, variance))
    return tuple(sorted(frames, key=lambda f: f.touch))


def _read_surface(path: Path) -> Frame | None:
    """``surface.ply`` with its ``variance`` vertex property, or None without one."""
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
        vertex = ply["vertex"].data
        if "variance" not in vertex.dtype.names:
            return None
        vertices = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(float)
        faces = np.vstack(ply["face"].data["vertex_indices"]).astype(np.int64)
    except Exception as err:
        raise ValueError(f"{path}: cannot read the surface mesh ({err})") from None
    if faces.shape[1] != 3:
        return None
    return Frame(-1, vertices, faces, np.asarray(vertex["variance"], dtype=float))


def load_run(folder) -> RunData:
    """Load a run folder; only ``result.json`` is required.

    Raises
    ------
    FileNotFoundError
        ``folder`` does not exist.
    ValueError
        No ``result.json`` in it, or a file that cannot be read (the message names it).
    """
    from gpatlas.perception.io import read_cloud, read_mesh

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such run folder")
    if not (folder / "result.json").is_file():
        raise ValueError(f"{folder} is not a run folder: it has no result.json")
    result = _read_json(folder / "result.json")
    if not isinstance(result, dict):
        raise ValueError(f"{folder / 'result.json'}: expected a JSON object")
    touches = _read_json(folder / "touches.json") if (folder / "touches.json").is_file() else []
    if not isinstance(touches, list):
        raise ValueError(f"{folder / 'touches.json'}: expected a JSON list of touch records")
    plan = _read_json(folder / "plan.json") if (folder / "plan.json").is_file() else None
    frames = _read_frames(folder / "frames.npz") if (folder / "frames.npz").is_file() else ()
    cloud = read_cloud(folder / "initial_cloud.ply") \
        if (folder / "initial_cloud.ply").is_file() else np.zeros((0, 3))
    ground_truth = None
    if (folder / "ground_truth.ply").is_file():
        with warnings.catch_warnings():  # a unit-plausibility warning is no news here
            warnings.simplefilter("ignore", UserWarning)
            ground_truth = read_mesh(folder / "ground_truth.ply")
    surface = _read_surface(folder / "surface.ply") if (folder / "surface.ply").is_file() \
        else None
    unreachable = read_cloud(folder / "unreachable.ply") \
        if (folder / "unreachable.ply").is_file() else np.zeros((0, 3))
    return RunData(folder, result, touches, frames, plan, cloud, ground_truth, surface,
                   unreachable)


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
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        f = inverse[faces]
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        f = f[keep]
        if len(f):  # one copy of faces that became the same triangle, winding kept
            _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
            f = f[np.sort(first)]
        if len(f) <= max_faces:
            break
        cell *= 1.3
    counts = np.bincount(inverse)
    merged = np.stack([np.bincount(inverse, weights=vertices[:, i]) for i in range(3)], 1)
    return merged / counts[:, None], f
