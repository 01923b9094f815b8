"""The session log: exact round trips, kill safety, resume == uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from analytic_sphere import ray_entry, sphere_cap

from gpatlas.actions import Observation, Poke, Slide
from gpatlas.atlas.planner import AtlasParams
from gpatlas.explore.loop import Explorer, ExplorerParams, StopCriteria
from gpatlas.explore.session import (
    FILENAME,
    SCHEMA_VERSION,
    LogEntry,
    SessionLog,
    differences,
    json_dumps,
)
from gpatlas.explore.strategies import AtlasPoke, AtlasSlide, Proposal, RandomPoke
from gpatlas.gp.shape import GPParams

RADIUS = 0.05
CENTRE = np.array([0.02, 0.01, 0.3])
TIME_KEYS = {"time_plan_s", "time_update_s", "wall_time_s"}


class FreeSpaceSphere:
    """Analytic ray-sphere probe reporting free space and clearances (no gpatlas.sim)."""

    name = "analytic"

    def __init__(self, approach=0.05, travel=0.2, spacing=0.01):
        self.approach, self.travel, self.spacing = approach, travel, spacing

    def _line(self, target, d):
        start = target - self.approach * d
        t = ray_entry(start, d, CENTRE, RADIUS)
        stop = t if 0 <= t <= self.travel else self.travel
        s = np.arange(0.0, stop - self.spacing, self.spacing)
        hit = start + t * d if np.isfinite(t) and t <= self.travel else None
        return hit, start + s[:, None] * d, stop - s

    def execute(self, action):
        pts, dirs = ((action.target[None], action.direction[None]) if isinstance(action, Poke)
                     else (action.waypoints, action.directions))
        lines = [self._line(p, d) for p, d in zip(pts, dirs, strict=True)]
        hits = [h for h, _, _ in lines if h is not None]
        _, free, clearance = lines[0]
        if not hits:
            return Observation(free_space=free, free_space_clearance=clearance,
                               status="no_contact")
        return Observation(contacts=np.array(hits), free_space=free,
                           free_space_clearance=clearance, contact_forces=np.ones(len(hits)))


def cap_cloud():
    return sphere_cap(240, 0.2, CENTRE, RADIUS)


class SteppedRandomPoke(RandomPoke):
    """Random pokes (they draw from the rng) that report "converged" at a high variance
    target once the model has 3 touch points: the explorer then lowers its target mid-run."""

    def propose(self, model, rng, goal):
        if goal.variance_target > 0.5 and model.counts_()["touch"] >= 3:
            return Proposal(None, True, 0.4, status="converged")
        return super().propose(model, rng, goal)


def make_strategy():
    return SteppedRandomPoke(resolution=24)


STOP = StopCriteria(variance_target=0.05, max_touches=6, schedule_start=0.9,
                    schedule_step=0.3)
PARAMS = ExplorerParams(use_free_space=True)


def new_explorer(seed=3, log=None):
    return Explorer(make_strategy(), GPParams.paper(), stop=STOP, params=PARAMS,
                    rng=seed).start(cap_cloud(), log=log)


def queries():
    return CENTRE + np.random.default_rng(9).uniform(-0.08, 0.08, (200, 3))


def record_view(record) -> dict:
    """A touch record as JSON (NaN as None), without the times."""
    d = json.loads(json_dumps(record.to_dict()))
    return {k: v for k, v in d.items() if k not in TIME_KEYS}


# ------------------------------------------------------------------ the log itself
def _entry(i, rng):
    return LogEntry(touch=i, action=Slide(rng.normal(size=(3, 3)),
                                          rng.normal(size=(3, 3))).to_dict(),
                    observation=Observation(contacts=rng.normal(size=(2, 3)),
                                            contact_normals=rng.normal(size=(2, 3)),
                                            contact_forces=[0.5, 1.5]).to_dict(),
                    plan_status="solution", plan={"status": "solution", "atlas": {"n": i}},
                    rng_state=np.random.default_rng(i).bit_generator.state, target_index=1,
                    failures=0, variance_target=0.2, max_variance=float("nan"),
                    time_plan_s=0.25, t_proposed=1.0, t_observed=2.0)


def test_log_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(50, 3)) * np.pi
    path = tmp_path / FILENAME
    with SessionLog.create(path, {"params": {"a": 1.0 / 3.0}, "seed": 7}, cloud) as log:
        assert log.connection_.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert log.connection_.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
        entries = [_entry(i, rng) for i in range(3)]
        for e in entries:
            log.append(e)
        log.complete(1, n_points=99, renormalised=True, time_update_s=0.5,
                     extra={"contradicts_model": True})
        with pytest.raises(ValueError, match="appending touch 5"):
            log.append(_entry(5, rng))
        with pytest.raises(ValueError, match="no touch 7"):
            log.complete(7, 1, False, 0.1)
    with pytest.raises(ValueError, match="exists already"):
        SessionLog.create(path, {}, cloud)
    with SessionLog.open(path) as log:
        assert log.integrity_check() == "ok"
        meta = log.meta()
        assert meta["params"]["a"] == 1.0 / 3.0 and meta["seed"] == 7
        assert meta["schema_version"] == SCHEMA_VERSION
        np.testing.assert_array_equal(log.initial_cloud(), cloud)
        back = log.entries()
        assert len(log) == 3 and log.last_plan() == {"n": 2}
    for e, b in zip(entries, back, strict=True):
        assert b.action == e.action and b.observation == e.observation
        assert b.rng_state == e.rng_state and np.isnan(b.max_variance)
        assert Observation.from_dict(b.observation).to_dict() == e.observation
    assert not back[0].completed and back[1].completed
    assert back[1].n_points == 99 and back[1].renormalised and back[1].extra == {
        "contradicts_model": True}


def test_open_refuses_what_is_not_a_session_log(tmp_path):
    with pytest.raises(ValueError, match="no session log"):
        SessionLog.open(tmp_path / "missing.sqlite")
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(os.urandom(4096))
    with pytest.raises(ValueError, match="not a session log"):
        SessionLog.open(junk)
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(ValueError, match="never committed"):
        SessionLog.open(other)
    old = tmp_path / "old.sqlite"
    SessionLog.create(old, {}, np.zeros((0, 3))).set_meta("schema_version", 0)
    with pytest.raises(ValueError, match="schema version 0"):
        SessionLog.open(old)


def test_differences_names_every_key():
    logged = {"gp": {"R": 2.0, "z": [1, 2]}, "stop": {"max_touches": 6}, "x": 1}
    given = {"gp": {"R": 2, "z": [1, 3]}, "stop": {"max_touches": 8}, "y": 1}
    diffs = differences(logged, given)
    assert diffs == ["gp.z: log [1, 2], now [1, 3]", "stop.max_touches: log 6, now 8",
                     "x (only in the log)", "y (only in the call)"]
    assert differences(logged, logged) == []


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from gpatlas.explore.session import LogEntry, SessionLog
    log = SessionLog.create(sys.argv[1], {"k": 1}, np.ones((10, 3)))
    rng = np.random.default_rng(0)
    i = 0
    while True:
        obs = {"contacts": rng.normal(size=(200, 3)).tolist(), "status": "contact"}
        log.append(LogEntry(i, {"kind": "poke"}, obs, "solution", None, {"s": i}, 0, 0, 0.1,
                            0.5, 0.1, 1.0, 2.0))
        log.complete(i, i, False, 0.01, {"i": i})
        i += 1
""")


def test_a_killed_writer_never_corrupts_the_log(tmp_path):
    rng = np.random.default_rng(1)
    for trial in range(4):
        path = tmp_path / f"w{trial}.sqlite"
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)])
        try:
            deadline = time.monotonic() + 60
            while _count(path) < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(rng.uniform(0, 0.2))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        with SessionLog.open(path) as log:
            assert log.integrity_check() == "ok"
            entries = log.entries()  # decodable, consecutive
            assert len(entries) >= 3
            assert [e.touch for e in entries] == list(range(len(entries)))
            # only the last touch may lack its completion
            assert all(e.completed for e in entries[:-1])
            assert all(len(e.observation["contacts"]) == 200 for e in entries)


def _count(path) -> int:
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1)
        try:
            return int(con.execute("SELECT COUNT(*) FROM observations").fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error:
        return -1


# ------------------------------------------------------------------ resume in process
@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    path = tmp_path_factory.mktemp("full") / FILENAME
    explorer = new_explorer(log=path)
    result = explorer.run(FreeSpaceSphere())
    explorer.close()
    return path, explorer, result


def test_the_reference_run_exercises_the_schedule_and_free_space(uninterrupted):
    _, explorer, result = uninterrupted
    assert result.touches == 6
    assert result.records[0].variance_target == 0.9
    assert result.records[-1].variance_target < 0.9  # the schedule moved mid-run
    assert explorer.model_.counts_()["free"] > 0


@pytest.mark.parametrize("k", [0, 2, 5])
def test_resume_after_k_touches_equals_the_uninterrupted_run(tmp_path, uninterrupted, k):
    _, full, full_result = uninterrupted
    path = tmp_path / FILENAME
    first = new_explorer(log=path)
    probe = FreeSpaceSphere()
    for _ in range(k):
        first.observe(probe.execute(first.propose()))
    first.propose()  # the touch in flight when the process dies
    first.close()
    resumed = Explorer.resume(path, make_strategy())
    assert len(resumed.records_) == k
    result = resumed.run(probe)
    resumed.close()
    assert [record_view(r) for r in result.records] == \
        [record_view(r) for r in full_result.records]
    assert result.stop_reason == full_result.stop_reason
    np.testing.assert_allclose(resumed.model_.value_and_variance(queries()),
                               full.model_.value_and_variance(queries()), rtol=0, atol=1e-10)
    assert resumed.rng_.bit_generator.state == full.rng_.bit_generator.state


def test_observation_is_committed_before_the_model_update(tmp_path, uninterrupted,
                                                          monkeypatch):
    _, full, full_result = uninterrupted
    path = tmp_path / FILENAME
    first = new_explorer(log=path)
    probe = FreeSpaceSphere()
    for _ in range(2):
        first.observe(probe.execute(first.propose()))
    obs = probe.execute(first.propose())

    def crash(*args, **kwargs):
        raise MemoryError("died during the update")

    monkeypatch.setattr(first.model_, "add_surface", crash)
    with pytest.raises(MemoryError):
        first.observe(obs)
    first.close()
    with SessionLog.open(path) as log:
        entries = log.entries()
    assert len(entries) == 3 and not entries[2].completed  # logged, update not finished
    resumed = Explorer.resume(path, make_strategy())
    with SessionLog.open(path) as log:
        assert log.entries()[2].completed  # the replay completed it
    result = resumed.run(probe)
    assert [r.action for r in result.records] == [r.action for r in full_result.records]
    np.testing.assert_allclose(resumed.model_.value(queries()), full.model_.value(queries()),
                               rtol=0, atol=1e-10)


def test_replaying_a_finished_log_gives_the_same_model(uninterrupted):
    path, full, full_result = uninterrupted
    seen = []
    replayed = Explorer.resume(path, make_strategy(), callback=lambda ex, r: seen.append(
        ex.model_.n_points_))
    assert seen == [r.n_points for r in full_result.records]
    np.testing.assert_array_equal(replayed.model_.value_and_variance(queries()),
                                  full.model_.value_and_variance(queries()))
    assert [json_dumps(r.to_dict()) for r in replayed.records_] == \
        [json_dumps(r.to_dict()) for r in full.records_]  # the times too: they are logged
    assert replayed.propose() is None and replayed.stop_reason_ == full.stop_reason_
    replayed.close()


def test_resume_rebuilds_a_registered_strategy_from_the_log(tmp_path):
    path = tmp_path / FILENAME
    atlas = AtlasParams(limits={"max_charts": 40, "max_iterations": 200},
                        sampling={"sample_variance": "projected"})  # the old class default
    explorer = Explorer(AtlasPoke(atlas), stop=StopCriteria(max_touches=2),
                        rng=0).start(cap_cloud(), log=path)
    explorer.run(FreeSpaceSphere())
    explorer.close()
    back = Explorer.resume(path)
    assert back.strategy.name == "atlas-poke"
    assert back.strategy.atlas_params == atlas
    assert back.params_dict() == explorer.params_dict()
    back.close()


def test_a_log_from_before_a_parameter_was_added_replays_with_its_default(tmp_path,
                                                                           uninterrupted):
    """A parameter added to gpatlas after the log was written (here: the GP's noise in
    metres, removed from the logged parameters) takes its default, which keeps the old
    behaviour; a logged value that differs from the call is still refused."""
    import shutil

    path = tmp_path / FILENAME
    shutil.copy(uninterrupted[0], path)
    con = sqlite3.connect(path)
    (value,) = con.execute("SELECT value FROM meta WHERE key = 'params'").fetchone()
    params = json.loads(value)
    del params["gp"]["noise_camera_m"], params["gp"]["noise_touch_m"]
    con.execute("UPDATE meta SET value = ? WHERE key = 'params'", (json.dumps(params),))
    con.commit()
    con.close()
    replayed = Explorer.resume(path, make_strategy())
    np.testing.assert_array_equal(replayed.model_.value(queries()),
                                  uninterrupted[1].model_.value(queries()))
    replayed.close()
    with pytest.raises(ValueError, match=r"gp\.noise_camera_m: log None, now 0\.001"):
        Explorer.resume(path, make_strategy(),
                        gp_params=GPParams.paper().with_(noise_camera_m=0.001))


def test_a_log_from_before_slide_on_replays_as_it_ran(tmp_path):
    """An atlas parameter added with a behaviour-changing default (``roots.slide_on_m``)
    takes, for a log written before it, the value that reproduces that log (0, a poke),
    not its default; in ``Explorer.resume`` and in ``replay_session`` alike."""
    from gpatlas.eval.session_run import replay_session

    path = tmp_path / FILENAME
    atlas = AtlasParams().with_(**{"roots.slide_on_m": 0.0, "limits.max_charts": 40,
                                   "limits.max_iterations": 200})
    explorer = Explorer(AtlasSlide(atlas), stop=StopCriteria(max_touches=2),
                        rng=0).start(cap_cloud(), log=path)
    explorer.run(FreeSpaceSphere())
    explorer.close()
    con = sqlite3.connect(path)
    (value,) = con.execute("SELECT value FROM meta WHERE key = 'params'").fetchone()
    params = json.loads(value)
    del params["atlas"]["roots"]["slide_on_m"]
    con.execute("UPDATE meta SET value = ? WHERE key = 'params'", (json.dumps(params),))
    con.commit()
    con.close()
    back = Explorer.resume(path)
    assert back.strategy.atlas_params == atlas
    np.testing.assert_array_equal(back.model_.value(queries()), explorer.model_.value(queries()))
    back.close()
    replayed = replay_session(tmp_path).explorer
    assert replayed.strategy.atlas_params.roots.slide_on_m == 0.0
    np.testing.assert_array_equal(replayed.model_.value(queries()),
                                  explorer.model_.value(queries()))


def test_atlas_parameters_added_since_a_log_take_the_values_of_before():
    from gpatlas.explore.loop import with_added_defaults

    logged = {"atlas": AtlasParams().to_dict()}
    del logged["atlas"]["roots"]["slide_on_m"], logged["atlas"]["roots"]["slide_on_min_m"]
    roots = AtlasParams.from_dict(with_added_defaults(logged)["atlas"]).roots
    assert (roots.slide_on_m, roots.slide_on_min_m) == (0.0, 0.01)
    # a log of the slide on from before its minimum distance was a parameter (1 cm then)
    logged = {"atlas": AtlasParams().to_dict()}
    del logged["atlas"]["roots"]["slide_on_min_m"]
    roots = AtlasParams.from_dict(with_added_defaults(logged)["atlas"]).roots
    assert (roots.slide_on_m, roots.slide_on_min_m) == (0.05, 0.01)
    assert with_added_defaults({"atlas": AtlasParams().to_dict()}) == {
        "atlas": AtlasParams().to_dict()}


def test_logs_from_before_the_touches_amplitude_replay_with_the_likelihoods():
    from gpatlas.explore.loop import with_added_defaults

    logged = GPParams().to_dict()
    for name in ("amplitude", "amplitude_min_touches", "amplitude_prior_touches"):
        del logged[name]
    assert GPParams(**with_added_defaults({"gp": logged})["gp"]).amplitude == "likelihood"
    # a log of the touches' amplitude from before its prior: the touches' mean alone
    logged = GPParams(amplitude="touches", amplitude_min_touches=5).to_dict()
    del logged["amplitude_prior_touches"]
    replayed = GPParams(**with_added_defaults({"gp": logged})["gp"])
    assert (replayed.amplitude, replayed.amplitude_min_touches,
            replayed.amplitude_prior_touches) == ("touches", 5, 0)
    assert with_added_defaults({"gp": GPParams().to_dict()}) == {"gp": GPParams().to_dict()}


def test_resume_refuses_different_parameters(tmp_path, uninterrupted):
    path = uninterrupted[0]
    with pytest.raises(ValueError, match=r"stop\.max_touches: log 6, now 9.*"
                                         r"gp\.noise_touch: log 0\.05, now 0\.01|"
                                         r"gp\.noise_touch: log 0\.05, now 0\.01.*"
                                         r"stop\.max_touches: log 6, now 9"):
        Explorer.resume(path, make_strategy(), gp_params=GPParams.paper().with_(noise_touch=0.01),
                        stop=StopCriteria(variance_target=0.05, max_touches=9,
                                          schedule_start=0.3, schedule_step=0.1))
    with pytest.raises(ValueError, match=r"strategy: log 'random', now 'atlas-slide'"):
        Explorer.resume(path, AtlasSlide())
    with pytest.raises(ValueError, match="exists already"):
        new_explorer(log=path)


def test_propose_refuses_before_replay(uninterrupted):
    explorer = Explorer.from_log(uninterrupted[0], make_strategy())
    with pytest.raises(RuntimeError, match="replay"):
        explorer.propose()
    explorer.close()


@pytest.mark.filterwarnings("ignore:contact far outside the initial frame")
def test_naive_start_is_resumed(tmp_path):
    path = tmp_path / FILENAME
    params = ExplorerParams(naive_probe_directions=8, renormalise_radius=0.9)

    def make():
        return Explorer(make_strategy(), stop=StopCriteria(max_touches=5), params=params,
                        rng=9)  # a seed whose run renormalises (touches 4 and 5)

    full = make().start(None, workspace_center=CENTRE, workspace_radius=0.12).run(
        FreeSpaceSphere())
    first = make().start(None, workspace_center=CENTRE, workspace_radius=0.12, log=path)
    for _ in range(2):
        first.observe(FreeSpaceSphere().execute(first.propose()))
    first.close()
    resumed = Explorer.resume(path, make_strategy())
    result = resumed.run(FreeSpaceSphere())
    assert [r.plan_status for r in result.records][:3] == ["naive"] * 3
    assert any(r.renormalised for r in full.records)  # the replay renormalises too
    assert [record_view(r) for r in result.records] == [record_view(r) for r in full.records]


# ------------------------------------------------------------------ a simulated run
def test_simulated_run_with_probe_noise_resumes_exactly(tmp_path):
    from dataclasses import replace

    from gpatlas.eval.run import RunSpec, run_simulated
    from gpatlas.gp.surface import SurfaceParams
    from gpatlas.presets import get_preset
    from gpatlas.sim.objects import make_object

    p = get_preset("default")
    p = p.with_(stop=replace(p.stop, max_touches=4), history_resolution=0,
                surface=SurfaceParams(resolution=16),
                atlas=p.atlas.with_(**{"limits.max_charts": 80}),
                probe=replace(p.probe, contact_noise_std=1e-3))
    spec = RunSpec("mug", "atlas-poke", p, seed=4)
    mesh = make_object("mug")
    gt = mesh.sample(2000, seed=0)
    full = run_simulated(spec, mesh, tmp_path / "full", ground_truth=gt)

    class Crash(Exception):
        pass

    def crash_after_two(record, entry):
        if record.index == 1:
            raise Crash

    with pytest.raises(Crash):
        run_simulated(spec, mesh, tmp_path / "cut", progress=crash_after_two, ground_truth=gt)
    with pytest.raises(ValueError, match=r"spec\.seed: log 4, now 5"):
        run_simulated(RunSpec("mug", "atlas-poke", p, seed=5), mesh, tmp_path / "cut",
                      resume=True)
    resumed = run_simulated(spec, mesh, tmp_path / "cut", resume=True, ground_truth=gt)
    for key in full.keys() - TIME_KEYS:
        assert full[key] == resumed[key], key
    ta, tb = (json.loads((tmp_path / d / "touches.json").read_text()) for d in ("full", "cut"))
    assert [t["observation"] for t in ta] == [t["observation"] for t in tb]
    # the noise is real: contacts are off the mesh by about 1 mm
    contacts = np.array([c for t in ta for c in t["observation"]["contacts"]])
    _, distance, _ = mesh.nearest.on_surface(contacts)
    assert 5e-4 < distance.max() < 5e-3  # a noiseless contact lies within 1e-6 of it


# ------------------------------------------------------------------ the CLI, killed
CLI = [sys.executable, "-c", "from gpatlas.cli import app; app(prog_name='gpatlas')"]
# a low variance target: the run uses its whole budget of 6 touches
FAST = ["--object", "bowl", "--max-touches", "6", "--strategy", "atlas-poke", "--seed", "2",
        "--history-resolution", "0", "--resolution", "20", "--no-report",
        "--variance-target", "1e-4"]


def _explore(args, timeout=300):
    proc = subprocess.run([*CLI, "explore", *args], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stderr
    return proc


def _kill_after(folder: Path, args, k: int, delay: float) -> int:
    """Start `gpatlas explore`, SIGKILL it ``delay`` s after the log holds k touches."""
    proc = subprocess.Popen([*CLI, "explore", *args, "--out", str(folder)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while _count(folder / FILENAME) < k and proc.poll() is None:
            assert time.monotonic() < deadline, "the run did not reach k touches"
            time.sleep(0.01)
        time.sleep(delay)
        assert proc.poll() is None, "the run finished before it could be killed"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with SessionLog.open(folder / FILENAME) as log:
        assert log.integrity_check() == "ok"
        return len(log)


def assert_same_tree(a, b, where="", rtol=1e-9):
    """Equal JSON trees, floats to ``rtol``: two processes may round differently in the last
    bits (BLAS kernels depend on memory alignment)."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and a.keys() == b.keys(), where
        for key in b.keys() - TIME_KEYS:
            assert_same_tree(a[key], b[key], f"{where}.{key}", rtol)
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same_tree(x, y, f"{where}[{i}]", rtol)
    elif isinstance(b, float):
        assert a == pytest.approx(b, rel=rtol, nan_ok=True), where
    else:
        assert a == b, where


def assert_same_run(a: Path, b: Path):
    for name in ("result.json", "touches.json"):
        assert_same_tree(*(json.loads((d / name).read_text()) for d in (a, b)), where=name)
    ma, mb = (Explorer.resume(d / FILENAME) for d in (a, b))
    np.testing.assert_allclose(ma.model_.value_and_variance(queries()),
                               mb.model_.value_and_variance(queries()), rtol=0, atol=1e-10)
    ma.close()
    mb.close()


@pytest.fixture(scope="module")
def cli_reference(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli") / "full"
    _explore([*FAST, "--out", str(folder)])
    return folder


def test_killed_cli_run_resumes_to_the_same_result(tmp_path, cli_reference):
    rng = np.random.default_rng()
    k = int(rng.integers(1, 5))
    folder = tmp_path / "killed"
    logged = _kill_after(folder, FAST, k, float(rng.uniform(0, 0.3)))
    assert logged >= k and not (folder / "result.json").exists()
    out = _explore(["--resume", str(folder), "--no-report"])
    assert json.loads(out.stdout.splitlines()[-1])["touches"] == 6
    assert_same_run(cli_reference, folder)
    # options that differ from the logged ones are refused, naming them
    bad = subprocess.run([*CLI, "explore", "--resume", str(folder), "--seed", "3"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--seed 3 (log: 2)" in bad.stderr


@pytest.mark.slow
def test_killed_cli_runs_resume_to_the_same_result_several_k(tmp_path):
    args = ["--object", "bowl", "--max-touches", "6", "--seed", "5", "--history-resolution",
            "16", "--resolution", "24", "--no-report", "--variance-target", "1e-4"]
    reference = tmp_path / "full"
    _explore([*args, "--out", str(reference)])
    rng = np.random.default_rng()
    for k in (1, 3, 5):
        folder = tmp_path / f"k{k}"
        _kill_after(folder, args, k, float(rng.uniform(0, 0.5)))
        # killed twice: the resumed run is killed again, then resumed again
        if k == 1:
            proc = subprocess.Popen([*CLI, "explore", "--resume", str(folder)],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            while _count(folder / FILENAME) < 3 and proc.poll() is None:
                time.sleep(0.01)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        _explore(["--resume", str(folder)])
        assert_same_run(reference, folder)
        ha, hb = (json.loads((d / "result.json").read_text())["history"]
                  for d in (reference, folder))
        assert ha == hb and len(ha) == 6
        fa, fb = (np.load(d / "frames.npz") for d in (reference, folder))
        assert sorted(fa.files) == sorted(fb.files)
        for name in fa.files:
            np.testing.assert_array_equal(fa[name], fb[name])
