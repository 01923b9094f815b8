"""The common test of every parameter set (gpatlas._params): valid defaults, every declared
constraint refused with a message naming the field, JSON round trips, dotted ``with_``."""

from __future__ import annotations

import importlib
import json
import pkgutil
from dataclasses import FrozenInstanceError, dataclass, fields

import pytest

import gpatlas
from gpatlas._params import (
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    Integer,
    Nested,
    Ordered,
    Params,
    Real,
    Rule,
    Text,
    param,
)

for _module in pkgutil.walk_packages(gpatlas.__path__, "gpatlas."):
    importlib.import_module(_module.name)

PARAM_CLASSES = sorted((c for c in Params.registry if c.__module__.startswith("gpatlas.")),
                       key=lambda c: f"{c.__module__}.{c.__qualname__}")
CASES = [(cls, f.name, bad) for cls in PARAM_CLASSES for f in fields(cls)
         for bad in f.metadata["constraint"].invalid_examples()]


def test_parameter_classes_are_found():
    names = {c.__name__ for c in PARAM_CLASSES}
    assert {"CameraParams"} <= names


@pytest.mark.parametrize("cls", PARAM_CLASSES, ids=lambda c: c.__name__)
def test_defaults_are_valid_frozen_and_round_trip_through_json(cls):
    default = cls()
    assert cls.from_dict(json.loads(json.dumps(default.to_dict()))) == default
    name = fields(cls)[0].name
    with pytest.raises(FrozenInstanceError):
        setattr(default, name, getattr(default, name))
    with pytest.raises(ValueError, match=f"{cls.__name__} has no parameter 'no_such_name'"):
        cls.from_dict({"no_such_name": 1})
    with pytest.raises(ValueError, match="no_such_name"):
        default.with_(no_such_name=1)


@pytest.mark.parametrize(("cls", "name", "bad"), CASES,
                         ids=[f"{c.__name__}.{n}={b!r}" for c, n, b in CASES])
def test_every_constraint_refuses_with_a_message_naming_the_field(cls, name, bad):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{name}\b") as info:
        cls(**{name: bad})
    assert repr(bad)[:20] in str(info.value) or isinstance(bad, dict)


# --------------------------------------------------------------------------- the mechanism
@dataclass(frozen=True)
class _Inner(Params):
    tol: float = param(1e-4, Real(low=0, closed="neither"))
    steps: int = param(3, Integer(low=1))


@dataclass(frozen=True)
class _Outer(Params):
    low: float = param(0.1, Real(low=0))
    high: float = param(0.3, Real(low=0))
    inner: _Inner = param(constraint=Nested(_Inner))
    _relations = (Ordered("low", "high"),
                  Rule(lambda p: p.inner.steps <= 10 or p.high > 1, "steps {inner.steps}"))


def test_coercion_relations_nested_and_dotted_names():
    p = _Outer(low=1, high=1.5, inner={"steps": 4.0})
    assert type(p.low) is float and type(p.inner.steps) is int and p.inner.steps == 4
    with pytest.raises(ValueError, match=r"_Outer needs low <= high, got low = 0.5 and high"):
        _Outer(low=0.5)
    with pytest.raises(ValueError, match=r"^_Outer: steps 11$"):
        _Outer(inner={"steps": 11})
    with pytest.raises(ValueError, match=r"_Inner.tol must be > 0, got 0"):
        _Outer(inner={"tol": 0})
    q = p.with_(**{"inner.tol": 1e-3, "high": 2.0})
    assert q.inner == _Inner(tol=1e-3, steps=4) and q.high == 2.0 and p.inner.tol == 1e-4
    with pytest.raises(ValueError, match=r"_Inner has no parameter 'nope'"):
        p.with_(**{"inner.nope": 1})
    with pytest.raises(ValueError, match="low is not a parameter group"):
        p.with_(**{"low.x": 1})
    assert _Outer.from_dict(json.loads(json.dumps(q.to_dict()))) == q


def test_text_constraint():
    assert Text().check("any thing", "x") == "any thing"
    name = Text(pattern=r"[a-z]+")
    assert name.check("paper", "Preset.name") == "paper"
    for bad in ("", "a b", "a/b", 3, None):
        with pytest.raises(ValueError, match=r"Preset.name must be a string matching"):
            name.check(bad, "Preset.name")
    assert all(not name.accepts(v)[0] for v in name.invalid_examples())


@dataclass(frozen=True)
class _Plain:  # a group that is a plain dataclass (not declared with param())
    count: int = 2
    names: tuple = ("a",)


@dataclass(frozen=True)
class _Holder(Params):
    plain: _Plain = param(constraint=Nested(_Plain))
    inner: _Inner = param(constraint=Nested(_Inner))


def test_a_plain_dataclass_group_round_trips_and_refuses_unknown_keys():
    h = _Holder(plain=_Plain(count=5), inner={"steps": 2})
    assert h.to_dict() == {"plain": {"count": 5, "names": ["a"]},
                           "inner": {"tol": 1e-4, "steps": 2}}
    back = _Holder.from_dict(json.loads(json.dumps(h.to_dict())))
    assert back.plain.count == 5 and back.inner == h.inner
    with pytest.raises(ValueError, match=r"_Plain has no parameter 'colour'"):
        _Holder(plain={"colour": 1})
    with pytest.raises(ValueError, match=r"_Holder.plain must be a _Plain, got 3"):
        _Holder(plain=3)


def test_the_shared_constraints():
    assert POSITIVE.check(1e-300, "x") == 1e-300 and NON_NEGATIVE.check(0, "x") == 0.0
    assert FRACTION.check(0, "x") == 0.0 and FRACTION.check(1, "x") == 1.0
    with pytest.raises(ValueError, match=r"^x must be > 0, got 0$"):
        POSITIVE.check(0, "x")
    with pytest.raises(ValueError, match=r"^x must be >= 0, got -1e-09$"):
        NON_NEGATIVE.check(-1e-9, "x")
    with pytest.raises(ValueError, match=r"^x must be in \[0, 1\], got 1.5$"):
        FRACTION.check(1.5, "x")


def test_a_field_without_a_constraint_is_a_programming_error():
    @dataclass(frozen=True)
    class Undeclared(Params):
        x: int = 1

    Params.registry.remove(Undeclared)
    with pytest.raises(TypeError, match=r"Undeclared.x has no declared constraint"):
        Undeclared()
