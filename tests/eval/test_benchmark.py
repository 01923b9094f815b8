"""Tests for gpatlas.eval.benchmark and the ``gpatlas benchmark`` command."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from gpatlas.cli import app
from gpatlas.eval import benchmark as bm
from gpatlas.eval.benchmark import (
    CampaignObject,
    CampaignSpec,
    builtin_campaign_objects,
    choose_campaign_objects,
    discover_objects,
    plan_runs,
    run_campaign,
    summary_markdown,
)
from gpatlas.folders.campaign import RESULT_COLUMNS, TIMING_COLUMNS, read_results_csv
from gpatlas.gp.surface import SurfaceParams
from gpatlas.perception.io import write_cloud
from gpatlas.presets import get_preset
from gpatlas.sim.objects import make_object

TINY_OBJECTS = ("kettle", "ladle")
TINY_STRATEGIES = ("random", "atlas-poke")


def tiny_preset():
    p = get_preset("default")
    return p.with_(history_resolution=16, surface=SurfaceParams(resolution=32))


@pytest.fixture(scope="module")
def tiny_objects(tmp_path_factory):
    """Two built-in objects with 2000-point ground-truth clouds (fast metrics)."""
    folder = tmp_path_factory.mktemp("gt")
    objects = []
    for name in TINY_OBJECTS:
        points, _ = trimesh.sample.sample_surface(make_object(name), 2000, seed=0)
        write_cloud(folder / f"{name}.ply", points)
        objects.append(CampaignObject(name, name, ground_truth=str(folder / f"{name}.ply")))
    return objects


def tiny_spec(objects, /, **changes) -> CampaignSpec:
    kwargs = dict(objects=objects, strategies=TINY_STRATEGIES, seeds=(0,),
                  preset=tiny_preset(), max_touches=2)
    kwargs.update(changes)
    return CampaignSpec(**kwargs)


def comparable(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def assert_same_rows(rows, expected, rtol=1e-9):
    """Equal rows, floats to ``rtol``: another process may round differently in the last bits
    (BLAS kernels depend on memory alignment), so bitwise equality is not promised."""
    rows, expected = comparable(rows), comparable(expected)
    assert [r.keys() for r in rows] == [r.keys() for r in expected]
    for row, want in zip(rows, expected, strict=True):
        exact = {k for k, v in want.items() if not isinstance(v, float)}
        assert {k: row[k] for k in exact} == {k: want[k] for k in exact}, want["run_id"]
        for key in want.keys() - exact:
            assert row[key] == pytest.approx(want[key], rel=rtol, nan_ok=True), \
                (want["run_id"], key)


@pytest.fixture(scope="module")
def pool_campaign(tmp_path_factory, tiny_objects):
    """The tiny campaign (2 objects × 2 strategies × 1 seed) run with two local workers."""
    out = tmp_path_factory.mktemp("pool")
    seen = []
    rows = run_campaign(tiny_spec(tiny_objects), out, workers=2,
                        command="gpatlas benchmark --tiny",
                        progress=lambda row, done, total: seen.append((done, total)))
    return out, rows, seen


# ----------------------------------------------------------------------------- planning


def test_plan_runs_ids_are_stable_sorted_and_complete():
    spec = CampaignSpec(builtin_campaign_objects(["mug", "bowl"]), ("random", "atlas-poke"),
                        (2, 0), "paper")
    ids = [t.run_id for t in plan_runs(spec)]
    assert ids == sorted(ids)
    assert len(set(ids)) == 2 * 2 * 2
    assert "bowl__atlas-poke__paper__s0" in ids and "mug__random__paper__s2" in ids
    assert ids == [t.run_id for t in plan_runs(spec)]


def test_campaign_spec_applies_overrides_and_validates(tiny_objects):
    spec = tiny_spec(tiny_objects, variance_target=0.05, max_touches=7)
    assert spec.resolved_preset.stop.variance_target == 0.05
    assert spec.resolved_preset.stop.max_touches == 7
    assert all(t.preset.stop.max_touches == 7 for t in plan_runs(spec))
    # tuples are accepted for objects
    spec = CampaignSpec([("a", "mug", "m", None, None)], ("random",), (0,))
    assert spec.objects[0] == CampaignObject("a", "mug")
    with pytest.raises(ValueError, match="nosuch"):
        builtin_campaign_objects(["mug", "nosuch"])
    bad = [dict(strategies=("random", "teleport")), dict(seeds=(0, 0)), dict(seeds=(-1,)),
           dict(seeds=()), dict(objects=[]), dict(preset="fancy"), dict(max_touches=-1),
           dict(variance_target=0.0), dict(probe="laser"),
           dict(objects=builtin_campaign_objects(["mug", "mug"]))]
    for changes in bad:
        with pytest.raises(ValueError):
            tiny_spec(tiny_objects, **changes)


def test_choose_campaign_objects_built_in_or_a_mesh_folder(tmp_path):
    assert choose_campaign_objects(["mug"]) == [CampaignObject("mug", "mug")]
    assert choose_campaign_objects() == builtin_campaign_objects()
    trimesh.creation.box(extents=(0.05, 0.05, 0.05)).export(tmp_path / "box.stl")
    assert [o.name for o in choose_campaign_objects(mesh_dir=tmp_path)] == ["box"]
    for kwargs, message in ((dict(names=["mug"], mesh_dir=tmp_path), "not both"),
                            (dict(gt_dir=tmp_path), "--gt-dir needs --mesh-dir"),
                            (dict(units="mm"), "--units applies to --mesh-dir")):
        with pytest.raises(ValueError, match=message):
            choose_campaign_objects(**kwargs)


# ----------------------------------------------------------------------------- campaigns


def test_pool_campaign_writes_results_summary_and_runs(pool_campaign, tiny_objects):
    out, rows, seen = pool_campaign
    assert [d for d, _ in seen] == [1, 2, 3, 4] and {t for _, t in seen} == {4}
    assert [r["status"] for r in rows] == ["ok"] * 4
    planned = plan_runs(tiny_spec(tiny_objects))
    assert [r["run_id"] for r in rows] == sorted(t.run_id for t in planned)
    for r in rows:
        result = json.loads((out / "runs" / r["run_id"] / "result.json").read_text())
        assert result["touches"] == r["touches"] <= 2
        assert result["params"]["history_resolution"] == 16
    # results.csv: the known columns first, floats round-trip exactly
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:len(RESULT_COLUMNS)] == list(RESULT_COLUMNS)
    assert read_results_csv(out / "results.csv") == [
        {c: r.get(c) for c in header} for r in rows]
    campaign = json.loads((out / "campaign.json").read_text())
    assert campaign["strategies"] == list(TINY_STRATEGIES)
    assert campaign["preset_params"]["stop"]["max_touches"] == 2
    summary = (out / "summary.md").read_text()
    assert "| kettle |" in summary and "| ladle |" in summary and "| **mean** |" in summary
    assert "random touches" in summary and "atlas-poke error mm" in summary
    assert "gpatlas benchmark --tiny" in summary
    # the band's reach (what a tolerance goal stops on) is a column of both
    assert "band_max_m" in header and all(r["band_max_m"] > 0 for r in rows)
    assert " band max mm |" in summary.split("## Details")[1]


def test_dask_local_cluster_gives_identical_rows(pool_campaign, tiny_objects, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, pool_rows, _ = pool_campaign
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        rows = run_campaign(tiny_spec(tiny_objects), tmp_path, dask_scheduler=cluster)
    assert_same_rows(rows, pool_rows)
    assert_same_rows(read_results_csv(tmp_path / "results.csv"),
                     read_results_csv(pool_campaign[0] / "results.csv"))


def test_restart_skips_finished_runs_and_redoes_unfinished(pool_campaign, tiny_objects,
                                                            monkeypatch):
    out, pool_rows, _ = pool_campaign
    calls = []
    real = bm.run_task

    def counting(task, out_root, blas_threads=None):
        calls.append(task.run_id)
        return real(task, out_root, blas_threads)

    monkeypatch.setattr(bm, "run_task", counting)
    results = sorted((out / "runs").glob("*/result.json"))
    mtimes = [p.stat().st_mtime_ns for p in results]
    rows = run_campaign(tiny_spec(tiny_objects), out, workers=1)
    assert calls == []
    assert [p.stat().st_mtime_ns for p in results] == mtimes
    assert rows == pool_rows  # read back from result.json, bit for bit
    # an interrupted run: folder present, result.json missing -> only that run is redone
    victim = pool_rows[0]["run_id"]
    (out / "runs" / victim / "result.json").unlink()
    (out / "runs" / victim / "stale.txt").write_text("left over")
    # in-process, BLAS limited to one thread (default) like the pool's workers
    rows = run_campaign(tiny_spec(tiny_objects), out, workers=1)
    assert calls == [victim]
    assert not (out / "runs" / victim / "stale.txt").exists()
    assert [p.stat().st_mtime_ns for p in results[1:]] == mtimes[1:]
    assert_same_rows(rows, pool_rows)


def test_restart_with_other_parameters_is_refused(pool_campaign, tiny_objects):
    out, _, _ = pool_campaign
    with pytest.raises(ValueError, match="max_touches"):
        run_campaign(tiny_spec(tiny_objects, max_touches=3), out)


def test_failed_run_is_a_row_not_fatal(tmp_path):
    broken = tmp_path / "broken.stl"
    broken.write_text("this is not an STL file\n")
    spec = CampaignSpec([CampaignObject("broken", str(broken))], ("random",), (0, 1),
                        tiny_preset(), max_touches=1)
    rows = run_campaign(spec, tmp_path / "out", command="cmd")
    assert [r["status"] for r in rows] == ["error", "error"]
    assert "broken.stl" in rows[0]["error"]
    assert (tmp_path / "out" / "runs" / rows[0]["run_id"] / "error.txt").is_file()
    assert not (tmp_path / "out" / "runs" / rows[0]["run_id"] / "result.json").exists()
    csv_rows = read_results_csv(tmp_path / "out" / "results.csv")
    assert [r["status"] for r in csv_rows] == ["error", "error"]
    assert "## Failed runs" in (tmp_path / "out" / "summary.md").read_text()


def test_dask_missing_says_install_the_extra(tiny_objects, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ValueError, match=r"gpatlas\[cluster\]"):
        run_campaign(tiny_spec(tiny_objects), tmp_path, dask_scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="not both"):
        run_campaign(tiny_spec(tiny_objects), tmp_path, workers=2,
                     dask_scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="workers"):
        run_campaign(tiny_spec(tiny_objects), tmp_path, workers=0)


# ----------------------------------------------------------------------------- --mesh-dir


@pytest.fixture
def mesh_dirs(tmp_path):
    """Meshes in mm: a.stl, b.ply, c.obj (+ a non-mesh file); clouds for a and b / c."""
    meshes, initial, gt = (tmp_path / d for d in ("meshes", "initial", "gt"))
    for d in (meshes, initial, gt):
        d.mkdir()
    trimesh.creation.icosphere(subdivisions=2, radius=40.0).export(meshes / "a.stl")
    trimesh.creation.box(extents=(60.0, 40.0, 30.0)).export(meshes / "b.ply")
    trimesh.creation.capsule(height=40.0, radius=20.0).export(meshes / "c.obj")
    (meshes / "notes.txt").write_text("not a mesh")
    rng = np.random.default_rng(0)
    sphere_cloud = trimesh.creation.icosphere(subdivisions=3, radius=40.0).vertices
    write_cloud(initial / "a.pcd", sphere_cloud[sphere_cloud[:, 2] > 0])
    write_cloud(initial / "b.xyz", rng.uniform(-20, 20, (50, 3)))
    write_cloud(initial / "zzz.ply", rng.uniform(-20, 20, (50, 3)))  # pairs with nothing
    write_cloud(gt / "c.ply", rng.uniform(-20, 20, (80, 3)))
    return meshes, initial, gt


def test_discover_objects_pairs_clouds_by_name(mesh_dirs):
    meshes, initial, gt = mesh_dirs
    objs = discover_objects(meshes, initial, gt, units="mm")
    by_name = {o.name: o for o in objs}
    assert [o.name for o in objs] == ["a", "b", "c"]
    assert {o.units for o in objs} == {"mm"}
    assert by_name["a"].initial_cloud == str((initial / "a.pcd").resolve())
    assert by_name["b"].initial_cloud == str((initial / "b.xyz").resolve())
    assert by_name["c"].initial_cloud is None and by_name["a"].ground_truth is None
    assert by_name["c"].ground_truth == str((gt / "c.ply").resolve())
    assert by_name["b"].mesh == str((meshes / "b.ply").resolve())
    # the same folder for meshes and clouds: b.ply is the mesh, not its own initial cloud
    with pytest.warns(UserWarning, match="no cloud pairs"):
        assert all(o.initial_cloud is None for o in discover_objects(meshes, meshes))
    # no initial dir: the camera view
    assert all(o.initial_cloud is None for o in discover_objects(meshes))


def test_discover_objects_rejects_bad_folders(mesh_dirs, tmp_path):
    meshes, initial, _ = mesh_dirs
    with pytest.raises(ValueError, match="nosuch"):
        discover_objects(tmp_path / "nosuch")
    with pytest.raises(ValueError, match="--initial-dir"):
        discover_objects(meshes, tmp_path / "nosuch")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no mesh files"):
        discover_objects(empty)
    with pytest.warns(UserWarning, match="no cloud pairs"):
        discover_objects(meshes, gt_dir=empty)
    write_cloud(initial / "a.xyz", np.zeros((5, 3)))
    with pytest.raises(ValueError, match="several clouds named 'a'"):
        discover_objects(meshes, initial)
    trimesh.creation.box().export(meshes / "c.stl")
    with pytest.raises(ValueError, match="several meshes named 'c'"):
        discover_objects(meshes)


def test_run_task_reads_clouds_in_the_object_units(mesh_dirs, tmp_path, monkeypatch):
    meshes, initial, gt = mesh_dirs
    seen = {}

    def fake_run(spec, mesh, out_dir, initial_cloud=None, ground_truth=None, run_info=None):
        seen[spec.object_name] = (mesh, initial_cloud, ground_truth)
        return {"object": spec.object_name, "strategy": spec.strategy, "seed": spec.seed,
                "touches": 0, "history": [], "params": {}}

    monkeypatch.setattr(bm, "run_simulated", fake_run)
    spec = CampaignSpec(discover_objects(meshes, initial, gt, units="mm"), ("random",), (0,))
    rows = run_campaign(spec, tmp_path / "out")
    assert [r["status"] for r in rows] == ["ok"] * 3
    mesh_a, init_a, gt_a = seen["a"]
    assert np.allclose(mesh_a.extents, 0.08)  # 80 mm sphere in metres
    from gpatlas.perception.io import read_cloud

    assert np.allclose(init_a, read_cloud(initial / "a.pcd") * 1e-3) and gt_a is None
    assert seen["b"][1].shape == (50, 3)
    assert seen["c"][1] is None
    assert np.allclose(seen["c"][2], read_cloud(gt / "c.ply") * 1e-3)


def _organised_view(path, view_mm: np.ndarray) -> None:
    """``view_mm`` as a real camera writes it: invalid pixels (NaN rows) and a flying pixel."""
    rows = np.vstack([view_mm, np.full((5, 3), np.nan), [[500.0, 500.0, 500.0]]])
    np.savetxt(path, rows)  # write_cloud refuses NaN, a camera driver does not


def test_a_real_views_invalid_pixels_and_outliers_are_cleaned_as_explore_cleans_them(
        mesh_dirs, tmp_path):
    meshes, initial, gt = mesh_dirs
    from gpatlas.perception.io import read_cloud

    view = read_cloud(initial / "a.pcd")
    (initial / "a.pcd").unlink()
    _organised_view(initial / "a.xyz", view)
    gt_rows = np.vstack([read_cloud(gt / "c.ply"), [[np.nan, 0.0, 0.0]]])
    (gt / "c.ply").unlink()
    np.savetxt(gt / "c.xyz", gt_rows)
    for name in ("b.ply", "c.obj"):
        (meshes / name).unlink()
    trimesh.creation.icosphere(subdivisions=2, radius=40.0).export(meshes / "c.stl")
    spec = tiny_spec(discover_objects(meshes, initial, gt, units="mm"), strategies=("random",))
    with pytest.warns(UserWarning) as said:
        rows = run_campaign(spec, tmp_path / "out")
    assert [r["status"] for r in rows] == ["ok", "ok"], rows
    messages = " ".join(str(w.message) for w in said)
    assert "a.xyz: kept" in messages and "NaN/inf" in messages  # each said once, up front
    assert sum("a.xyz: kept" in str(w.message) for w in said) == 1
    from gpatlas.eval.run import logged_run
    from gpatlas.explore.session import FILENAME, SessionLog

    run_a = tmp_path / "out" / "runs" / "a__random__default__s0"
    with SessionLog.open(run_a / FILENAME) as log:
        np.testing.assert_allclose(log.initial_cloud(), view * 1e-3)
    cleaning = logged_run(run_a)["initial_cloud_cleaning"]
    assert (cleaning["n_in"], cleaning["n_out"]) == (len(view) + 6, len(view))
    assert rows[0]["n_initial_points"] == len(view)


def test_a_view_with_too_few_points_left_stops_the_campaign_before_any_run(mesh_dirs,
                                                                           tmp_path):
    meshes, initial, _ = mesh_dirs
    (initial / "a.pcd").unlink()
    rows = np.full((40, 3), np.nan)
    rows[:4] = np.eye(4, 3) * 40.0  # four valid pixels
    np.savetxt(initial / "a.xyz", rows)
    spec = tiny_spec(discover_objects(meshes, initial, units="mm"), strategies=("random",))
    with pytest.raises(ValueError, match=r"a\.xyz: 4 of 40 points remain after cleaning"):
        run_campaign(spec, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_view_in_another_frame_is_warned_about_once_before_the_runs(mesh_dirs, tmp_path):
    meshes, initial, _ = mesh_dirs
    from gpatlas.perception.io import read_cloud

    view = read_cloud(initial / "a.pcd")
    write_cloud(initial / "a.pcd", view + np.array([0.0, 0.0, 300.0]))  # the camera's frame
    for name in ("b.ply", "c.obj"):
        (meshes / name).unlink()
    spec = tiny_spec(discover_objects(meshes, initial, units="mm"), strategies=("random",),
                     max_touches=0)
    with pytest.warns(UserWarning) as said:
        rows = run_campaign(spec, tmp_path / "out")
    off = [str(w.message) for w in said if "lies a median" in str(w.message)]
    assert len(off) == 1 and off[0].startswith("object 'a': the initial view lies a median ")
    assert [r["status"] for r in rows] == ["ok"]  # said, not refused: the user may mean it


# ----------------------------------------------------------------------------- outputs


def _row(obj, strategy, seed, touches, err_m, status="ok"):
    return {"run_id": f"{obj}__{strategy}__default__s{seed}", "status": status, "error": None,
            "object": obj, "strategy": strategy, "seed": seed, "touches": touches,
            "paper_rmse_m": err_m, "mean_nn_m": 2 * err_m, "within_tolerance": 0.8,
            "fscore_5mm": 0.5, "converged": True,
            "time_plan_s": 0.25, "time_update_s": 0.5, "ci95_coverage": 0.9,
            "z_rms": 0.1 * seed, "touch_z_rms": 0.5 + 0.2 * seed,
            "band_max_m": 0.01 + 0.002 * seed}


def test_summary_table_values_against_hand_computation():
    rows = [_row("x", "s", 0, 8, 0.002), _row("x", "s", 1, 10, 0.003),
            _row("y", "s", 0, 4, 0.001), _row("y", "s", 1, 6, 0.005)]
    text = summary_markdown(rows, command="gpatlas benchmark --objects x,y")
    # x: touches 9 ± sd(8, 10) = 1.414; error 2.5 ± 0.707 mm
    assert "| x | 9.0 ± 1.4 | 2.50 ± 0.71 |" in text
    assert "| y | 5.0 ± 1.4 | 3.00 ± 2.83 |" in text
    # mean of object means 7.0; per-seed averages (6, 8) -> sd 1.414; error (1.5, 4.0) mm
    assert "| **mean** | 7.0 ± 1.4 | 2.75 ± 1.77 |" in text
    # band max: (10, 12) mm -> 11.0 ± 1.4; touch z rms (0.5, 0.7) -> 0.600 ± 0.141
    assert "| x | s | 2/2 | 2/2 | 9.0 ± 1.4 | 2.50 ± 0.71 | 5.00 ± 1.41 | 0.800 ± 0.000 | " \
           "11.0 ± 1.4 | 0.500 ± 0.000 | 0.900 ± 0.000 | 0.050 ± 0.071 | 0.600 ± 0.141 | " \
           "0.750 ± 0.000 |" in text
    assert "```\ngpatlas benchmark --objects x,y\n```" in text
    failed = summary_markdown([*rows, {**_row("y", "s", 2, 0, 0.0, "error"),
                                       "error": "ValueError: boom"}])
    assert "`y__s__default__s2`: ValueError: boom" in failed
    assert "| y | 5.0 ± 1.4 | 3.00 ± 2.83 |" in failed  # failed runs are not averaged


# ----------------------------------------------------------------------------- the command


def _invoke(args):
    return CliRunner().invoke(app, ["benchmark", *args])


@pytest.mark.parametrize(("args", "needle"), [
    (["--objects", "mug,teapot"], "teapot"),
    (["--strategies", "random,teleport"], "teleport"),
    (["--seeds", "0,x"], "0,x"),
    (["--seeds", "1,1"], "1,1"),
    (["--workers", "0"], "--workers"),
    (["--workers", "2", "--dask-scheduler", "tcp://127.0.0.1:1"], "not both"),
    (["--mesh-dir", "/nonexistent/meshes"], "/nonexistent/meshes"),
    (["--objects", "mug", "--mesh-dir", "."], "not both"),
    (["--initial-dir", "."], "--mesh-dir"),
    (["--units", "inch"], "inch"),
    (["--preset", "fancy"], "fancy"),
    (["--max-touches", "-1"], "max_touches"),
])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, args, needle):
    result = _invoke([*args, "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], result.stderr
    assert "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


def test_cli_mesh_dir_campaign_end_to_end(mesh_dirs, tmp_path):
    meshes, initial, _ = mesh_dirs
    (meshes / "b.ply").unlink()
    (meshes / "c.obj").unlink()
    out = tmp_path / "out"
    args = ["--mesh-dir", str(meshes), "--initial-dir", str(initial), "--units", "mm",
            "--strategies", "random", "--seeds", "0", "--max-touches", "0", "--out", str(out),
            "--set", "gp.noise_camera=0.002"]
    result = _invoke(args)
    assert result.exit_code == 0, result.output
    rows = read_results_csv(out / "results.csv")
    assert [(r["run_id"], r["status"]) for r in rows] == [("a__random__default__s0", "ok")]
    from gpatlas.perception.io import read_cloud

    assert rows[0]["n_initial_points"] == len(read_cloud(initial / "a.pcd"))
    summary = (out / "summary.md").read_text()
    assert "| a |" in summary
    command = summary.split("```\n")[1].splitlines()[0]
    assert command.startswith("gpatlas benchmark --mesh-dir ")
    assert "--initial-dir" in command and "--units mm" in command and "--max-touches 0" in command
    assert "--set gp.noise_camera=0.002" in command
    from gpatlas.eval.run import logged_run

    assert logged_run(out / "runs" / rows[0]["run_id"])["preset"]["gp"]["noise_camera"] == 0.002
    assert "| a |" in result.stdout
    # the recorded command is complete: running it again resumes (nothing to do)
    mtime = (out / "runs" / rows[0]["run_id"] / "result.json").stat().st_mtime_ns
    import shlex

    again = _invoke(shlex.split(command)[2:])
    assert again.exit_code == 0, again.output
    assert (out / "runs" / rows[0]["run_id"] / "result.json").stat().st_mtime_ns == mtime


def test_cli_campaign_rejects_the_flying_pixels_of_its_views(flying_mug_view, tmp_path):
    """--flying-jump cleans each --initial-dir view seen from its PCD's VIEWPOINT (or from
    --camera-at), as explore cleans --initial-cloud; a resume with another rule is refused."""
    from gpatlas.eval.run import logged_run
    from gpatlas.perception.clean import CleanParams, clean_cloud
    from gpatlas.perception.io import read_cloud

    meshes, initial = tmp_path / "meshes", tmp_path / "views"
    meshes.mkdir(), initial.mkdir()
    mug = make_object("mug")
    mug.apply_scale(1000.0)
    mug.export(meshes / "mug.stl")
    view, eye = flying_mug_view  # millimetres
    write_cloud(initial / "mug.pcd", read_cloud(view), viewpoint=eye)
    expected = clean_cloud(read_cloud(view) / 1000.0, CleanParams(flying_jump_m=0.01),
                           viewpoint=eye / 1000.0)[1]
    assert expected.flying > 10

    def campaign(out, *rule):
        result = _invoke(["--mesh-dir", str(meshes), "--initial-dir", str(initial),
                          "--units", "mm", "--strategies", "random", "--seeds", "0",
                          "--max-touches", "0", "--set", "surface.resolution=24",
                          "--out", str(out), *rule])
        run = out / "runs" / "mug__random__default__s0"
        return result, run

    result, run = campaign(tmp_path / "a", "--flying-jump", "10mm")
    assert result.exit_code == 0, result.output
    logged = logged_run(run)
    assert logged["initial_cloud_cleaning"]["flying"] == expected.flying
    assert logged["flying_pixel_rule"] == {"flying_jump_m": 0.01, "camera_at_m": None}
    assert read_results_csv(tmp_path / "a" / "results.csv")[0]["n_initial_points"] == \
        expected.n_out
    given = ["--flying-jump", "10mm", "--camera-at", *map(str, eye)]
    result, run = campaign(tmp_path / "b", *given)
    assert result.exit_code == 0, result.output
    assert logged_run(run)["initial_cloud_cleaning"]["flying"] == expected.flying
    command = (tmp_path / "b" / "summary.md").read_text().split("```\n")[1].splitlines()[0]
    assert "--camera-at " + " ".join(map(str, eye)) in command
    result, run = campaign(tmp_path / "a")  # resumed without the rule
    assert result.exit_code == 2 and "flying_pixel_rule" in result.stderr, result.output
    plain = CampaignObject("mug", str(meshes / "mug.stl"), "mm", str(initial / "mug.pcd"))
    assert bm._read_object_clouds(plain)[2]["initial_cloud_cleaning"]["flying"] == 0
    result, _ = campaign(tmp_path / "d", "--camera-at", "0", "0", "0")
    assert result.exit_code == 2 and "--camera-at is the camera's position" in result.stderr


def test_the_flying_pixel_rule_of_a_campaign_object_is_checked(tmp_path):
    write_cloud(tmp_path / "view.xyz", np.random.default_rng(0).uniform(0.0, 0.1, (20, 3)))
    view = str(tmp_path / "view.xyz")
    with pytest.raises(ValueError, match="flying_jump_m must be a finite length >= 0"):
        CampaignObject("a", "mug", initial_cloud=view, flying_jump_m=-0.01)
    with pytest.raises(ValueError, match="this object has none"):
        CampaignObject("a", "mug", flying_jump_m=0.01)
    with pytest.raises(ValueError, match="camera_at_m is for the flying-pixel rule"):
        CampaignObject("a", "mug", initial_cloud=view, camera_at_m=(0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="camera_at_m must be 3 finite coordinates"):
        CampaignObject("a", "mug", initial_cloud=view, flying_jump_m=0.01,
                       camera_at_m=(0.0, np.inf, 1.0))
    with pytest.raises(ValueError, match="--flying-jump needs --mesh-dir"):
        choose_campaign_objects(["mug"], flying_jump_m=0.01)
    make_object("mug").export(tmp_path / "mug.stl")
    with pytest.raises(ValueError, match="give --initial-dir"):
        discover_objects(tmp_path, flying_jump_m=0.01)
    with pytest.raises(ValueError, match="needs the camera's position"):  # an XYZ file
        bm._read_object_clouds(CampaignObject("a", "mug", initial_cloud=view,
                                              flying_jump_m=0.01))


def test_a_run_given_its_mesh_loads_none_and_makes_the_same_row(pool_campaign, tiny_objects,
                                                                 tmp_path, monkeypatch):
    """The pool sends each object's mesh (built once in the parent) with its runs."""
    from gpatlas.sim import objects

    _, pool_rows, _ = pool_campaign
    task = plan_runs(tiny_spec(tiny_objects))[0]
    arrays = bm._mesh_arrays(task.object)
    mesh = bm._mesh_from_arrays(arrays)
    built = make_object(task.object.mesh)
    np.testing.assert_array_equal(mesh.vertices, built.vertices)
    np.testing.assert_array_equal(mesh.faces, built.faces)
    assert mesh.metadata == built.metadata

    def no_loading(*args, **kwargs):
        raise AssertionError("the mesh was loaded again")

    monkeypatch.setattr(objects, "load_object", no_loading)
    row = bm.run_task(task, tmp_path, 1, mesh=arrays)
    assert row["status"] == "ok", row
    assert_same_rows([row], [r for r in pool_rows if r["run_id"] == task.run_id])
    assert bm._mesh_arrays(task.object) is None  # cannot be loaded: the run reports it
