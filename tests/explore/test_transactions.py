"""observe() is a transaction: a bad reading changes neither the model nor the log's accepted
touches, the session goes on, and a resume never replays it (issue #13, section 3)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from test_session import FreeSpaceSphere, cap_cloud, make_strategy, new_explorer, queries

from gpatlas.actions import Observation
from gpatlas.explore.loop import Explorer, ExplorerParams, RefusedObservation
from gpatlas.explore.session import (
    FILENAME,
    SessionInUseError,
    SessionLog,
    lock_session,
    remove_session,
)
from gpatlas.gp.shape import GPParams


def _far(obs: Observation, offset=1e6) -> Observation:
    """The same reading with its contacts shifted by ``offset`` metres (a wrong frame)."""
    return Observation(contacts=obs.contacts + offset, free_space=obs.free_space,
                       free_space_clearance=obs.free_space_clearance)


def _model_view(explorer):
    return explorer.model_.value_and_variance(queries())


def test_a_contact_beyond_the_reach_is_refused_and_the_session_goes_on(tmp_path):
    path = tmp_path / FILENAME
    explorer = new_explorer(log=path)
    reference = new_explorer()
    probe = FreeSpaceSphere()
    action = explorer.propose()
    assert reference.propose().to_dict() == action.to_dict()
    good = probe.execute(action)
    before = _model_view(explorer)
    with pytest.raises(RefusedObservation, match=r"touch 0 refused: contact .* lies 1\.73e\+06 m "
                       r"from the model's frame origin .* beyond ExplorerParams\.max_reach"):
        explorer.observe(_far(good))
    np.testing.assert_array_equal(_model_view(explorer)[0], before[0])
    assert explorer.records_ == []
    assert explorer.propose().to_dict() == action.to_dict()  # still pending
    # the good reading of the same action is accepted and gives the unrefused explorer's model
    explorer.observe(good)
    reference.observe(good)
    for _ in range(2):
        obs = probe.execute(explorer.propose())
        explorer.observe(obs)
        reference.observe(probe.execute(reference.propose()))
    np.testing.assert_allclose(_model_view(explorer), _model_view(reference), atol=1e-12)
    explorer.close()
    with SessionLog.open(path) as log:
        assert len(log) == 3
        (refused,) = log.refused()
    assert refused["touch"] == 0 and "max_reach" in refused["reason"]
    assert refused["observation"]["contacts"] == _far(good).to_dict()["contacts"]
    resumed = Explorer.resume(path, make_strategy())
    assert len(resumed.records_) == 3
    np.testing.assert_allclose(_model_view(resumed), _model_view(reference), atol=1e-12)
    resumed.close()


def test_the_reach_is_a_stated_parameter():
    explorer = new_explorer()
    obs = FreeSpaceSphere().execute(explorer.propose())
    scale = explorer.model_.frame_.scale
    # 1 m is far beyond 5 frame units of a 5 cm cap; a generous reach accepts it
    assert explorer.refusal(_far(obs, 1.0)) is not None
    wide = Explorer(make_strategy(), GPParams.paper(), params=ExplorerParams(max_reach=1e3),
                    rng=3).start(cap_cloud())
    assert wide.refusal(_far(obs, 1.0)) is None
    assert 5 * scale < 1.0 < 1e3 * scale
    with pytest.raises(ValueError, match="renormalise_radius"):
        ExplorerParams(max_reach=1.0)  # must exceed the renormalisation radius


def test_a_failed_model_update_is_rolled_back_and_withdrawn(tmp_path, monkeypatch):
    path = tmp_path / FILENAME
    explorer = new_explorer(log=path)
    probe = FreeSpaceSphere()
    explorer.observe(probe.execute(explorer.propose()))
    before = _model_view(explorer)
    n_before = explorer.model_.n_points_
    obs = probe.execute(explorer.propose())
    real_add = type(explorer.model_).add_surface

    def half_update(model, points, source="touch"):
        real_add(model, points, source)  # the points are in ...
        if np.array_equal(points, obs.contacts):  # ... then this touch's update fails
            raise ValueError("shapes (259,) and (258,) not aligned")

    monkeypatch.setattr(type(explorer.model_), "add_surface", half_update)
    with pytest.raises(RefusedObservation, match=r"touch 1 refused: the model update failed "
                       r"\(ValueError: shapes \(259,\)"):
        explorer.observe(obs)
    monkeypatch.undo()
    assert explorer.model_.n_points_ == n_before
    np.testing.assert_allclose(_model_view(explorer), before, atol=1e-12)
    with SessionLog.open(path) as log:
        assert len(log) == 1 and len(log.refused()) == 1
    record = explorer.observe(obs)  # the same reading, now that the update works
    assert record.index == 1 and explorer.model_.n_points_ > n_before
    explorer.close()


def test_run_records_a_refused_reading_as_an_error_and_goes_on(tmp_path):
    class Glitchy(FreeSpaceSphere):
        calls = 0

        def execute(self, action):
            self.calls += 1
            obs = super().execute(action)
            return _far(obs) if self.calls == 2 and obs.n_contacts else obs

    explorer = new_explorer(log=tmp_path / FILENAME)
    result = explorer.run(Glitchy())
    explorer.close()
    statuses = [r.observation.status for r in result.records]
    assert statuses[1] == "error" and "refused" in result.records[1].observation.message
    assert result.touches == 6


def test_a_touch_beyond_the_point_cap_is_refused_and_a_full_model_stops(tmp_path):
    cloud = cap_cloud()
    n_fit = Explorer(make_strategy(), GPParams.paper(), rng=3).start(cloud).model_.n_points_
    params = GPParams.paper().with_(max_points=n_fit + 2)
    explorer = Explorer(make_strategy(), params,
                        params=ExplorerParams(use_free_space=False, inside_depth_m=0.0),
                        rng=3).start(cloud, log=tmp_path / FILENAME)
    action = explorer.propose()
    obs = FreeSpaceSphere().execute(action)
    three = Observation(contacts=obs.contacts + np.array([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0]]))
    with pytest.raises(RefusedObservation, match=r"add 3 training points, the model has room "
                       r"for 2 under GPParams\.max_points"):
        explorer.observe(three)
    explorer.observe(obs)
    explorer.observe(FreeSpaceSphere().execute(explorer.propose()))
    assert explorer.model_.n_points_ == n_fit + 2
    assert explorer.propose() is None and explorer.stop_reason_ == "max_points"
    explorer.close()


def test_a_killed_update_that_fails_on_replay_is_withdrawn(tmp_path, monkeypatch):
    path = tmp_path / FILENAME
    explorer = new_explorer(log=path)
    probe = FreeSpaceSphere()
    explorer.observe(probe.execute(explorer.propose()))
    obs = probe.execute(explorer.propose())

    def die(*args, **kwargs):
        raise MemoryError("killed")

    monkeypatch.setattr(explorer.model_, "add_surface", die)
    with pytest.raises(MemoryError):
        explorer.observe(obs)  # logged, never completed: a resume replays it
    explorer.close()
    model_class = type(explorer.model_)
    real_add = model_class.add_surface

    def fails_on_touch_1(model, points, source="touch"):
        if np.array_equal(points, obs.contacts):
            raise ValueError("bad reading")
        return real_add(model, points, source)

    monkeypatch.setattr(model_class, "add_surface", fails_on_touch_1)
    with pytest.warns(UserWarning, match="touch 1 refused: the model update failed"):
        resumed = Explorer.resume(path, make_strategy())
    assert len(resumed.records_) == 1
    with SessionLog.open(path) as log:
        assert len(log) == 1 and log.refused()[0]["touch"] == 1
    resumed.close()
    monkeypatch.undo()
    again = Explorer.resume(path, make_strategy())  # the refused touch is never replayed
    assert len(again.records_) == 1
    again.observe(probe.execute(again.propose()))
    again.close()


# ------------------------------------------------------------------ locking
HOLDER = textwrap.dedent("""
    import sys, time
    from gpatlas.explore.session import lock_session
    lock = lock_session(sys.argv[1])
    print("locked", flush=True)
    time.sleep(60)
""")


def test_a_log_in_use_by_another_process_is_refused(tmp_path):
    path = tmp_path / FILENAME
    new_explorer(log=path).close()
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(SessionInUseError, match=rf"in use by process {proc.pid} "):
            Explorer.resume(path, make_strategy())
        with pytest.raises(SessionInUseError, match=f"process {proc.pid}"):
            remove_session(path)
        assert path.exists()
        with SessionLog.open(path) as log:  # readers need no lock
            assert len(log) == 0
    finally:
        proc.kill()
        proc.wait()
    # the operating system released the killed holder's lock: no stale lock
    Explorer.resume(path, make_strategy()).close()
    remove_session(path)
    assert not path.exists() and not os.path.exists(f"{path}.owner")


def test_the_lock_is_reentrant_within_a_process(tmp_path):
    path = tmp_path / FILENAME
    outer = lock_session(path)
    explorer = new_explorer(log=path)  # takes the same lock again
    explorer.close()
    assert outer.is_locked
    outer.release()
    assert not outer.is_locked and not os.path.exists(f"{path}.owner")
