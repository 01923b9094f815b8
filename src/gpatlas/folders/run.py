"""The run folder of one exploration: its files, and how each one is written and read.

:func:`gpatlas.eval.run.run_simulated` writes a run folder with :func:`write_run`; the reports
read it back file by file (``gpatlas.report.data.load_run``). Every file is written atomically
(:mod:`gpatlas._files`); ``result.json`` is written last, so a folder that has one holds a
finished run (:func:`has_result`). Lengths are in metres.

=====================  ======================================================================
``session.sqlite``     The session log, written while the run goes (``gpatlas.explore.session``
                       owns it; only its per-touch plans are read here, read-only, for the
                       report's slider: :func:`read_plans`), with its writer's lock
                       ``session.sqlite.lock`` and ``session.sqlite.owner`` (the process id).
``result.json``        The result: the fields of ``docs/design.md``, ``params``, ``history``.
``touches.json``       Every touch record (``TouchRecord.to_dict()``: action, observation,
                       plan status, variance target, ...).
``plan.json``          The last atlas (``Plan.to_dict()``); only atlas strategies have one.
``frames.npz``         The surface after each touch k (k = 0: the initial model):
                       ``vertices_k`` (n, 3) float32, ``faces_k`` (m, 3) int32, ``variance_k``
                       (n,) float32.
``surface.ply``        The final reconstruction, with a ``variance`` vertex property (also as
                       ``quality`` and as viridis vertex colours, for mesh viewers).
``initial_cloud.ply``  The initial partial view.
``ground_truth.ply``   The object.
``unreachable.ply``    In-hand scenes: ground-truth points no probe reaches past the gripper
                       and the table.
``scene.json``         In-hand scenes: ``boxes`` (the gripper's oriented boxes), ``table_z``.
``error.txt``          A failed campaign run: the traceback.
``report.html``        The report (``gpatlas.report``), with ``convergence.png`` and
                       ``surface.png``.
=====================  ======================================================================

Readers return an empty value (``[]``, ``None``, ``()``, a (0, 3) array) for an optional file
that is absent and raise a one-line ``ValueError`` naming a file that cannot be read.
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
import warnings
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpatlas._files import atomic_file, read_json, write_json_atomic, write_text_atomic
from gpatlas.perception.io import (
    read_cloud,
    read_mesh,
    write_cloud,
    write_mesh,
    write_surface_mesh,
)

__all__ = [
    "CONVERGENCE_PNG", "ERROR", "FRAMES", "GROUND_TRUTH", "INITIAL_CLOUD", "PLAN", "REPORT",
    "RESULT", "SCENE", "SESSION", "SURFACE", "SURFACE_PNG", "TOUCHES", "UNREACHABLE",
    "SurfaceSnapshot", "check_run_target", "clear_run", "has_result", "holds_run",
    "read_frames", "read_ground_truth", "read_initial_cloud", "read_plan", "read_plans",
    "read_result",
    "read_scene", "read_surface", "read_touches", "read_unreachable", "write_error",
    "write_frames", "write_run",
]

SESSION = "session.sqlite"
RESULT = "result.json"
TOUCHES = "touches.json"
PLAN = "plan.json"
FRAMES = "frames.npz"
SURFACE = "surface.ply"
INITIAL_CLOUD = "initial_cloud.ply"
GROUND_TRUTH = "ground_truth.ply"
UNREACHABLE = "unreachable.ply"
SCENE = "scene.json"
ERROR = "error.txt"
REPORT = "report.html"
CONVERGENCE_PNG = "convergence.png"
SURFACE_PNG = "surface.png"

_FRAME_KEY = re.compile(r"^vertices_(\d+)$")


@dataclass(frozen=True, eq=False)
class SurfaceSnapshot:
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

    @classmethod
    def from_mesh(cls, touch: int, mesh) -> SurfaceSnapshot:
        """The snapshot of an extracted surface (``gpatlas.gp.surface.extract_surface``: its
        ``vertex_attributes["variance"]``; zeros without one)."""
        variance = mesh.vertex_attributes.get("variance", np.zeros(len(mesh.vertices)))
        return cls(int(touch), np.asarray(mesh.vertices), np.asarray(mesh.faces),
                   np.asarray(variance))

    @property
    def max_variance(self) -> float:
        return float(np.max(self.variance)) if self.variance.size else float("nan")


def has_result(folder) -> bool:
    """Whether ``folder`` holds a finished run (its ``result.json``, written last)."""
    return (Path(folder) / RESULT).is_file()


def holds_run(folder) -> bool:
    """Whether ``folder`` holds a run, finished or not (a session log or a result)."""
    folder = Path(folder)
    return (folder / SESSION).is_file() or has_result(folder)


def check_run_target(folder) -> Path:
    """``folder`` as a place to write a run: refused (one-line ``ValueError``) if it is a
    file, is under a file, or is an existing folder this process may not write into."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{folder}: exists and is not a folder")
    for parent in folder.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{folder}: {parent} is a file, not a folder")
            break
    if folder.is_dir() and not _writable(folder):
        raise ValueError(f"{folder}: folder is not writable")
    return folder


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


# ----------------------------------------------------------------------------- writing
def clear_run(folder) -> None:
    """Delete the files of a finished run from ``folder`` (before a run replaces it; the
    session log is the explorer's to remove)."""
    for name in (RESULT, TOUCHES, PLAN, FRAMES, SURFACE, INITIAL_CLOUD, GROUND_TRUTH,
                 UNREACHABLE, SCENE, ERROR, REPORT, CONVERGENCE_PNG, SURFACE_PNG):
        (Path(folder) / name).unlink(missing_ok=True)


def write_run(folder, *, result: dict, touches: list, initial_cloud, ground_truth,
              surface=None, frames: Sequence[SurfaceSnapshot] = (), plan: dict | None = None,
              unreachable=None, scene: dict | None = None) -> None:
    """Write every file of a finished run into ``folder`` (created if needed).

    Parameters
    ----------
    folder : path-like
    result : dict
        ``result.json`` (JSON-able; written last).
    touches : list of dict
        ``touches.json``.
    initial_cloud : (n, 3) float
    ground_truth : trimesh.Trimesh
    surface : trimesh.Trimesh, optional
        The final reconstruction (not written when it has no faces).
    frames : sequence of SurfaceSnapshot
        ``frames.npz`` (not written when empty).
    plan : dict, optional
    unreachable : (u, 3) float, optional
    scene : dict, optional
        ``{"boxes": [OrientedBox.to_dict(), ...], "table_z": float}``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_cloud(folder / INITIAL_CLOUD, initial_cloud)
    if surface is not None and len(surface.faces):
        write_surface_mesh(folder / SURFACE, surface)
    write_json_atomic(folder / TOUCHES, touches)
    write_mesh(folder / GROUND_TRUTH, ground_truth)
    if unreachable is not None:
        write_cloud(folder / UNREACHABLE, unreachable)
    if scene is not None:
        write_json_atomic(folder / SCENE, scene)
    if frames:
        write_frames(folder, frames)
    if plan is not None:
        write_json_atomic(folder / PLAN, plan)
    write_json_atomic(folder / RESULT, result)


def write_frames(folder, frames: Sequence[SurfaceSnapshot]) -> None:
    """``frames.npz``: the snapshots in float32 / int32 (a third of float64's size)."""
    arrays = {}
    for frame in frames:
        arrays[f"vertices_{frame.touch}"] = np.asarray(frame.vertices, dtype=np.float32)
        arrays[f"faces_{frame.touch}"] = np.asarray(frame.faces, dtype=np.int32)
        arrays[f"variance_{frame.touch}"] = np.asarray(frame.variance, dtype=np.float32)
    with atomic_file(Path(folder) / FRAMES) as fh:
        _savez_fast(fh, arrays)


#: zlib level of ``frames.npz``: 1 compresses these float32/int32 arrays as small as the
#: default 6 of ``np.savez_compressed`` (within 0.2 %, measured on a 20-touch run's 21
#: frames) in a quarter of the time.
_FRAMES_ZLIB_LEVEL = 1


def _savez_fast(fh, arrays: dict) -> None:
    """``np.savez_compressed(fh, **arrays)`` at zlib level ``_FRAMES_ZLIB_LEVEL`` (the same
    .npz members; ``np.load`` reads it alike)."""
    with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED,
                         compresslevel=_FRAMES_ZLIB_LEVEL) as archive:
        for name, array in arrays.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)


def write_error(folder, text: str) -> None:
    """``error.txt``: why the run failed (a traceback)."""
    write_text_atomic(Path(folder) / ERROR, text)


# ----------------------------------------------------------------------------- reading
def read_result(folder) -> dict:
    """``result.json``, the one required file.

    Raises
    ------
    ValueError
        No ``result.json`` (not a run folder), unreadable, or not a JSON object.
    """
    folder = Path(folder)
    if not has_result(folder):
        raise ValueError(f"{folder} is not a run folder: it has no {RESULT}")
    result = read_json(folder / RESULT)
    if not isinstance(result, dict):
        raise ValueError(f"{folder / RESULT}: expected a JSON object")
    return result


def read_touches(folder) -> list:
    """``touches.json`` records ([] if absent)."""
    path = Path(folder) / TOUCHES
    touches = read_json(path) if path.is_file() else []
    if not isinstance(touches, list):
        raise ValueError(f"{path}: expected a JSON list of touch records")
    return touches


def read_plan(folder) -> dict | None:
    """``plan.json`` (None if absent)."""
    path = Path(folder) / PLAN
    return read_json(path) if path.is_file() else None


def read_plans(folder) -> dict[int, dict]:
    """The atlas that chose each touch, from the session log's ``observations.plan`` column.

    Returns
    -------
    dict
        Touch number (1-based: the log's 0-based ``touch`` + 1) → ``Plan.to_dict()``, for the
        touches whose plan had an atlas; {} if the folder has no ``session.sqlite``.

    Raises
    ------
    ValueError
        The log cannot be read or has no ``observations`` table (the message names it).
    """
    path = Path(folder) / SESSION
    if not path.is_file():
        return {}
    try:  # read-only: a report never changes the log (another process may be writing it)
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        try:
            rows = con.execute("SELECT touch, plan FROM observations "
                               "WHERE plan IS NOT NULL ORDER BY touch").fetchall()
        finally:
            con.close()
        plans = {int(touch) + 1: json.loads(text).get("atlas") for touch, text in rows}
    except (sqlite3.Error, ValueError, AttributeError) as err:
        raise ValueError(f"{path}: cannot read the logged plans ({err})") from None
    return {k: atlas for k, atlas in plans.items() if isinstance(atlas, dict)}


def read_scene(folder) -> dict | None:
    """``scene.json`` (None if absent)."""
    path = Path(folder) / SCENE
    return read_json(path) if path.is_file() else None


def read_frames(folder) -> tuple[SurfaceSnapshot, ...]:
    """``frames.npz`` as snapshots in ascending touch order (() if absent)."""
    path = Path(folder) / FRAMES
    if not path.is_file():
        return ()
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
        frames.append(SurfaceSnapshot(k, vertices, faces, variance))
    return tuple(sorted(frames, key=lambda f: f.touch))


def read_surface(folder) -> SurfaceSnapshot | None:
    """``surface.ply`` with its ``variance`` vertex property (touch -1), or None if absent,
    without variance or not a triangle mesh."""
    from plyfile import PlyData

    path = Path(folder) / SURFACE
    if not path.is_file():
        return None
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
    return SurfaceSnapshot(-1, vertices, faces, np.asarray(vertex["variance"], dtype=float))


def read_initial_cloud(folder) -> np.ndarray:
    """``initial_cloud.ply``, (n, 3) float (n = 0 if absent)."""
    return _read_points(Path(folder) / INITIAL_CLOUD)


def read_unreachable(folder) -> np.ndarray:
    """``unreachable.ply``, (u, 3) float (u = 0 if absent)."""
    return _read_points(Path(folder) / UNREACHABLE)


def read_ground_truth(folder):
    """``ground_truth.ply`` as a trimesh.Trimesh (None if absent)."""
    path = Path(folder) / GROUND_TRUTH
    if not path.is_file():
        return None
    with warnings.catch_warnings():  # a unit-plausibility warning is no news here
        warnings.simplefilter("ignore", UserWarning)
        return read_mesh(path)


def _read_points(path: Path) -> np.ndarray:
    return read_cloud(path) if path.is_file() else np.zeros((0, 3))
