"""Contact and camera normals in the exploration loop (issue #15, part 2)."""

from __future__ import annotations

import numpy as np
from analytic_sphere import SpherePoke, sphere_cap

from gpatlas.actions import Observation, Poke
from gpatlas.explore.loop import Explorer, ExplorerParams, StopCriteria
from gpatlas.explore.strategies import RandomPoke
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.shape import SOURCES, GPParams

RADIUS = 0.05
CENTRE = np.array([0.02, 0.01, 0.3])
EYE = CENTRE + np.array([0.0, 0.0, 0.5])
NORMAL = SOURCES.index("normal")


def cap_cloud():
    return sphere_cap(500, 0.2, CENTRE, RADIUS)


def explorer(use_normals: bool, camera_normals: int = 0, log=None, viewpoint=None):
    ex = Explorer(RandomPoke(), GPParams(camera_normals=camera_normals),
                  StopCriteria(max_touches=4, variance_target=1e-9, tolerance_m=None),
                  ExplorerParams(use_normals=use_normals, normals_per_touch=1), rng=5)
    return ex.start(cap_cloud(), log=log, viewpoint=viewpoint)


def test_contact_normals_become_observations_only_when_asked():
    with_normals = explorer(True)
    with_normals.run(SpherePoke(CENTRE, RADIUS, normals=True))
    contacts = sum(r.observation.n_contacts for r in with_normals.records_)
    assert contacts >= 2
    assert with_normals.model_.counts_()["normal"] == 3 * contacts
    without = explorer(False)
    without.run(SpherePoke(CENTRE, RADIUS, normals=True))
    assert without.model_.counts_()["normal"] == 0
    q = CENTRE + RADIUS * fibonacci_sphere(30)
    assert not np.allclose(with_normals.model_.value(q), without.model_.value(q))


def test_camera_normals_from_the_viewpoint_are_logged_and_replayed(tmp_path):
    ex = explorer(True, camera_normals=20, log=tmp_path / "s.sqlite", viewpoint=EYE)
    assert ex.model_.counts_()["normal"] == 3 * 20
    rows = ex.model_.sources_ == NORMAL
    # the camera's normals face it: on the upper cap they point up, like ∇f's targets here
    assert np.all(ex.model_.gp_.y_[rows].reshape(-1, 3)[:, 2] > 0)
    ex.run(SpherePoke(CENTRE, RADIUS, normals=True))
    q = CENTRE + RADIUS * fibonacci_sphere(30) * 1.1
    expected = ex.model_.value_and_variance(q)
    ex.close()
    resumed = Explorer.resume(tmp_path / "s.sqlite")
    assert resumed.session_.meta()["start"]["viewpoint"] == EYE.tolist()
    np.testing.assert_allclose(resumed.model_.value_and_variance(q), expected, rtol=1e-9,
                               atol=1e-12)
    resumed.close()


def test_a_touch_that_could_overflow_the_model_counts_its_normal_rows():
    ex = explorer(True)
    obs = Observation(contacts=CENTRE + RADIUS * np.eye(3),
                      contact_normals=np.eye(3))
    # 3 contacts, an inside point behind each, and normals_per_touch = 1: three rows
    assert ex._points_added_at_most(obs) == 3 + 3 + 3
    assert explorer(False)._points_added_at_most(obs) == 3 + 3
    assert isinstance(ex.propose(), Poke)
