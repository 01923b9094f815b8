"""A run folder holding only a session log (what a robot leaves): replayed read-only into a
surface, a result without ground truth and a report (issue #13, section 4)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from gpatlas.actions import Observation
from gpatlas.cli import app
from gpatlas.eval.session_run import replay_session, write_session_files
from gpatlas.explore.loop import Explorer, ExplorerParams, RefusedObservation, StopCriteria
from gpatlas.explore.session import FILENAME, lock_session
from gpatlas.explore.strategies import make_strategy
from gpatlas.folders.run import read_result, read_surface, read_touches
from gpatlas.sim.probe import RayProbe


@pytest.fixture(scope="module")
def robot_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("robot")
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    d = trimesh.creation.icosphere(subdivisions=3).vertices
    cloud = 0.05 * d[d[:, 2] > 0.3]  # the top cap only
    probe = RayProbe(ball)
    explorer = Explorer(make_strategy("random"), stop=StopCriteria(max_touches=3, tolerance_m=None),
                        params=ExplorerParams(), rng=0).start(cloud, log=folder / FILENAME,
                                                              log_meta={"frame_id": "base"})
    action = explorer.propose()
    with pytest.raises(RefusedObservation):
        explorer.observe(Observation(contacts=[[1e3, 0.0, 0.0]]))  # a glitch
    explorer.observe(probe.execute(action))
    explorer.run(probe)
    explorer.close()
    return folder, explorer


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_replay_reads_a_snapshot_without_lock_or_change(robot_folder):
    folder, explorer = robot_folder
    before = _digest(folder / FILENAME)
    with lock_session(folder / FILENAME):  # the robot is still writing it
        session = replay_session(folder)
    assert _digest(folder / FILENAME) == before
    assert len(session.explorer.records_) == len(explorer.records_) == 3
    assert len(session.refused) == 1
    np.testing.assert_allclose(session.explorer.model_.value(np.zeros((1, 3))),
                               explorer.model_.value(np.zeros((1, 3))), atol=1e-12)


def test_session_files_report_what_the_log_knows(robot_folder, tmp_path):
    import shutil

    folder = tmp_path / "run"
    folder.mkdir()
    shutil.copy(robot_folder[0] / FILENAME, folder / FILENAME)
    result = write_session_files(folder, resolution=24)
    assert result == read_result(folder)
    assert result["source"] == "session log" and result["object"] == "run"
    assert result["touches"] == 3 and result["refused"] == 1 and result["frame_id"] == "base"
    assert not {"mean_nn_m", "paper_rmse_m", "rmse_m"} & set(result)
    assert not (folder / "ground_truth.ply").exists()
    assert len(read_touches(folder)) == 3
    surface = read_surface(folder)
    assert surface is not None and np.all(surface.variance >= 0)
    assert result["max_variance"] == pytest.approx(surface.variance.max())
    assert result["touch_z_rms"] > 0  # the touches' calibration check needs no ground truth


def test_report_and_surface_commands_on_a_log_only_folder(robot_folder, tmp_path):
    import shutil

    folder = tmp_path / "run"
    folder.mkdir()
    shutil.copy(robot_folder[0] / FILENAME, folder / FILENAME)
    runner = CliRunner()
    out = runner.invoke(app, ["surface", str(folder), "--out", str(tmp_path / "s.ply"),
                              "--resolution", "24"])
    assert out.exit_code == 0, out.output
    assert (tmp_path / "s.ply").is_file()
    touch_z_rms = json.loads(out.output)["touch_z_rms"]
    out = runner.invoke(app, ["report", str(folder)])
    assert out.exit_code == 0, out.output
    assert (folder / "report.html").is_file() and (folder / "result.json").is_file()
    assert touch_z_rms == read_result(folder)["touch_z_rms"] > 0
    empty = tmp_path / "empty"
    empty.mkdir()
    out = runner.invoke(app, ["surface", str(empty), "--out", str(tmp_path / "e.ply")])
    assert out.exit_code == 2 and "no session.sqlite" in out.output


def test_a_replay_calls_back_with_the_model_after_each_touch(robot_folder):
    folder, explorer = robot_folder
    seen = []
    session = replay_session(folder, callback=lambda e, record: seen.append(
        (record.index, e.model_.gp_.n_, e.model_.value(np.zeros((1, 3)))[0])))
    assert [s[0] for s in seen] == [r.index for r in explorer.records_]
    assert [s[1] for s in seen] == [r.n_points for r in explorer.records_]
    assert seen[-1][1] == session.explorer.model_.gp_.n_
    assert seen[-1][2] == pytest.approx(explorer.model_.value(np.zeros((1, 3)))[0], rel=1e-9)


def test_a_replay_with_another_gp_builds_another_model_and_leaves_the_log(robot_folder):
    folder, explorer = robot_folder
    before = _digest(folder / FILENAME)
    session = replay_session(folder, gp={"prior_radius": 1.5})
    assert _digest(folder / FILENAME) == before
    model = session.explorer.model_
    assert model.params_.prior_radius == 1.5 != explorer.model_.params_.prior_radius
    # the same observations (camera view and touches), another model
    assert len(session.explorer.records_) == len(explorer.records_)
    np.testing.assert_allclose(model.surface_points_, explorer.model_.surface_points_)
    assert not np.allclose(model.value(np.zeros((1, 3))), explorer.model_.value(np.zeros((1, 3))))
    assert replay_session(folder).explorer.model_.params_.prior_radius == 2.0


def test_a_replay_refuses_a_gp_change_it_cannot_make(robot_folder):
    folder, _ = robot_folder
    with pytest.raises(ValueError, match="no parameter 'no_such'"):
        replay_session(folder, gp={"no_such": 1})
    with pytest.raises(ValueError, match="prior_radius"):
        replay_session(folder, gp={"prior_radius": -1.0})


def test_surface_command_rebuilds_with_another_gp(robot_folder, tmp_path):
    folder, _ = robot_folder
    runner = CliRunner()
    plain = runner.invoke(app, ["surface", str(folder), "--out", str(tmp_path / "a.ply"),
                                "--resolution", "24"])
    changed = runner.invoke(app, ["surface", str(folder), "--out", str(tmp_path / "b.ply"),
                                  "--resolution", "24", "--set", "gp.prior_radius=1.5"])
    assert plain.exit_code == changed.exit_code == 0, changed.output
    assert json.loads(plain.output)["touch_z_rms"] != json.loads(changed.output)["touch_z_rms"]
    out = runner.invoke(app, ["surface", str(folder), "--out", str(tmp_path / "c.ply"),
                              "--set", "atlas.roots.focus=0"])
    assert out.exit_code == 2 and "gp.KEY=VALUE" in out.output
