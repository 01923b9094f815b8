"""Atomic file writes and strict JSON, for every module that writes a file.

A write goes to a temporary file beside the target, is flushed to disk, and then replaces the
target with ``os.replace``: a reader (or a restarted campaign) sees the old file or the new
one, never half of one, and a write that fails leaves the old file as it was. JSON has no
NaN, infinity or numpy types; :func:`jsonable` is the one conversion every JSON writer uses.

This is the ground floor: it imports only the standard library and numpy.
"""

from __future__ import annotations

import json
import math
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["atomic_file", "json_dumps", "jsonable", "read_json", "write_bytes_atomic",
           "write_json_atomic", "write_text_atomic"]


def jsonable(value):
    """``value`` as plain JSON values: numpy scalars and arrays to Python numbers and lists,
    tuples to lists, non-finite floats to None, dict keys to str."""
    if isinstance(value, dict):
        return {k if isinstance(k, str) else str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer | np.bool_):
        return value.item()
    return value


def json_dumps(value, indent: int | None = None) -> str:
    """Strict JSON of ``jsonable(value)``; compact unless ``indent`` is given. Floats are
    printed with ``repr``, so float64 values round-trip exactly."""
    separators = (",", ":") if indent is None else None
    return json.dumps(jsonable(value), indent=indent, separators=separators, allow_nan=False)


@contextmanager
def atomic_file(path) -> Iterator:
    """Yield a binary file in ``path``'s folder that replaces ``path`` only if the block
    succeeds (else it is removed and ``path`` is left as it was)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as fh:  # "x" honours the umask, unlike tempfile's 0600
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically (see :func:`atomic_file`)."""
    with atomic_file(path) as fh:
        fh.write(data)


def write_text_atomic(path, text: str) -> None:
    """Replace ``path`` by ``text`` (UTF-8) atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path, value, indent: int = 2) -> None:
    """Replace ``path`` by the strict JSON of ``value`` (see :func:`jsonable`) atomically."""
    write_text_atomic(path, json_dumps(value, indent=indent))


def read_json(path):
    """The decoded JSON of ``path``; ``ValueError`` naming the file if it cannot be read."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read JSON ({err})") from None
