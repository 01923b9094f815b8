"""Declared parameter sets: each field's constraint is written once, beside the field, and one
function checks them all (as scikit-learn's ``_parameter_constraints`` and
``_validate_params``).

A parameter set is a frozen dataclass deriving from :class:`Params`, whose fields are made by
:func:`param`::

    @dataclass(frozen=True)
    class CameraParams(Params):
        width: int = param(96, Integer(low=1))
        fov_deg: float = param(30.0, Real(0, 180, closed="neither"))
        _relations = (Ordered("min_points", "max_points"),)

Construction validates (and coerces: ints to ``int``, reals to ``float``, sequences to tuples);
a refused value raises ``ValueError("CameraParams.width must be an integer >= 1, got 0")``.
Nested groups are fields holding another :class:`Params`; ``with_`` takes dotted names
(``params.with_(**{"projection.tol": 1e-5})``), ``to_dict``/``from_dict`` round-trip through
JSON.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, is_dataclass, replace
from functools import partial
from itertools import pairwise
from typing import Any, ClassVar

__all__ = ["FRACTION", "NON_NEGATIVE", "POSITIVE", "Boolean", "Constraint", "Integer", "Nested",
           "Options", "Ordered", "Params", "Real", "Rule", "Sequence", "Text", "maybe", "param",
           "validate_params"]


# --------------------------------------------------------------------------- constraints
class Constraint:
    """One field's rule: :meth:`check` returns the (coerced) value or raises ``ValueError``."""

    def describe(self) -> str:  # pragma: no cover - every constraint overrides it
        raise NotImplementedError

    def accepts(self, value) -> tuple[bool, Any]:  # pragma: no cover - overridden
        raise NotImplementedError

    def check(self, value, name: str):
        ok, coerced = self.accepts(value)
        if not ok:
            raise ValueError(f"{name} must be {self.describe()}, got {value!r}")
        return coerced

    def invalid_examples(self) -> list:
        """Values this constraint refuses (for the common parameter test)."""
        return []


def _is_number(value) -> bool:
    return (isinstance(value, int | float) and not isinstance(value, bool)) or (
        hasattr(value, "dtype") and getattr(value, "shape", None) == ()
        and value.dtype.kind in "iuf")


@dataclass(frozen=True)
class Real(Constraint):
    """A finite real number in an interval; ``None`` bounds are open-ended.

    ``closed``: which ends belong to the interval: ``"both"``, ``"left"``, ``"right"`` or
    ``"neither"``.
    """

    low: float | None = None
    high: float | None = None
    closed: str = "both"

    def _inside(self, v: float) -> bool:
        lo_ok = self.low is None or (v >= self.low if self.closed in ("both", "left")
                                     else v > self.low)
        hi_ok = self.high is None or (v <= self.high if self.closed in ("both", "right")
                                      else v < self.high)
        return lo_ok and hi_ok

    def accepts(self, value):
        if not _is_number(value) or not math.isfinite(float(value)):
            return False, None
        v = float(value)
        return self._inside(v), v

    def describe(self) -> str:
        left = "[" if self.closed in ("both", "left") else "("
        right = "]" if self.closed in ("both", "right") else ")"
        if self.low is None and self.high is None:
            return "a finite number"
        if self.high is None:
            return f"{'>=' if left == '[' else '>'} {self.low:g}"
        if self.low is None:
            return f"{'<=' if right == ']' else '<'} {self.high:g}"
        return f"in {left}{self.low:g}, {self.high:g}{right}"

    def invalid_examples(self) -> list:
        bad = [float("nan"), float("inf"), "1", None, True]
        if self.low is not None:
            bad.append(self.low if self.closed in ("right", "neither") else self.low - 1.0)
        if self.high is not None:
            bad.append(self.high if self.closed in ("left", "neither") else self.high + 1.0)
        return bad


#: The constraints most fields share, declared once: > 0, >= 0 and [0, 1].
POSITIVE = Real(low=0, closed="neither")
NON_NEGATIVE = Real(low=0)
FRACTION = Real(0, 1)


@dataclass(frozen=True)
class Integer(Constraint):
    """A whole number (bools, strings, NaN and inf refused) in ``[low, high]``."""

    low: int | None = None
    high: int | None = None

    def accepts(self, value):
        try:
            whole = not isinstance(value, bool) and _is_number(value) and int(value) == value
        except (OverflowError, ValueError):  # inf, nan
            whole = False
        if not whole:
            return False, None
        v = int(value)
        return (self.low is None or v >= self.low) and (self.high is None or v <= self.high), v

    def describe(self) -> str:
        if self.high is None:
            return "an integer" + ("" if self.low is None else f" >= {self.low}")
        if self.low is None:
            return f"an integer <= {self.high}"
        return f"an integer in [{self.low}, {self.high}]"

    def invalid_examples(self) -> list:
        bad = [1.5, float("nan"), "3", None, True]
        if self.low is not None:
            bad.append(self.low - 1)
        if self.high is not None:
            bad.append(self.high + 1)
        return bad


@dataclass(frozen=True)
class Options(Constraint):
    """One of a fixed set of values."""

    values: tuple

    def __init__(self, *values):
        object.__setattr__(self, "values", tuple(values))

    def accepts(self, value):
        try:
            return value in self.values, value
        except TypeError:  # unhashable or incomparable
            return False, None

    def describe(self) -> str:
        return f"one of {', '.join(repr(v) for v in self.values)}"

    def invalid_examples(self) -> list:
        return ["no-such-option", None]


@dataclass(frozen=True)
class Boolean(Constraint):
    """``True`` or ``False`` (numpy bools accepted)."""

    def accepts(self, value):
        if isinstance(value, bool) or type(value).__name__ == "bool_":
            return True, bool(value)
        return False, None

    def describe(self) -> str:
        return "True or False"

    def invalid_examples(self) -> list:
        return [1, "yes", None]


@dataclass(frozen=True)
class Text(Constraint):
    """A string; with ``pattern``, one that the regular expression matches in full."""

    pattern: str | None = None

    def accepts(self, value):
        ok = isinstance(value, str) and (self.pattern is None
                                         or re.fullmatch(self.pattern, value) is not None)
        return ok, value

    def describe(self) -> str:
        return "a string" + ("" if self.pattern is None else f" matching {self.pattern!r}")

    def invalid_examples(self) -> list:
        return [None, 3, ["x"]] + [v for v in ("", "a b/c") if not self.accepts(v)[0]]


@dataclass(frozen=True)
class maybe(Constraint):
    """``None`` or a value accepted by ``inner``."""

    inner: Constraint

    def accepts(self, value):
        return (True, None) if value is None else self.inner.accepts(value)

    def describe(self) -> str:
        return f"None or {self.inner.describe()}"

    def invalid_examples(self) -> list:
        return [v for v in self.inner.invalid_examples() if v is not None]


@dataclass(frozen=True)
class Sequence(Constraint):
    """A sequence (stored as a tuple) whose every item ``item`` accepts; ``length`` fixed or
    ``min_length`` at least."""

    item: Constraint
    length: int | None = None
    min_length: int = 0

    def accepts(self, value):
        if isinstance(value, str | bytes | dict) or not hasattr(value, "__iter__"):
            return False, None
        items = []
        for v in value:
            ok, c = self.item.accepts(v)
            if not ok:
                return False, None
            items.append(c)
        n_ok = len(items) == self.length if self.length is not None \
            else len(items) >= self.min_length
        return n_ok, tuple(items)

    def describe(self) -> str:
        n = f"{self.length} " if self.length is not None else (
            f"at least {self.min_length} " if self.min_length else "")
        return f"a sequence of {n}values each {self.item.describe()}"

    def invalid_examples(self) -> list:
        bad = ["abc", None] + [[v] * max(self.length or 1, self.min_length, 1)
                                for v in self.item.invalid_examples()[:2]]
        if self.length is not None:
            bad.append([])
        return bad


@dataclass(frozen=True)
class Nested(Constraint):
    """A parameter group: an instance of ``cls`` (a mapping is turned into one).

    ``cls`` is normally a :class:`Params`; a plain frozen dataclass is accepted too (built
    from a mapping by its constructor, written by its ``to_dict`` or field by field), so that
    a group of groups can hold a parameter set that is not declared yet.
    """

    cls: type

    def accepts(self, value):
        if isinstance(value, self.cls):
            return True, value
        if isinstance(value, dict):
            build = getattr(self.cls, "from_dict", None) or partial(_from_mapping, self.cls)
            return True, build(value)  # its own errors name its fields
        return False, None

    def describe(self) -> str:
        return f"a {self.cls.__name__}"

    def invalid_examples(self) -> list:
        return [3, "x", None]


def _from_mapping(cls: type, data):
    """``cls(**data)`` for a dataclass ``cls``: unknown keys are refused, missing ones take
    defaults."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__} needs a mapping, got {data!r}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no parameter {unknown[0]!r}; "
                         f"valid: {', '.join(sorted(names))}")
    return cls(**data)


def param(default=MISSING, constraint: Constraint | None = None, *,
          default_factory=MISSING):
    """A dataclass field with its constraint (``constraint`` is required)."""
    if constraint is None:
        raise TypeError("param() needs a constraint")
    if default is MISSING and default_factory is MISSING and isinstance(constraint, Nested):
        default_factory = constraint.cls
    return field(default=default, default_factory=default_factory,
                 metadata={"constraint": constraint})


# --------------------------------------------------------------------------- relations
@dataclass(frozen=True)
class Ordered:
    """The named fields are non-decreasing (``None`` values are skipped)."""

    names: tuple[str, ...]
    strict: bool = False

    def __init__(self, *names: str, strict: bool = False):
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "strict", strict)

    def problem(self, obj) -> str | None:
        values = [(n, getattr(obj, n)) for n in self.names if getattr(obj, n) is not None]
        for (a, va), (b, vb) in pairwise(values):
            if va > vb or (self.strict and va == vb):
                op = "<" if self.strict else "<="
                return (f"{type(obj).__name__} needs {f' {op} '.join(self.names)}, got "
                        f"{a} = {va!r} and {b} = {vb!r}")
        return None


@dataclass(frozen=True)
class Rule:
    """Any other relation between fields: ``holds(obj)`` must be true, else ``message``
    (formatted with the fields: ``"{max_iterations} must be >= {max_charts}"``)."""

    holds: Callable[[Any], bool]
    message: str

    def problem(self, obj) -> str | None:
        if self.holds(obj):
            return None
        values = {f.name: getattr(obj, f.name) for f in fields(obj)}
        return f"{type(obj).__name__}: {self.message.format(**values)}"


# --------------------------------------------------------------------------- the base
def validate_params(obj) -> None:
    """Check (and coerce) every field of a :class:`Params` against its declared constraint,
    then its relations; raise ``ValueError`` naming ``Class.field`` and the bad value."""
    cls = type(obj)
    for f in fields(obj):
        constraint = f.metadata.get("constraint")
        if constraint is None:
            raise TypeError(f"{cls.__name__}.{f.name} has no declared constraint (use param())")
        value = constraint.check(getattr(obj, f.name), f"{cls.__name__}.{f.name}")
        object.__setattr__(obj, f.name, value)
    for relation in cls._relations:
        message = relation.problem(obj)
        if message:
            raise ValueError(message)


class Params:
    """Base of every parameter set (frozen dataclasses with :func:`param` fields)."""

    #: Relations between fields (:class:`Ordered`, :class:`Rule`), checked after the fields.
    _relations: ClassVar[tuple] = ()
    #: Every parameter class, for the common test.
    registry: ClassVar[list[type]] = []

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        Params.registry.append(cls)

    def __post_init__(self):
        validate_params(self)

    def with_(self, **changes) -> Params:
        """A copy with ``changes``; dotted names reach into nested groups
        (``with_(**{"projection.tol": 1e-5})``)."""
        direct, nested = {}, {}
        for name, value in changes.items():
            head, _, rest = name.partition(".")
            if rest:
                nested.setdefault(head, {})[rest] = value
            else:
                direct[name] = value
        names = {f.name for f in fields(self)}
        unknown = sorted((set(direct) | set(nested)) - names)
        if unknown:
            raise ValueError(f"{type(self).__name__} has no parameter {unknown[0]!r}; "
                             f"valid: {', '.join(sorted(names))}")
        for head, sub in nested.items():
            group = direct.get(head, getattr(self, head))
            if not isinstance(group, Params):
                raise ValueError(f"{type(self).__name__}.{head} is not a parameter group")
            direct[head] = group.with_(**sub)
        return replace(self, **direct)

    def to_dict(self) -> dict:
        """JSON-ready: nested groups as dicts, tuples as lists."""
        def plain(v):
            if isinstance(v, Params):
                return v.to_dict()
            if is_dataclass(v) and not isinstance(v, type):  # a group not declared (yet)
                return v.to_dict() if hasattr(v, "to_dict") else \
                    {f.name: plain(getattr(v, f.name)) for f in fields(v)}
            if isinstance(v, tuple):
                return [plain(x) for x in v]
            return v

        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, data) -> Params:
        """Inverse of :meth:`to_dict`; unknown keys are refused, missing ones take defaults."""
        return _from_mapping(cls, data)
