"""The run folder's JSON files against the JSON Schemas of docs/formats.md (docs/schemas)."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gpatlas.cli import app

jsonschema = pytest.importorskip("jsonschema")
referencing = pytest.importorskip("referencing")

SCHEMAS = Path(__file__).resolve().parents[1] / "docs" / "schemas"


@pytest.fixture(scope="module")
def validators():
    schemas = {p.name: json.loads(p.read_text()) for p in SCHEMAS.glob("*.schema.json")}
    registry = referencing.Registry().with_resources(
        (s["$id"], referencing.Resource.from_contents(s)) for s in schemas.values())
    out = {}
    for name in ("result", "plan", "touches"):
        schema = schemas[f"{name}.schema.json"]
        jsonschema.Draft202012Validator.check_schema(schema)
        out[name] = jsonschema.Draft202012Validator(schema, registry=registry)
    return out


@pytest.fixture(scope="module")
def simulated_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("formats") / "run"
    result = CliRunner().invoke(app, ["explore", "--object", "mug", "--max-touches", "2",
                                      "--history-resolution", "0", "--resolution", "16",
                                      "--no-report", "--out", str(folder)])
    assert result.exit_code == 0, result.output
    return folder


def _load(folder, name):
    return json.loads((folder / f"{name}.json").read_text())


def test_a_simulated_run_folder_is_valid(validators, simulated_run):
    for name in ("result", "plan", "touches"):
        validators[name].validate(_load(simulated_run, name))


def test_a_session_only_folder_and_plan_out_are_valid(validators, simulated_run, tmp_path):
    folder = tmp_path / "robot"
    folder.mkdir()
    shutil.copy(simulated_run / "session.sqlite", folder / "session.sqlite")
    assert CliRunner().invoke(app, ["report", str(folder)]).exit_code == 0
    result = _load(folder, "result")
    assert result["source"] == "session log"
    validators["result"].validate(result)
    validators["touches"].validate(_load(folder, "touches"))
    out = CliRunner().invoke(app, ["plan", "--cloud", str(simulated_run / "initial_cloud.ply"),
                                   "--out", str(tmp_path / "plan.json")])
    assert out.exit_code == 0, out.output
    validators["plan"].validate(json.loads((tmp_path / "plan.json").read_text()))


def test_the_schemas_refuse_what_is_wrong(validators, simulated_run):
    result = _load(simulated_run, "result")
    for key, value in (("touches", "two"), ("converged", "yes"), ("max_variance", "high")):
        bad = {**result, key: value}
        assert not validators["result"].is_valid(bad), key
    assert not validators["result"].is_valid({k: v for k, v in result.items()
                                              if k != "stop_reason"})
    touches = _load(simulated_run, "touches")
    assert [t["touch"] for t in touches] == [t["index"] + 1 for t in touches] == [1, 2]
    assert not validators["touches"].is_valid([{k: v for k, v in touches[0].items()
                                                if k != "touch"}])
    bad = copy.deepcopy(touches)
    bad[0]["observation"]["status"] = "touched"
    assert not validators["touches"].is_valid(bad)
    bad = copy.deepcopy(touches)
    # each kind needs its own fields: a poke its target and direction, a slide its path
    bad[0]["action"]["kind"] = {"poke": "slide", "slide": "poke"}[touches[0]["action"]["kind"]]
    assert not validators["touches"].is_valid(bad)
    plan = _load(simulated_run, "plan")
    assert not validators["plan"].is_valid({**plan, "status": "done"})
