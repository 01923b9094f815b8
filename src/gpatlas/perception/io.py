"""Read and write point clouds and meshes; every problem with a file is a one-line ``ValueError``.

Point clouds: PCD (ascii, binary, binary_compressed; via ``pypcd4``), PLY (vertex x, y, z; via
``plyfile``), XYZ / TXT / CSV text (whitespace or comma separated, optional header line, columns
beyond the third ignored) and NPY ((n, 3) array). Meshes: STL, PLY, OBJ via ``trimesh``, returned
in metres. Files are chosen by their extension (case-insensitive). Writes are atomic
(``gpatlas._files.atomic_file``): a failed write leaves the old file as it was.

Precision: PCD files are written as float32 (the PCL/ROS convention), so a PCD round trip is exact
only for float32-representable input; ascii PCD is additionally printed with 10 decimals (absolute
error <= 5e-11). PLY (float64), text (17 significant digits) and NPY round trips are exact.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import trimesh
from plyfile import PlyData, PlyElement
from pypcd4 import Encoding, PointCloud

from gpatlas._files import atomic_file
from gpatlas._validate import as_points

__all__ = [
    "CLOUD_EXTENSIONS",
    "MAX_PLAUSIBLE_EXTENT_M",
    "MESH_EXTENSIONS",
    "MIN_PLAUSIBLE_EXTENT_M",
    "PCD_ENCODINGS",
    "UNIT_SCALE",
    "check_cloud_units",
    "read_cloud",
    "read_cloud_viewpoint",
    "read_mesh",
    "read_raw_cloud",
    "write_cloud",
    "write_mesh",
    "write_surface_mesh",
]

CLOUD_EXTENSIONS = (".pcd", ".ply", ".xyz", ".txt", ".csv", ".npy")
MESH_EXTENSIONS = (".stl", ".ply", ".obj")
PCD_ENCODINGS = ("ascii", "binary", "binary_compressed")
#: Largest extent (m) above which an object is taken to be given in the wrong unit.
MAX_PLAUSIBLE_EXTENT_M = 5.0
#: Largest extent (m) below which a mesh is taken to be given in the wrong unit.
MIN_PLAUSIBLE_EXTENT_M = 5e-3
#: Scale to metres of the units files may be in.
UNIT_SCALE = {"m": 1.0, "mm": 1e-3}
_TEXT_FORMAT = "%.17g"  # round-trips float64 exactly
_FLOAT32_MAX = float(np.finfo(np.float32).max)


class _FileProblem(ValueError):
    """A problem found by our own checks (the file name is prefixed by the caller)."""


# ----------------------------------------------------------------------------- point clouds


def read_cloud(path, *, drop_invalid: bool = False) -> np.ndarray:
    """Read a point cloud file as raw (n, 3) float coordinates (no unit conversion).

    Parameters
    ----------
    path : str or Path
        File with one of :data:`CLOUD_EXTENSIONS` (case-insensitive).
    drop_invalid : bool
        If False (default) any point with a NaN/inf coordinate raises ``ValueError``; if True such
        points (e.g. invalid pixels of an organised ROS cloud) are removed with a ``UserWarning``
        stating how many.

    Returns
    -------
    points : (n, 3) float, n >= 1

    Raises
    ------
    ValueError
        One line naming the file and the problem (missing, empty, unknown extension, corrupt or
        truncated data, fewer than 3 columns, no points, non-finite points).
    """
    return _finite_rows(Path(path), read_raw_cloud(path), drop_invalid)


def read_raw_cloud(path) -> np.ndarray:
    """Every point of a cloud file, NaN/inf rows included (invalid pixels of an organised
    cloud), as (n, 3) float: :func:`read_cloud` without its NaN check, for callers that count
    and report what they drop (``gpatlas.perception.sensor``)."""
    p, ext = _check_source(path, CLOUD_EXTENSIONS, "point cloud")
    try:
        raw = _CLOUD_READERS[ext](p)
        return np.asarray(raw, dtype=float).reshape(-1, 3)
    except _FileProblem as err:
        raise ValueError(f"{p}: {err}") from None
    except Exception as err:
        raise ValueError(
            f"{p}: corrupt or unreadable {ext[1:].upper()} file ({_describe(err)})"
        ) from err


def read_cloud_viewpoint(path) -> np.ndarray | None:
    """The camera position a cloud file records, in the file's units.

    A PCD header's ``VIEWPOINT tx ty tz qw qx qy qz`` is PCL's sensor origin and orientation:
    where the sensor was, in the cloud's frame. PCL writes it always (``0 0 0 1 0 0 0``
    unless set: right for a cloud in the camera's own frame). The other formats have no such
    field.

    Parameters
    ----------
    path : str or Path
        A cloud file (:data:`CLOUD_EXTENSIONS`).

    Returns
    -------
    (3,) float or None
        The translation of a PCD's VIEWPOINT; None for another format or a PCD without one.

    Raises
    ------
    ValueError
        One line naming the file: missing, or a VIEWPOINT that is not 7 finite numbers.
    """
    p, ext = _check_source(path, CLOUD_EXTENSIONS, "point cloud")
    if ext != ".pcd":
        return None
    try:
        header, _ = _pcd_layout(p)
        words = header.get("VIEWPOINT")
        if words is None:
            return None
        try:
            values = np.array([float(w) for w in words])
        except ValueError:
            values = np.full(0, np.nan)
        if values.shape != (7,) or not np.all(np.isfinite(values)):
            raise _FileProblem(f"PCD VIEWPOINT must be 7 finite numbers "
                               f"(tx ty tz qw qx qy qz), got {' '.join(words)!r}")
    except _FileProblem as err:
        raise ValueError(f"{p}: {err}") from None
    return values[:3]


def write_cloud(path, points, encoding: str = "binary", *, viewpoint=None) -> None:
    """Write (n, 3) points atomically; the format follows the extension of ``path``.

    Parameters
    ----------
    path : str or Path
        Target with one of :data:`CLOUD_EXTENSIONS`; its folder must exist.
    points : (n, 3) float, n >= 1, finite
    encoding : {"ascii", "binary", "binary_compressed"}
        PCD data encoding; ignored by the other formats. PCD stores float32. pypcd4 falls back to
        "binary" when LZF cannot compress the data (e.g. few random points).
    viewpoint : (3,) float, optional
        The camera's position in the points' frame and units, written as the PCD's VIEWPOINT
        (with the identity orientation; :func:`read_cloud_viewpoint`); PCD only.
    """
    p, ext = _check_target(path, CLOUD_EXTENSIONS, "point cloud")
    if encoding not in PCD_ENCODINGS:
        raise ValueError(f"encoding must be one of {PCD_ENCODINGS}, got {encoding!r}")
    try:
        pts = as_points(points, "points", allow_empty=False)
    except ValueError as err:
        raise ValueError(f"{p}: {err}") from None
    if ext == ".pcd" and np.abs(pts).max() > _FLOAT32_MAX:
        raise ValueError(f"{p}: coordinates exceed the float32 range of PCD ({_FLOAT32_MAX:.3g})")
    eye = None
    if viewpoint is not None:
        if ext != ".pcd":
            raise ValueError(f"{p}: only a PCD file records a viewpoint ({ext} does not)")
        eye = np.asarray(viewpoint, dtype=float)
        if eye.shape != (3,) or not np.all(np.isfinite(eye)):
            raise ValueError(f"{p}: viewpoint must be 3 finite coordinates, got {viewpoint!r}")
    with atomic_file(p) as fh:
        if ext == ".pcd":
            _write_pcd(fh, pts, encoding, eye)
        else:
            _CLOUD_WRITERS[ext](fh, pts, encoding)


def check_cloud_units(points, name: str) -> None:
    """Warn (``UserWarning`` mentioning "units") if metre points look like millimetres.

    Parameters
    ----------
    points : (n, 3) float
        Coordinates that are supposed to be in metres.
    name : str
        Name used in the warning (e.g. the file name).
    """
    pts = as_points(points, name)
    if pts.shape[0] == 0:
        return
    extent = float(np.ptp(pts, axis=0).max())
    if extent > MAX_PLAUSIBLE_EXTENT_M:
        warnings.warn(
            f"{name}: largest extent {extent:.3g} m looks like millimetres; check the units "
            "(scale by 1e-3 to get metres)",
            UserWarning,
            stacklevel=2,
        )


def _finite_rows(p: Path, pts: np.ndarray, drop_invalid: bool) -> np.ndarray:
    bad = ~np.isfinite(pts).all(axis=1)
    n_bad, n = int(bad.sum()), pts.shape[0]
    if n_bad and not drop_invalid:
        raise ValueError(
            f"{p}: {n_bad} of {n} points have NaN/inf coordinates "
            "(pass drop_invalid=True to drop them)"
        )
    if n_bad:
        warnings.warn(f"{p}: dropped {n_bad} of {n} points with NaN/inf coordinates", stacklevel=3)
        pts = pts[~bad]
    if pts.shape[0] < 1:
        raise ValueError(f"{p}: no points")
    return pts


def _pcd_layout(p: Path) -> tuple[dict[str, list[str]], int]:
    """The PCD header (keyword -> values) and the offset of the data, read independently of
    pypcd4 so that the sizes can be checked before it parses the body."""
    header: dict[str, list[str]] = {}
    with p.open("rb") as fh:
        for _ in range(64):  # a header has about 11 lines; comments may add a few
            line = fh.readline()
            if not line:
                break
            words = line.decode("ascii", errors="replace").split()
            if not words or words[0].startswith("#"):
                continue
            header[words[0].upper()] = words[1:]
            if words[0].upper() == "DATA":
                return header, fh.tell()
    raise _FileProblem("corrupt PCD header (no DATA line)")


def _check_pcd_sizes(p: Path) -> None:
    """Refuse a PCD whose header and body disagree in size (pypcd4 would read some of them
    silently wrong: a binary_compressed body holding more points than POINTS comes out with
    its columns scrambled)."""
    header, offset = _pcd_layout(p)
    try:
        width, height = int(header["WIDTH"][0]), int(header.get("HEIGHT", ["1"])[0])
        points = int(header.get("POINTS", [str(width * height)])[0])
        sizes = [int(v) for v in header["SIZE"]]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(sizes))]
        encoding = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError):
        raise _FileProblem("corrupt PCD header (WIDTH, HEIGHT, POINTS, SIZE, COUNT or DATA "
                           "missing or not a number)") from None
    if width * height != points:
        raise _FileProblem(f"PCD header says WIDTH {width} x HEIGHT {height} = "
                           f"{width * height} but POINTS {points}")
    if len(counts) != len(sizes):
        raise _FileProblem(f"PCD header has {len(sizes)} SIZE and {len(counts)} COUNT values")
    point_bytes = sum(a * b for a, b in zip(sizes, counts, strict=True))
    body = p.stat().st_size - offset
    if encoding == "binary":
        expected = points * point_bytes
        if body > expected:
            raise _FileProblem(f"binary PCD body is {body} bytes, POINTS {points} x "
                               f"{point_bytes} bytes = {expected}: {body - expected} trailing "
                               "bytes (POINTS too small?)")
    elif encoding == "binary_compressed":
        with p.open("rb") as fh:
            fh.seek(offset)
            sizes_raw = fh.read(8)
        if len(sizes_raw) < 8:
            raise _FileProblem("truncated binary_compressed PCD (no size words)")
        compressed, uncompressed = np.frombuffer(sizes_raw, dtype="<u4").tolist()
        if uncompressed != points * point_bytes:
            raise _FileProblem(f"binary_compressed PCD holds {uncompressed} bytes of points, "
                               f"POINTS {points} x {point_bytes} bytes = "
                               f"{points * point_bytes}")
        if body > compressed + 8:
            raise _FileProblem(f"binary_compressed PCD has {body - compressed - 8} trailing "
                               "bytes after its compressed data")


def _read_pcd(p: Path) -> np.ndarray:
    _check_pcd_sizes(p)
    cloud = PointCloud.from_path(p)
    missing = [f for f in ("x", "y", "z") if f not in cloud.fields]
    if missing:
        raise _FileProblem(f"PCD has no field(s) {missing}; fields are {list(cloud.fields)}")
    xyz = cloud.numpy(("x", "y", "z"))
    if xyz.shape[0] != cloud.points:
        raise _FileProblem(f"truncated PCD: header says {cloud.points} points, read {len(xyz)}")
    if cloud.metadata.data == Encoding.ASCII and not _ends_with_newline(p):
        warnings.warn(f"{p}: ascii PCD does not end with a newline; truncated?", stacklevel=3)
    return xyz


def _ends_with_newline(p: Path) -> bool:
    with p.open("rb") as fh:
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"


def _read_ply(p: Path) -> np.ndarray:
    ply = PlyData.read(str(p), mmap=False)
    if "vertex" not in ply:
        raise _FileProblem("PLY has no 'vertex' element")
    vertex = ply["vertex"].data
    missing = [f for f in ("x", "y", "z") if f not in (vertex.dtype.names or ())]
    if missing:
        raise _FileProblem(f"PLY vertex element has no propert(y/ies) {missing}")
    return np.column_stack([vertex["x"], vertex["y"], vertex["z"]])


def _read_text(p: Path) -> np.ndarray:
    skip, delimiter = _sniff_text(p)
    table = np.loadtxt(p, delimiter=delimiter, skiprows=skip, ndmin=2, comments="#")
    if table.shape[0] == 0:
        raise _FileProblem("no points")
    if table.shape[1] < 3:
        raise _FileProblem(f"{table.shape[1]} column(s), need at least 3 (x y z)")
    return table[:, :3]


def _sniff_text(p: Path) -> tuple[int, str | None]:
    """Return (rows to skip, delimiter): a first line with no number in it is a header."""
    with p.open(encoding="utf-8", errors="replace") as fh:
        lines = ((i, s) for i, ln in enumerate(fh) if (s := ln.strip()) and not s.startswith("#"))
        first = next(lines, None)
        if first is None:
            raise _FileProblem("no points (only blank or comment lines)")
        row, line = first
        header = not any(_is_number(t) for t in line.replace(",", " ").split())
        if header:
            data = next(lines, None)
            if data is None:
                raise _FileProblem("header line but no points")
            line = data[1]
    return (row + 1 if header else 0), ("," if "," in line else None)


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_npy(p: Path) -> np.ndarray:
    arr = np.load(p, allow_pickle=False)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise _FileProblem(f"array has shape {arr.shape}, need (n, 3)")
    return arr


def _write_pcd(fh, pts: np.ndarray, encoding: str, viewpoint=None) -> None:
    cloud = PointCloud.from_xyz_points(pts.astype(np.float32))
    if viewpoint is not None:
        pose = (*(float(v) for v in viewpoint), 1.0, 0.0, 0.0, 0.0)
        cloud = PointCloud(cloud.metadata.model_copy(update={"viewpoint": pose}),
                           cloud.pc_data)
    cloud.save(fh, Encoding(encoding))


def _write_ply(fh, pts: np.ndarray, encoding: str) -> None:
    vertex = np.empty(pts.shape[0], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    vertex["x"], vertex["y"], vertex["z"] = pts.T
    PlyData([PlyElement.describe(vertex, "vertex")]).write(fh)


def _write_text(fh, pts: np.ndarray, encoding: str) -> None:
    np.savetxt(fh, pts, fmt=_TEXT_FORMAT)


def _write_csv(fh, pts: np.ndarray, encoding: str) -> None:
    np.savetxt(fh, pts, fmt=_TEXT_FORMAT, delimiter=",", header="x,y,z", comments="")


def _write_npy(fh, pts: np.ndarray, encoding: str) -> None:
    np.save(fh, pts)


_CLOUD_READERS = {
    ".pcd": _read_pcd,
    ".ply": _read_ply,
    ".xyz": _read_text,
    ".txt": _read_text,
    ".csv": _read_text,
    ".npy": _read_npy,
}
_CLOUD_WRITERS = {
    ".pcd": _write_pcd,
    ".ply": _write_ply,
    ".xyz": _write_text,
    ".txt": _write_text,
    ".csv": _write_csv,
    ".npy": _write_npy,
}

# ----------------------------------------------------------------------------- meshes


def read_mesh(path, units: str = "m") -> trimesh.Trimesh:
    """Read an STL / PLY / OBJ mesh (``trimesh``, processed) and return it in metres.

    Parameters
    ----------
    path : str or Path
        File with one of :data:`MESH_EXTENSIONS` (case-insensitive).
    units : {"m", "mm"}
        Unit of the coordinates in the file.

    Returns
    -------
    mesh : trimesh.Trimesh
        At least one face, finite vertices, in metres. A ``UserWarning`` mentioning "units" is
        issued when the largest extent is > :data:`MAX_PLAUSIBLE_EXTENT_M` or
        < :data:`MIN_PLAUSIBLE_EXTENT_M` after conversion.
    """
    if units not in UNIT_SCALE:
        raise ValueError(f"units must be one of {tuple(UNIT_SCALE)}, got {units!r}")
    p, ext = _check_source(path, MESH_EXTENSIONS, "mesh")
    try:
        mesh = trimesh.load(p, force="mesh", process=True)
    except Exception as err:
        raise ValueError(f"{p}: cannot read {ext[1:].upper()} mesh ({_describe(err)})") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{p}: mesh has no faces")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{p}: mesh has NaN/inf vertex coordinates")
    if UNIT_SCALE[units] != 1.0:
        mesh.apply_scale(UNIT_SCALE[units])
    _warn_mesh_units(float(mesh.extents.max()), units, p)
    return mesh


def write_mesh(path, mesh: trimesh.Trimesh) -> None:
    """Write ``mesh`` atomically as PLY / STL / OBJ (format from the extension, no unit change).

    Parameters
    ----------
    path : str or Path
        Target with one of :data:`MESH_EXTENSIONS`; its folder must exist.
    mesh : trimesh.Trimesh
        At least one face.
    """
    p, ext = _check_target(path, MESH_EXTENSIONS, "mesh")
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"{p}: mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError(f"{p}: mesh to write has no faces")
    with atomic_file(p) as fh:
        mesh.export(file_obj=fh, file_type=ext[1:])


def write_surface_mesh(path, mesh: trimesh.Trimesh, colormap: str = "viridis") -> None:
    """Write a reconstructed surface as :func:`write_mesh` does, with its uncertainty shown.

    A ``variance`` vertex attribute (``gpatlas.gp.surface.extract_surface``) is written as a
    PLY vertex property, again as ``quality`` (the per-vertex scalar MeshLab and CloudCompare
    show) and as vertex colours (``colormap`` from 0 to the largest variance), so that any
    viewer shows where the surface is uncertain. Without the attribute, as :func:`write_mesh`.
    """
    variance = getattr(mesh, "vertex_attributes", {}).get("variance")
    if variance is not None and len(variance) == len(mesh.vertices):
        import matplotlib

        variance = np.asarray(variance, dtype=float)
        top = float(np.max(variance)) if len(variance) else 0.0
        rgba = matplotlib.colormaps[colormap](variance / top if top > 0 else variance)
        mesh = mesh.copy()
        mesh.visual.vertex_colors = np.round(255 * rgba).astype(np.uint8)
        mesh.vertex_attributes["variance"] = variance
        mesh.vertex_attributes["quality"] = variance
    write_mesh(path, mesh)


def _warn_mesh_units(extent: float, units: str, p: Path) -> None:
    if extent > MAX_PLAUSIBLE_EXTENT_M:
        hint = "looks like millimetres, pass units='mm'" if units == "m" else "check the units"
    elif extent < MIN_PLAUSIBLE_EXTENT_M:
        hint = "looks like metres given as mm? pass units='m'" if units == "mm" else "check units"
    else:
        return
    msg = f"{p}: largest extent {extent:.3g} m with units={units!r} {hint}"
    warnings.warn(msg, UserWarning, stacklevel=3)


# ----------------------------------------------------------------------------- file helpers


def _extension(p: Path, extensions: tuple[str, ...], kind: str) -> str:
    ext = p.suffix.lower()
    if ext not in extensions:
        raise ValueError(
            f"{p}: unknown {kind} extension {p.suffix!r}, supported: {', '.join(extensions)}"
        )
    return ext


def _check_source(path, extensions: tuple[str, ...], kind: str) -> tuple[Path, str]:
    p = Path(path)
    ext = _extension(p, extensions, kind)
    if not p.exists():
        raise ValueError(f"{p}: no such file")
    if not p.is_file():
        raise ValueError(f"{p}: not a regular file")
    if p.stat().st_size == 0:
        raise ValueError(f"{p}: empty file")
    return p, ext


def _check_target(path, extensions: tuple[str, ...], kind: str) -> tuple[Path, str]:
    p = Path(path)
    ext = _extension(p, extensions, kind)
    if not p.parent.is_dir():
        raise ValueError(f"{p}: folder {str(p.parent)!r} does not exist")
    if p.is_dir():
        raise ValueError(f"{p}: is a folder")
    return p, ext


def _describe(err: BaseException) -> str:
    """``Type: first line of the message`` (library messages can span many lines)."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__
