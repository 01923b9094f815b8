"""Tests for gpatlas._files: atomic writes and the one JSON conversion."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gpatlas._files import (
    atomic_file,
    json_dumps,
    jsonable,
    read_json,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "result.json"
    write_json_atomic(path, {"touches": 3})
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="disk on fire"), atomic_file(path) as fh:
        fh.write(b'{"touches": ')  # half a file
        raise RuntimeError("disk on fire")
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_unserialisable_json_leaves_the_old_file(tmp_path):
    path = tmp_path / "plan.json"
    write_text_atomic(path, "old")
    with pytest.raises(TypeError):
        write_json_atomic(path, {"what": object()})
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"]


def test_writes_replace_the_target(tmp_path):
    path = tmp_path / "a.bin"
    write_bytes_atomic(path, b"\x00\x01")
    write_bytes_atomic(path, b"\x02")
    assert path.read_bytes() == b"\x02"
    write_text_atomic(path, "µm")
    assert path.read_bytes() == "µm".encode()


def test_jsonable_converts_numpy_tuples_and_non_finite_floats():
    value = {"a": np.float32(0.5), "b": (np.int64(2), np.bool_(True)), 3: np.arange(2),
             "nan": float("nan"), "inf": np.float64(np.inf), "s": "x", "none": None}
    assert jsonable(value) == {"a": 0.5, "b": [2, True], "3": [0, 1], "nan": None,
                               "inf": None, "s": "x", "none": None}
    out = jsonable(value)
    assert type(out["a"]) is float and type(out["b"][0]) is int and type(out["b"][1]) is bool


def test_json_dumps_is_strict_and_round_trips_float64():
    x = [0.1 + 0.2, math.pi, 1e-300, -0.0]
    assert json.loads(json_dumps(x)) == x
    assert json_dumps({"a": [1, 2]}) == '{"a":[1,2]}'  # compact by default
    assert json_dumps({"a": 1}, indent=2) == '{\n  "a": 1\n}'
    assert json_dumps(float("nan")) == "null"


def test_read_json_names_the_bad_file(tmp_path):
    path = tmp_path / "touches.json"
    path.write_text("[1, 2")
    with pytest.raises(ValueError, match=r"touches\.json: cannot read JSON"):
        read_json(path)
    with pytest.raises(ValueError, match=r"missing\.json: cannot read JSON"):
        read_json(tmp_path / "missing.json")
    write_json_atomic(path, [1, 2])
    assert read_json(path) == [1, 2]
