"""Tests for gpatlas.folders.run: every file of a run folder, written and read back."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gpatlas.folders import run as run_folder
from gpatlas.folders.run import SurfaceSnapshot


def _surface(seed: int) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    mesh.vertex_attributes["variance"] = np.random.default_rng(seed).random(len(mesh.vertices))
    return mesh


@pytest.fixture
def written(tmp_path):
    rng = np.random.default_rng(0)
    surfaces = [_surface(k) for k in range(3)]
    contents = {
        "result": {"object": "ball", "touches": 2, "max_variance": np.float64(0.25),
                   "paper_rmse_m": float("nan"), "history": [{"touch": 1}, {"touch": 2}]},
        "touches": [{"index": 0, "action": {"kind": "poke", "target": (0.0, 0.0, 0.05)}}],
        "initial_cloud": rng.normal(size=(40, 3)) * 0.05,
        "ground_truth": trimesh.creation.box(extents=(0.1, 0.1, 0.1)),
        "surface": surfaces[-1],
        "frames": [SurfaceSnapshot.from_mesh(k, m) for k, m in enumerate(surfaces)],
        "plan": {"status": "solution", "charts": []},
        "unreachable": rng.normal(size=(5, 3)) * 0.05,
        "scene": {"boxes": [{"center": [0, 0, 0], "size": [1, 1, 1]}], "table_z": -0.1},
    }
    folder = tmp_path / "run"
    run_folder.write_run(folder, **contents)
    return folder, contents


def test_a_written_run_reads_back(written):
    folder, c = written
    assert run_folder.has_result(folder)
    assert run_folder.read_result(folder) == {**c["result"], "max_variance": 0.25,
                                              "paper_rmse_m": None}
    assert run_folder.read_touches(folder) == [
        {"index": 0, "action": {"kind": "poke", "target": [0.0, 0.0, 0.05]}}]
    assert run_folder.read_plan(folder) == c["plan"]
    assert run_folder.read_scene(folder) == c["scene"]
    np.testing.assert_array_equal(run_folder.read_initial_cloud(folder), c["initial_cloud"])
    np.testing.assert_array_equal(run_folder.read_unreachable(folder), c["unreachable"])
    gt = run_folder.read_ground_truth(folder)
    np.testing.assert_allclose(gt.bounds, c["ground_truth"].bounds)
    surface = run_folder.read_surface(folder)
    assert surface.touch == -1
    np.testing.assert_allclose(surface.vertices, c["surface"].vertices)
    np.testing.assert_array_equal(surface.faces, c["surface"].faces)
    np.testing.assert_allclose(surface.variance, c["surface"].vertex_attributes["variance"])
    frames = run_folder.read_frames(folder)
    assert [f.touch for f in frames] == [0, 1, 2]
    for frame, want in zip(frames, c["frames"], strict=True):  # stored as float32
        np.testing.assert_allclose(frame.vertices, want.vertices, rtol=1e-6)
        np.testing.assert_array_equal(frame.faces, want.faces)
        np.testing.assert_allclose(frame.variance, want.variance, rtol=1e-6)
        assert frame.max_variance == pytest.approx(float(np.max(want.variance)), rel=1e-6)


def test_optional_files_read_as_empty(tmp_path):
    run_folder.write_run(tmp_path, result={"touches": 0}, touches=[],
                         initial_cloud=np.ones((1, 3)),
                         ground_truth=trimesh.creation.box(extents=(0.1, 0.1, 0.1)))
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["ground_truth.ply", "initial_cloud.ply", "result.json", "touches.json"]
    assert run_folder.read_plan(tmp_path) is None and run_folder.read_scene(tmp_path) is None
    assert run_folder.read_frames(tmp_path) == () and run_folder.read_surface(tmp_path) is None
    assert run_folder.read_unreachable(tmp_path).shape == (0, 3)
    (tmp_path / "ground_truth.ply").unlink()
    assert run_folder.read_ground_truth(tmp_path) is None


def test_a_folder_without_result_is_not_a_run(tmp_path):
    assert not run_folder.has_result(tmp_path)
    with pytest.raises(ValueError, match=r"is not a run folder: it has no result\.json"):
        run_folder.read_result(tmp_path)
    (tmp_path / "result.json").write_text("[]")
    with pytest.raises(ValueError, match="expected a JSON object"):
        run_folder.read_result(tmp_path)


def test_bad_files_are_named(tmp_path):
    (tmp_path / "touches.json").write_text('{"not": "a list"}')
    with pytest.raises(ValueError, match=r"touches\.json: expected a JSON list"):
        run_folder.read_touches(tmp_path)
    np.savez(tmp_path / "frames.npz", vertices_0=np.zeros((3, 3)), faces_0=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="frame 0 has no variance_0"):
        run_folder.read_frames(tmp_path)
    np.savez(tmp_path / "frames.npz", vertices_0=np.zeros((3, 3)), variance_0=np.zeros(3),
             faces_0=np.array([[0, 1, 7]]))
    with pytest.raises(ValueError, match="frame 0 is inconsistent"):
        run_folder.read_frames(tmp_path)


def test_a_surface_without_variance_is_no_snapshot(tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=1)
    mesh.export(tmp_path / "surface.ply")
    assert run_folder.read_surface(tmp_path) is None
    snapshot = SurfaceSnapshot.from_mesh(3, mesh)  # no variance: zeros
    assert snapshot.touch == 3 and not snapshot.variance.any()


def test_read_plans_from_the_session_log(tmp_path):
    """Touch k (1-based) → the logged atlas; rows without an atlas are skipped; a bad log is
    one ValueError naming it."""
    import json
    import sqlite3

    assert run_folder.read_plans(tmp_path) == {}
    con = sqlite3.connect(tmp_path / run_folder.SESSION)
    con.execute("CREATE TABLE observations (touch INTEGER PRIMARY KEY, plan TEXT)")
    con.executemany("INSERT INTO observations VALUES (?, ?)", [
        (0, None), (1, json.dumps({"status": "naive", "atlas": None})),
        (2, json.dumps({"status": "solution", "atlas": {"charts": [], "status": "solution"}}))])
    con.commit()
    con.close()
    assert run_folder.read_plans(tmp_path) == {3: {"charts": [], "status": "solution"}}
    (tmp_path / run_folder.SESSION).write_bytes(b"not a database" * 100)
    with pytest.raises(ValueError, match=r"session\.sqlite: cannot read the logged plans"):
        run_folder.read_plans(tmp_path)


def test_frames_npz_holds_what_savez_compressed_would(written, tmp_path):
    """frames.npz (written at a faster zlib level): deflated members with the names and
    arrays np.savez_compressed writes."""
    import zipfile

    folder, c = written
    with zipfile.ZipFile(folder / run_folder.FRAMES) as archive:
        assert {i.compress_type for i in archive.infolist()} == {zipfile.ZIP_DEFLATED}
    arrays = {}
    for frame in c["frames"]:
        arrays[f"vertices_{frame.touch}"] = frame.vertices.astype(np.float32)
        arrays[f"faces_{frame.touch}"] = frame.faces.astype(np.int32)
        arrays[f"variance_{frame.touch}"] = frame.variance.astype(np.float32)
    np.savez_compressed(tmp_path / "reference.npz", **arrays)
    with np.load(folder / run_folder.FRAMES) as ours, np.load(tmp_path / "reference.npz") as ref:
        assert sorted(ours.files) == sorted(ref.files)
        for name in ref.files:
            assert ours[name].dtype == ref[name].dtype
            np.testing.assert_array_equal(ours[name], ref[name])
