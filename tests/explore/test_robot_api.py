"""The robot-facing API: action and observation formats, the Probe protocol, docs, example."""

from __future__ import annotations

import re
import runpy
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gpatlas.actions import Observation, Poke, Probe, Slide, action_from_dict
from gpatlas.explore.loop import Explorer, TimeoutProbe
from gpatlas.explore.session import FILENAME, SessionLog
from gpatlas.sim import probe as sim_probe
from gpatlas.sim.probe import RayProbe, SphereProbe

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "robot_loop.py"
DOC = REPO / "docs" / "robot.md"


@pytest.fixture(scope="module")
def ball():
    return trimesh.creation.icosphere(subdivisions=3, radius=0.05)


@pytest.fixture(scope="module")
def example():
    return runpy.run_path(str(EXAMPLE))


def test_simulated_probes_and_robot_drivers_implement_probe(ball, example):
    assert isinstance(RayProbe(ball), Probe)
    assert isinstance(SphereProbe(ball), Probe)
    assert isinstance(TimeoutProbe(RayProbe(ball), 1.0), Probe)
    assert isinstance(example["SimulatedRobot"](ball), Probe)
    assert sim_probe.Probe is Probe  # re-exported where it used to live

    class NoName:
        def execute(self, action):
            return Observation(status="no_contact")

    assert not isinstance(NoName(), Probe)
    assert not isinstance(object(), Probe)


def test_actions_round_trip_exactly_through_json_dicts():
    rng = np.random.default_rng(0)
    poke = Poke(rng.normal(size=3), rng.normal(size=3))
    slide = Slide(rng.normal(size=(5, 3)), rng.normal(size=(5, 3)))
    for action in (poke, slide):
        back = action_from_dict(action.to_dict())
        assert type(back) is type(action) and back.to_dict() == action.to_dict()
    assert np.linalg.norm(poke.direction) == pytest.approx(1.0)
    np.testing.assert_allclose(np.linalg.norm(slide.directions, axis=1), 1.0)
    with pytest.raises(ValueError, match="'poke' or 'slide', got 'push'"):
        action_from_dict({"kind": "push"})
    with pytest.raises(ValueError, match="must match"):
        Slide(np.zeros((3, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="non-zero directions"):
        Poke([0, 0, 0], [0, 0, 0])


def test_observation_format_and_validation():
    rng = np.random.default_rng(1)
    obs = Observation(contacts=rng.normal(size=(4, 3)), free_space=rng.normal(size=(2, 3)),
                      free_space_clearance=[0.02, 0.01], contact_normals=rng.normal(size=(4, 3)),
                      contact_forces=[0.5, 1.0, 2.0, 0.0], message="slide, 4 samples")
    back = Observation.from_dict(obs.to_dict())
    assert back.to_dict() == obs.to_dict() and back.n_contacts == 4
    np.testing.assert_array_equal(back.contact_forces, [0.5, 1.0, 2.0, 0.0])
    # older dicts without forces still load
    old = {k: v for k, v in obs.to_dict().items() if k != "contact_forces"}
    assert Observation.from_dict(old).contact_forces is None
    for status in ("no_contact", "infeasible", "error"):
        failed = Observation.failed(status, "why")
        assert failed.status == status and failed.n_contacts == 0 and failed.message == "why"
    bad = {
        "contact_forces has 1 values for 2 contacts": dict(contacts=np.zeros((2, 3)),
                                                           contact_forces=[1.0]),
        "contact_forces must be finite and >= 0": dict(contacts=np.zeros((1, 3)),
                                                       contact_forces=[-1.0]),
        "with 1 contact": dict(contacts=np.zeros((1, 3)), status="infeasible"),
        "free_space_clearance has 1 values for 2": dict(free_space=np.zeros((2, 3)),
                                                        free_space_clearance=[0.1]),
        "status must be one of": dict(status="touched"),
        "NaN or inf": dict(contacts=[[np.nan, 0, 0]]),
    }
    for message, kwargs in bad.items():
        with pytest.raises(ValueError, match=message):
            Observation(**kwargs)
    with pytest.raises(ValueError, match="'no_contact', 'infeasible' or 'error'"):
        Observation.failed("contact", "no")


def test_the_example_drives_the_simulated_robot_and_resumes(tmp_path, example):
    out = tmp_path / "run"
    result = example["main"](out=out, touches=3, seed=1)
    assert result.touches == 3 and result.contacts > 0
    with SessionLog.open(out / FILENAME) as log:
        entries = log.entries()
        assert len(entries) == 3
        assert all(e.observation["contact_forces"] is not None
                   for e in entries if e.observation["status"] == "contact")
    again = example["main"](out=out, touches=3, seed=1, resume=True)
    assert [r.action for r in again.records] == [r.action for r in result.records]


def test_the_robot_reports_contacts_in_the_action_frame(ball, example):
    robot = example["SimulatedRobot"](ball)
    obs = robot.execute(Poke([0.0, 0.0, 0.06], [0.0, 0.0, -1.0]))
    assert obs.status == "contact"
    np.testing.assert_allclose(np.linalg.norm(obs.contacts, axis=1), 0.05, atol=1e-3)
    # clearance = distance still travelled to the stop: free point + clearance * d = contact
    np.testing.assert_allclose(obs.free_space[:, 2] - obs.free_space_clearance,
                               obs.contacts[0, 2], atol=1e-9)
    below = robot.execute(Poke([0.0, 0.0, -0.06], [0.0, 0.0, 1.0]))
    assert below.status == "infeasible" and "below the table" in below.message


def test_the_docs_path_runs_as_written(tmp_path, monkeypatch):
    import shlex

    from typer.testing import CliRunner

    from gpatlas.cli import app
    from gpatlas.folders.run import read_result, read_surface

    text = DOC.read_text()
    loop, resume = re.findall(r"```python\n(.*?)```", text, flags=re.S)[:2]
    shell = re.findall(r"```bash\n(.*?)```", text, flags=re.S)[0]
    assert "propose()" in loop and "observe(" in loop and 'get_preset("default")' in loop
    monkeypatch.chdir(tmp_path)  # an empty folder: nothing made or given beforehand
    namespace = {"__name__": "__main__"}
    exec(loop, namespace)  # as written
    explorer = namespace["explorer"]
    assert 1 <= len(explorer.records_) <= 5 and explorer.stop_reason_ is not None
    commands = [line.split("#")[0].strip() for line in shell.splitlines()]
    commands = [shlex.split(c) for c in commands if c]
    assert [c[:2] for c in commands] == [["gpatlas", "surface"], ["gpatlas", "report"]]
    for words in commands:
        result = CliRunner().invoke(app, words[1:])
        assert result.exit_code == 0, result.output
    surface = read_surface(tmp_path)  # surface.ply, with its variance
    assert surface is not None and len(surface.faces) and surface.variance.max() > 0
    assert (tmp_path / "run" / "report.html").is_file()
    result = read_result(tmp_path / "run")
    assert result["source"] == "session log" and result["touches"] == len(explorer.records_)
    assert "mean_nn_m" not in result  # no ground truth, no error metric
    exec(resume, {"Explorer": Explorer})  # resumes the log the loop wrote
    with SessionLog.open(tmp_path / "run" / FILENAME) as log:
        assert len(log) == len(explorer.records_)
