"""The command line on the real-robot path (issue #13): one-line usage errors, run folders
that refuse to be clobbered or shared, sensor clouds, surfaces and reports from a log."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gpatlas.cli import app

runner = CliRunner()


def _bad(args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    return lines[0]


def _ok(args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


# ------------------------------------------------------------------ usage errors
@pytest.mark.parametrize(("args", "expected"), [
    (["fit", "--bogus"], "No such option: --bogus"),
    (["fit", "--cloud"], "'--cloud' requires an argument"),
    (["fit", "--out", "x.ply"], "Missing option '--cloud'"),
    (["teleport"], "No such command 'teleport'"),
    (["explore", "--seed", "abc", "--out", "r"], "Invalid value for '--seed'"),
])
def test_usage_errors_are_one_line(args, expected):
    line = _bad(args)
    assert line.startswith("gpatlas: error: ") and expected in line


def test_no_arguments_still_shows_the_help():
    result = runner.invoke(app, [])
    assert "Usage" in result.output and "explore" in result.output


# ------------------------------------------------------------------ run folders
def test_out_at_a_file_or_under_a_file_is_one_line(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    assert "exists and is not a folder" in _bad(["explore", "--object", "mug", "--out", f])
    assert f"{f} is a file, not a folder" in _bad(["explore", "--object", "mug", "--out",
                                                   f / "run"])
    assert f.read_text() == "x"


def test_out_in_a_read_only_folder_is_one_line(tmp_path, monkeypatch):
    import gpatlas.folders.run as run_folder

    # (root may write anywhere, so the check is made to see a read-only folder)
    monkeypatch.setattr(run_folder, "_writable", lambda folder: False)
    (tmp_path / "ro").mkdir()
    assert "folder is not writable" in _bad(["explore", "--object", "mug", "--out",
                                             tmp_path / "ro"])


def test_os_errors_are_one_line(tmp_path, monkeypatch):
    def denied(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", denied)
    line = _bad(["explore", "--object", "mug", "--out", tmp_path / "new" / "run"])
    assert line == f"gpatlas: error: {tmp_path / 'new' / 'run'}: Permission denied"


def test_a_fresh_out_into_a_run_folder_is_refused(tmp_path):
    (tmp_path / "session.sqlite").write_bytes(b"")
    line = _bad(["explore", "--object", "mug", "--out", tmp_path])
    assert "holds a run already" in line and "--resume" in line and "--overwrite" in line
    assert "--overwrite replaces a run" in _bad(["explore", "--resume", tmp_path,
                                                 "--overwrite"])


QUICK = ["explore", "--object", "mug", "--max-touches", "1", "--history-resolution", "0",
         "--resolution", "16", "--no-report"]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("quick") / "run"
    _ok([*QUICK, "--out", folder])
    return folder


def test_overwrite_replaces_the_run(quick_run, tmp_path):
    import shutil

    folder = tmp_path / "run"
    shutil.copytree(quick_run, folder)
    (folder / "frames.npz").write_bytes(b"stale")  # a file the new run does not write
    _ok([*QUICK, "--out", folder, "--overwrite", "--seed", "1"])
    assert not (folder / "frames.npz").exists()
    assert json.loads((folder / "result.json").read_text())["seed"] == 1


HOLDER = textwrap.dedent("""
    import sys, time
    from gpatlas.explore.session import lock_session
    lock = lock_session(sys.argv[1])
    print("locked", flush=True)
    time.sleep(120)
""")


def test_a_second_resume_of_a_folder_in_use_exits_2(quick_run):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(quick_run / "session.sqlite")],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        line = _bad(["explore", "--resume", quick_run])
        assert f"{quick_run}: in use by process {proc.pid}" in line
        line = _bad([*QUICK, "--out", quick_run, "--overwrite"])
        assert f"in use by process {proc.pid}" in line
        assert (quick_run / "result.json").exists()  # nothing was replaced
    finally:
        proc.kill()
        proc.wait()


# ------------------------------------------------------------------ camera clouds
def _organised_pcd(path, width=64, height=48, valid=220, seed=0):
    """A RealSense-like organised cloud: WIDTH x HEIGHT pixels, NaN where depth is missing,
    the valid pixels on a 5 cm sphere's visible cap (metres)."""
    import numpy as np
    from pypcd4 import Encoding, PointCloud

    rng = np.random.default_rng(seed)
    pts = np.full((width * height, 3), np.nan, dtype=np.float32)
    d = rng.normal(size=(valid, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = -np.abs(d[:, 2])  # the half facing the camera
    pts[rng.choice(width * height, valid, replace=False)] = 0.05 * d + [0.0, 0.0, 0.5]
    cloud = PointCloud.from_xyz_points(pts)
    cloud.metadata.width, cloud.metadata.height = width, height
    cloud.save(path, Encoding("binary_compressed"))
    return path


def _lines(output: str) -> list[str]:
    return [line for line in output.strip().splitlines() if line.strip()]


def test_fit_and_plan_drop_the_nan_pixels_of_an_organised_cloud_in_one_line(tmp_path):
    cloud = _organised_pcd(tmp_path / "realsense.pcd")
    out = _ok(["fit", "--cloud", cloud, "--out", tmp_path / "s.ply", "--resolution", "24"])
    warning, summary = _lines(out)
    assert warning.startswith("gpatlas: warning: ") and "kept 220 of 3072 points" in warning
    assert "dropped 2852 of 3072 points with NaN/inf coordinates" in warning
    assert json.loads(summary)["kept"] == 220
    out = _ok(["plan", "--cloud", cloud, "--json"])
    warning, data = _lines(out)
    assert "kept 220 of 3072 points" in warning  # the same cleaning step
    data = json.loads(data)
    assert data["cloud"]["cleaning"]["nonfinite"] == 2852 and data["frame_id"] is None


def test_fit_and_plan_reject_flying_pixels_with_the_cameras_position(tmp_path, flying_mug_view):
    cloud, eye = flying_mug_view
    camera_at = [f"{v:.6f}" for v in eye]  # in the cloud's units
    args = ["plan", "--cloud", cloud, "--units", "mm", "--json", "--flying-jump", "10mm"]
    warning, data = _lines(_ok([*args, "--camera-at", *camera_at]))
    assert "flying pixel(s)" in warning
    flying = json.loads(data)["cloud"]["cleaning"]["flying"]
    assert flying > 10
    out = _ok(["fit", "--cloud", cloud, "--units", "mm", "--out", tmp_path / "s.ply",
               "--resolution", "24", "--flying-jump", "0.01", "--camera-at", *camera_at])
    assert f"rejected {flying} flying pixel(s)" in _lines(out)[0]
    assert "needs the camera's position" in _bad(args)  # an XYZ file records none
    assert "3 finite coordinates" in _bad([*args, "--camera-at", "0", "nan", "1"])
    assert "inside the cloud's convex hull" in _bad([*args, "--camera-at", "0", "0", "40"])
    plain = json.loads(_lines(_ok(args[:-2]))[-1])  # without the rule
    assert plain["cloud"]["cleaning"]["flying"] == 0


def test_the_flying_pixel_rule_takes_a_pcd_files_viewpoint(tmp_path, flying_mug_view):
    from gpatlas.perception.io import read_cloud, write_cloud

    view, eye = flying_mug_view
    pcd = tmp_path / "view.pcd"
    write_cloud(pcd, read_cloud(view), viewpoint=eye)  # millimetres, as the points
    args = ["plan", "--cloud", pcd, "--units", "mm", "--json", "--flying-jump", "10mm"]
    from_file = json.loads(_lines(_ok(args))[-1])["cloud"]["cleaning"]
    given = json.loads(_lines(_ok([*args, "--camera-at", *map(str, eye)]))[-1])
    assert from_file["flying"] > 10 and from_file == given["cloud"]["cleaning"]
    write_cloud(pcd, read_cloud(view))  # VIEWPOINT 0 0 0, inside this view's hull
    assert "inside the cloud's convex hull" in _bad(args)


def test_too_few_points_after_cleaning_is_refused(tmp_path):
    cloud = _organised_pcd(tmp_path / "sparse.pcd", valid=6)
    line = _bad(["plan", "--cloud", cloud])
    assert "6 of 3072 points remain after cleaning" in line and "at least 10" in line


def test_a_millimetre_cloud_needs_units_mm(tmp_path):
    import numpy as np

    from gpatlas.perception.io import write_cloud

    rng = np.random.default_rng(3)
    d = rng.normal(size=(600, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cloud = tmp_path / "mm.xyz"
    # the seen half of a 5 cm sphere, in millimetres
    write_cloud(cloud, 50.0 * d[d[:, 0] > 0] + [400.0, 20.0, 300.0])
    for command in ("fit", "plan"):
        args = [command, "--cloud", cloud] + (["--out", tmp_path / "m.ply"]
                                              if command == "fit" else [])
        line = _bad(args)
        assert re.search(r"the cloud is (99\.\d|100) m across with --units m;", line)
        assert "--units mm" in line
    assert not (tmp_path / "m.ply").exists()
    _ok(["fit", "--cloud", cloud, "--units", "mm", "--out", tmp_path / "m.ply",
         "--resolution", "24"])
    import trimesh

    mesh = trimesh.load(tmp_path / "m.ply")
    assert 0.08 < mesh.extents.max() < 0.15  # metres
    # the V_max goal: on this half sphere a 5 mm tolerance leaves the atlas at its budget
    data = json.loads(_ok(["plan", "--cloud", cloud, "--units", "mm", "--json",
                           "--variance-target", "0.1"]))
    points = np.asarray(data["path"]["points"])
    assert data["status"] == "solution" and len(points)
    assert np.all(np.abs(np.linalg.norm(points - [0.4, 0.02, 0.3], axis=1) - 0.05) < 0.02)
    assert "cm" in _bad(["plan", "--cloud", cloud, "--units", "cm"])


def test_fit_models_a_large_cloud_as_plan_does(tmp_path):
    import numpy as np

    from gpatlas.perception.io import write_cloud

    rng = np.random.default_rng(4)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cloud = tmp_path / "big.npy"
    write_cloud(cloud, 0.05 * d)
    out = _ok(["fit", "--cloud", cloud, "--out", tmp_path / "big.ply", "--resolution", "24"])
    warning, summary = _lines(out)
    assert "voxel-downsampled" in warning
    assert json.loads(summary)["kept"] <= 3000 and json.loads(summary)["faces"] > 0


def test_plan_writes_plan_json(tmp_path):
    cloud = _organised_pcd(tmp_path / "c.pcd")
    _ok(["plan", "--cloud", cloud, "--out", tmp_path / "plan.json"])
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["charts"] and "frame_id" in data and data["cloud"]["source"]["units"] == "m"


def test_topic_options_are_for_bags_only(tmp_path):
    cloud = _organised_pcd(tmp_path / "c.pcd")
    assert "are for ROS bags" in _bad(["plan", "--cloud", cloud, "--topic", "/points"])
    assert "not both" in _bad(["plan", "--cloud", cloud, "--index", "0", "--time", "1"])


def test_the_run_folder_and_the_explorer_name_the_session_log_alike():
    from gpatlas.explore.session import FILENAME
    from gpatlas.folders.run import SESSION

    assert SESSION == FILENAME  # folders may not import explore: one name, checked here
