"""Tests for gpatlas.perception.io: round trips, independent readers/writers, every bad input."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pypcd4 import Encoding, PointCloud

from gpatlas.perception import io

SCANNED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "scanned"
ASCII_PCD_ATOL = 1e-10  # pypcd4 prints ascii PCD with 10 decimals
FORMATS = [
    ("pcd", "ascii"),
    ("pcd", "binary"),
    ("pcd", "binary_compressed"),
    ("ply", "binary"),
    ("xyz", "binary"),
    ("txt", "binary"),
    ("csv", "binary"),
    ("npy", "binary"),
]


def _grid(n_side: int = 10, step: float = 0.01) -> np.ndarray:
    """Regular grid: LZF-compressible, so binary_compressed really is compressed."""
    axes = [np.arange(n_side) * step] * 3
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _pcd_header(path: Path) -> tuple[dict[str, str], bytes]:
    """Independent minimal PCD header parser: (key -> value, data bytes)."""
    raw = path.read_bytes()
    end = raw.index(b"\nDATA ")
    end = raw.index(b"\n", end + 1) + 1
    header = dict(line.split(" ", 1) for line in raw[:end].decode().splitlines())
    return header, raw[end:]


# ----------------------------------------------------------------------------- PCD


@pytest.mark.parametrize("encoding", io.PCD_ENCODINGS)
def test_pcd_round_trip_and_on_disk_encoding(tmp_path, encoding):
    rng = np.random.default_rng(0)
    pts = _grid() + rng.integers(0, 3, size=(1000, 3)) * 0.5  # compressible, not trivial
    path = tmp_path / "cloud.PCD"  # extension is case-insensitive
    io.write_cloud(path, pts, encoding=encoding)
    back = io.read_cloud(path)
    expected = pts.astype(np.float32).astype(float)  # PCD stores float32
    atol = ASCII_PCD_ATOL if encoding == "ascii" else 0.0
    np.testing.assert_allclose(back, expected, rtol=0, atol=atol)
    header, data = _pcd_header(path)
    assert header["DATA"] == encoding
    assert header["FIELDS"] == "x y z" and header["POINTS"] == "1000"
    if encoding == "binary":  # slow reference twin: decode the bytes ourselves
        np.testing.assert_array_equal(np.frombuffer(data, "<f4").reshape(-1, 3), expected)
    elif encoding == "ascii":
        np.testing.assert_allclose(np.loadtxt(data.decode().splitlines()), expected, atol=atol)
    else:
        assert len(data) < 1000 * 12  # really LZF-compressed


def test_pcd_stores_float32(tmp_path):
    pts = np.array([[0.1, 0.2, 0.3], [1.0 / 3.0, 2.0, 1e-3]])
    io.write_cloud(tmp_path / "c.pcd", pts)
    back = io.read_cloud(tmp_path / "c.pcd")
    np.testing.assert_array_equal(back, pts.astype(np.float32))
    assert not np.array_equal(back, pts)


def test_pcd_out_of_float32_range_rejected(tmp_path):
    with pytest.raises(ValueError, match="float32 range"):
        io.write_cloud(tmp_path / "c.pcd", [[1e39, 0.0, 0.0]])
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_viewpoint_round_trip(tmp_path, encoding):
    eye = np.array([0.25, -1.5, 0.75])
    io.write_cloud(tmp_path / "c.pcd", _grid(4), encoding, viewpoint=eye)
    header, _ = _pcd_header(tmp_path / "c.pcd")  # independent of the reader
    assert [float(v) for v in header["VIEWPOINT"].split()] == [*eye, 1.0, 0.0, 0.0, 0.0]
    np.testing.assert_array_equal(io.read_cloud_viewpoint(tmp_path / "c.pcd"), eye)
    np.testing.assert_allclose(io.read_cloud(tmp_path / "c.pcd"), _grid(4), atol=1e-7)


def test_viewpoint_of_other_files(tmp_path):
    io.write_cloud(tmp_path / "c.pcd", _grid(3))  # PCL's default: the origin
    np.testing.assert_array_equal(io.read_cloud_viewpoint(tmp_path / "c.pcd"), np.zeros(3))
    io.write_cloud(tmp_path / "c.ply", _grid(3))
    assert io.read_cloud_viewpoint(tmp_path / "c.ply") is None
    with pytest.raises(ValueError, match="only a PCD file records a viewpoint"):
        io.write_cloud(tmp_path / "d.xyz", _grid(3), viewpoint=(0, 0, 0))
    with pytest.raises(ValueError, match="viewpoint must be 3 finite coordinates"):
        io.write_cloud(tmp_path / "d.pcd", _grid(3), viewpoint=(0, np.nan, 0))
    assert not (tmp_path / "d.xyz").exists() and not (tmp_path / "d.pcd").exists()
    raw = (tmp_path / "c.pcd").read_bytes().replace(b"VIEWPOINT 0.0 0.0 0.0 1.0 0.0 0.0 0.0",
                                                     b"VIEWPOINT 0 0 nan 1 0 0 0")
    (tmp_path / "bad.pcd").write_bytes(raw)
    with pytest.raises(ValueError, match=r"bad\.pcd: PCD VIEWPOINT must be 7 finite numbers"):
        io.read_cloud_viewpoint(tmp_path / "bad.pcd")
    with pytest.raises(ValueError, match=r"missing\.pcd"):
        io.read_cloud_viewpoint(tmp_path / "missing.pcd")


@pytest.mark.parametrize("encoding", [Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED])
def test_pcd_with_nan_rows_from_ros_like_writer(tmp_path, encoding):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(8, 3)).astype(np.float32)
    pts[[2, 5], :] = np.nan
    pts[6, 1] = np.inf
    path = tmp_path / "ros.pcd"
    PointCloud.from_xyz_points(pts).save(path, encoding)  # written by pypcd4 itself
    with pytest.raises(ValueError, match=r"ros\.pcd: 3 of 8 points have NaN/inf.*drop_invalid"):
        io.read_cloud(path)
    with pytest.warns(UserWarning, match="dropped 3 of 8 points"):
        back = io.read_cloud(path, drop_invalid=True)
    keep = [0, 1, 3, 4, 7]
    np.testing.assert_allclose(back, pts[keep], rtol=0, atol=ASCII_PCD_ATOL)


def test_all_nan_cloud_has_no_points(tmp_path):
    path = tmp_path / "nan.xyz"
    path.write_text("nan nan nan\nnan 1 2\n")
    with pytest.warns(UserWarning, match="dropped 2 of 2"):
        with pytest.raises(ValueError, match="no points"):
            io.read_cloud(path, drop_invalid=True)


def test_truncated_ascii_pcd_warns(tmp_path):
    path = tmp_path / "a.pcd"
    io.write_cloud(path, _grid(3), encoding="ascii")
    path.write_bytes(path.read_bytes()[:-4])  # cut inside the last number
    with pytest.warns(UserWarning, match="truncated"):
        io.read_cloud(path)


# ----------------------------------------------------------------------------- other clouds


def test_ply_from_independent_writer_with_faces_and_extra_properties(tmp_path):
    path = tmp_path / "hand.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nelement face 1\n"
        "property list uchar int vertex_indices\nend_header\n"
        "0 0 0 255\n1.5 0 0 0\n0 2.5 -1 7\n3 0 1 2\n"
    )
    np.testing.assert_array_equal(io.read_cloud(path), [[0, 0, 0], [1.5, 0, 0], [0, 2.5, -1]])


def test_ply_round_trip_is_float64_exact(tmp_path):
    pts = np.random.default_rng(2).normal(size=(50, 3))
    io.write_cloud(tmp_path / "c.ply", pts)
    np.testing.assert_array_equal(io.read_cloud(tmp_path / "c.ply"), pts)


def test_csv_with_header_and_extra_columns(tmp_path):
    path = tmp_path / "scan.csv"
    path.write_text("x,y,z,intensity\n1,2,3,9\n4.5,-5,6e-3,9\n")
    np.testing.assert_array_equal(io.read_cloud(path), [[1, 2, 3], [4.5, -5, 6e-3]])


def test_whitespace_text_with_comment_header_and_tabs(tmp_path):
    path = tmp_path / "scan.TXT"
    path.write_text("# exported\n\nX Y Z R\n1\t2 3 0.5\n  4 5   6 0.5\n")
    np.testing.assert_array_equal(io.read_cloud(path), [[1, 2, 3], [4, 5, 6]])


def test_text_without_header_keeps_first_row(tmp_path):
    path = tmp_path / "a.xyz"
    path.write_text("1 2 3\n4 5 6\n")
    assert io.read_cloud(path).shape == (2, 3)


def test_npy_round_trip_and_int_input(tmp_path):
    pts = np.random.default_rng(3).normal(size=(20, 3))
    io.write_cloud(tmp_path / "c.npy", pts)
    np.testing.assert_array_equal(io.read_cloud(tmp_path / "c.npy"), pts)
    np.save(tmp_path / "i.npy", np.arange(6).reshape(2, 3))
    back = io.read_cloud(tmp_path / "i.npy")
    assert back.dtype == float and back.tolist() == [[0, 1, 2], [3, 4, 5]]


@settings(max_examples=25, deadline=None)
@given(
    pts=arrays(
        np.float32,
        st.tuples(st.integers(1, 30), st.just(3)),
        elements=st.floats(allow_nan=False, allow_infinity=False, width=32),
    ),
    fmt=st.sampled_from(FORMATS),
)
def test_property_round_trip_every_format(pts, fmt):
    ext, encoding = fmt
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"c.{ext}"
        io.write_cloud(path, pts.astype(float), encoding=encoding)
        back = io.read_cloud(path)
    atol = ASCII_PCD_ATOL if encoding == "ascii" and ext == "pcd" else 0.0
    np.testing.assert_allclose(back, pts.astype(float), rtol=0, atol=atol)


# ----------------------------------------------------------------------------- bad clouds


def _put(path: Path, content: str | bytes) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


def _truncate(path: Path, n_bytes: int) -> None:
    path.write_bytes(path.read_bytes()[:-n_bytes])


def _pcd(tmp_path: Path, encoding: str, cut: int) -> Path:
    path = tmp_path / f"t_{encoding}.pcd"
    io.write_cloud(path, _grid(), encoding=encoding)
    _truncate(path, cut)
    return path


BAD_CLOUDS = {
    "missing": (lambda d: d / "nope.pcd", "no such file"),
    "empty": (lambda d: _put(d / "e.pcd", b""), "empty file"),
    "unknown extension": (lambda d: d / "a.las", r"unknown point cloud extension.*\.pcd"),
    "garbage header": (
        lambda d: _put(d / "g.pcd", b"\x89PNG\r\n\xff\xfe\x00junk\n"),
        "corrupt",
    ),
    "incomplete header": (
        lambda d: _put(d / "h.pcd", "VERSION 0.7\nFIELDS x y z\nDATA ascii\n1 2 3\n"),
        "corrupt",
    ),
    "binary cut by one point": (lambda d: _pcd(d, "binary", 12), "header says 1000 points"),
    "binary cut mid point": (lambda d: _pcd(d, "binary", 5), "corrupt"),
    "compressed cut": (lambda d: _pcd(d, "binary_compressed", 7), "corrupt"),
    "ascii missing column": (lambda d: _pcd(d, "ascii", 20), "corrupt"),
    "two columns": (lambda d: _put(d / "a.xyz", "1 2\n3 4\n"), "column"),
    "ragged": (lambda d: _put(d / "r.xyz", "1 2 3\n3 4\n"), "corrupt"),
    "header only": (lambda d: _put(d / "h.csv", "x,y,z\n"), "no points"),
    "blank": (lambda d: _put(d / "b.txt", "\n \n"), "no points"),
    "inf row": (lambda d: _put(d / "i.xyz", "1 2 inf\n"), "1 of 1"),
    "npy shape": (lambda d: np.save(d / "s.npy", np.zeros((4, 2))) or d / "s.npy", r"\(4, 2\)"),
    "ply no vertex": (
        lambda d: _put(
            d / "n.ply", "ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n"
        ),
        "no 'vertex'",
    ),
    "folder": (lambda d: (d / "dir.xyz").mkdir() or d / "dir.xyz", "not a regular file"),
}


@pytest.mark.parametrize("case", list(BAD_CLOUDS))
def test_bad_cloud_raises_one_line_value_error_naming_file(tmp_path, case):
    make, problem = BAD_CLOUDS[case]
    path = make(tmp_path)
    with pytest.raises(ValueError, match=problem) as info:
        io.read_cloud(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message


def test_library_errors_are_chained(tmp_path):
    path = _pcd(tmp_path, "binary_compressed", 7)
    with pytest.raises(ValueError) as info:
        io.read_cloud(path)
    assert info.value.__cause__ is not None


def test_write_cloud_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="encoding must be one of"):
        io.write_cloud(tmp_path / "a.pcd", [[0, 0, 0]], encoding="lzf")
    with pytest.raises(ValueError, match=r"a\.pcd: points contains 1 point"):
        io.write_cloud(tmp_path / "a.pcd", [[np.nan, 0, 0]])
    with pytest.raises(ValueError, match="at least 1"):
        io.write_cloud(tmp_path / "a.pcd", np.zeros((0, 3)))
    with pytest.raises(ValueError, match="unknown point cloud extension"):
        io.write_cloud(tmp_path / "a.stl", [[0, 0, 0]])
    with pytest.raises(ValueError, match="does not exist"):
        io.write_cloud(tmp_path / "no" / "a.pcd", [[0, 0, 0]])
    assert not any(tmp_path.iterdir())


def test_write_is_atomic_when_writer_fails(tmp_path, monkeypatch):
    path = tmp_path / "c.ply"
    io.write_cloud(path, [[1.0, 2.0, 3.0]])
    before = path.read_bytes()

    def broken(fh, pts, encoding):
        fh.write(b"ply\nformat ascii 1.0\n")  # half a file
        raise RuntimeError("disk on fire")

    monkeypatch.setitem(io._CLOUD_WRITERS, ".ply", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        io.write_cloud(path, [[4.0, 5.0, 6.0]])
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.ply"]


# ----------------------------------------------------------------------------- meshes


@pytest.mark.parametrize("ext", ["stl", "ply", "obj"])
def test_read_mesh_units(tmp_path, ext):
    box_m = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    box_m.export(tmp_path / f"m.{ext}")  # written by trimesh, not by us
    box_m.copy().apply_scale(1000.0).export(tmp_path / f"mm.{ext.upper()}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        in_m = io.read_mesh(tmp_path / f"m.{ext}", units="m")
        from_mm = io.read_mesh(tmp_path / f"mm.{ext.upper()}", units="mm")
    for mesh in (in_m, from_mm):
        assert isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) == 12
        np.testing.assert_allclose(np.sort(mesh.extents), [0.1, 0.2, 0.3], rtol=1e-6)
        np.testing.assert_allclose(mesh.volume, 0.006, rtol=1e-5)


def test_mesh_unit_warnings(tmp_path):
    trimesh.creation.box(extents=(100, 200, 300)).export(tmp_path / "mm.stl")
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(tmp_path / "m.stl")
    with pytest.warns(UserWarning, match=r"units.*looks like millimetres, pass units='mm'"):
        io.read_mesh(tmp_path / "mm.stl")
    with pytest.warns(UserWarning, match="looks like metres given as mm"):
        mesh = io.read_mesh(tmp_path / "m.stl", units="mm")
    np.testing.assert_allclose(mesh.extents.max(), 3e-4, rtol=1e-6)  # still converted
    with pytest.raises(ValueError, match=r"units must be one of.*'cm'"):
        io.read_mesh(tmp_path / "m.stl", units="cm")


def test_check_cloud_units():
    with pytest.warns(UserWarning, match=r"scan: .*millimetres.*units"):
        io.check_cloud_units([[0, 0, 0], [120.0, 0, 0]], "scan")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        io.check_cloud_units([[0, 0, 0], [0.3, 0, 0]], "scan")
        io.check_cloud_units(np.zeros((0, 3)), "scan")


def test_write_mesh_round_trip(tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    for ext in io.MESH_EXTENSIONS:
        io.write_mesh(tmp_path / f"s{ext}", mesh)
        back = io.read_mesh(tmp_path / f"s{ext}")
        assert back.faces.shape == mesh.faces.shape
        np.testing.assert_allclose(back.volume, mesh.volume, rtol=1e-5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.obj", "s.ply", "s.stl"]
    with pytest.raises(ValueError, match="no faces"):
        io.write_mesh(tmp_path / "e.stl", trimesh.Trimesh())
    with pytest.raises(ValueError, match=r"must be a trimesh\.Trimesh"):
        io.write_mesh(tmp_path / "e.stl", np.zeros((3, 3)))


BAD_MESHES = {
    "missing": (lambda d: d / "nope.stl", "no such file"),
    "empty": (lambda d: _put(d / "e.stl", b""), "empty file"),
    "unknown extension": (lambda d: d / "a.pcd", r"unknown mesh extension.*\.stl, \.ply, \.obj"),
    "garbage stl": (lambda d: _put(d / "g.stl", b"junk " * 40), "no faces"),
    "garbage ply": (lambda d: _put(d / "g.ply", b"junk " * 40), "cannot"),
    "vertices only": (
        lambda d: _put(d / "v.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
        "no faces",
    ),
}


@pytest.mark.parametrize("case", list(BAD_MESHES))
def test_bad_mesh_raises_one_line_value_error_naming_file(tmp_path, case):
    make, problem = BAD_MESHES[case]
    path = make(tmp_path)
    with pytest.raises(ValueError, match=problem) as info:
        io.read_mesh(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


@pytest.mark.skipif(not SCANNED.is_dir(), reason="shared/data/scanned not present")
def test_read_real_scanned_stl_in_mm():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh = io.read_mesh(SCANNED / "small_container.stl", units="mm")
    assert len(mesh.faces) > 1000
    assert 0.05 < mesh.extents.max() < 0.5


# ----------------------------------------------------------------------------- PCD sizes
def _rewrite_header(path: Path, key: str, value: str) -> None:
    raw = path.read_bytes()
    end = raw.index(b"\nDATA ")
    end = raw.index(b"\n", end + 1) + 1
    lines = raw[:end].decode().splitlines()
    lines = [f"{key} {value}" if line.split(" ", 1)[0] == key else line for line in lines]
    path.write_bytes(("\n".join(lines) + "\n").encode() + raw[end:])


@pytest.mark.parametrize("encoding", ["binary", "binary_compressed"])
def test_pcd_with_fewer_points_in_the_header_than_in_the_body_is_refused(tmp_path, encoding):
    # 1000 points written, the header then claims 999: read silently with scrambled
    # columns before (binary_compressed) or with a point ignored (binary)
    path = tmp_path / "c.pcd"
    pts = _grid()
    PointCloud.from_xyz_points(pts.astype(np.float32)).save(path, Encoding(encoding))
    _rewrite_header(path, "WIDTH", "999")
    _rewrite_header(path, "POINTS", "999")
    with pytest.raises(ValueError, match=r"c\.pcd: .*(POINTS 999|trailing bytes)") as err:
        io.read_cloud(path)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("encoding", ["binary", "binary_compressed"])
def test_pcd_with_trailing_bytes_is_refused(tmp_path, encoding):
    path = tmp_path / "t.pcd"
    PointCloud.from_xyz_points(_grid().astype(np.float32)).save(path, Encoding(encoding))
    _put(path, path.read_bytes() + b"\x00" * 12)
    with pytest.raises(ValueError, match=r"t\.pcd: .*12 trailing bytes"):
        io.read_cloud(path)


def test_pcd_whose_width_times_height_is_not_points_is_refused(tmp_path):
    path = tmp_path / "o.pcd"
    io.write_cloud(path, _grid(), encoding="binary")
    _rewrite_header(path, "HEIGHT", "2")
    with pytest.raises(ValueError, match=r"o\.pcd: PCD header says WIDTH 1000 x HEIGHT 2 = "
                       r"2000 but POINTS 1000"):
        io.read_cloud(path)


def test_an_organised_pcd_of_the_right_size_is_read(tmp_path):
    path = tmp_path / "org.pcd"
    pts = _grid().astype(np.float32)  # 1000 = 40 x 25
    PointCloud.from_xyz_points(pts).save(path, Encoding("binary_compressed"))
    _rewrite_header(path, "WIDTH", "40")
    _rewrite_header(path, "HEIGHT", "25")
    np.testing.assert_array_equal(io.read_cloud(path), pts.astype(float))


# ----------------------------------------------------------------------------- surfaces
def test_a_surface_ply_shows_its_variance_as_property_quality_and_colours(tmp_path):
    from plyfile import PlyData

    mesh = trimesh.creation.icosphere(subdivisions=1)
    variance = np.linspace(0.0, 2e-4, len(mesh.vertices))
    mesh.vertex_attributes["variance"] = variance
    io.write_surface_mesh(tmp_path / "s.ply", mesh)
    vertex = PlyData.read(str(tmp_path / "s.ply"))["vertex"].data
    np.testing.assert_array_equal(vertex["variance"], variance)
    np.testing.assert_array_equal(vertex["quality"], variance)
    colours = np.column_stack([vertex["red"], vertex["green"], vertex["blue"]]).astype(int)
    assert len({tuple(c) for c in colours}) > 10  # a colour scale, not one colour
    # the lowest variance is the colour map's start, the highest its end (viridis)
    assert colours[0].tolist() == [68, 1, 84] and colours[-1].tolist() == [253, 231, 37]
    assert "variance" in mesh.vertex_attributes and not mesh.visual.defined  # input unchanged
