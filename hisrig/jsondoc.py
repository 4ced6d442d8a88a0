"""JSON documents: one rule for turning results into JSON, and an encoder that runs at C speed.

The rule (:func:`to_jsonable`), used for everything hisrig writes as JSON (``--json`` output,
``analysis.json``, the ``data`` of recorded events):

* mappings become objects with ``str`` keys; lists, tuples and NumPy arrays become arrays;
* NumPy scalars become the Python ``bool``, ``int`` or ``float`` they hold;
* non-finite floats (NaN, +inf, -inf) become ``null``: strict JSON has no such numbers, and
  ``null`` reads back as "no value" in every JSON reader;
* ``str``, ``int``, ``float``, ``bool`` and ``None`` stay; anything else becomes ``str(obj)``
  (a path, an enum, a complex number).

:func:`dumps` encodes the converted document with the standard library's C encoder: an indented
document is indented down to its arrays of numbers and strings, each of which is written on one
line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["dumps", "to_jsonable"]

_PLAIN = (str, int, bool, type(None))


def _array(a: np.ndarray) -> list[Any]:
    """An array as nested lists, non-finite values as None (vectorised)."""
    if a.dtype.kind == "f":
        finite = np.isfinite(a)
        if finite.all():
            return a.tolist()  # type: ignore[no-any-return]
        obj = a.astype(object)
        obj[~finite] = None
        return obj.tolist()  # type: ignore[no-any-return]
    if a.dtype.kind in "biu":
        return a.tolist()  # type: ignore[no-any-return]
    return [to_jsonable(v) for v in a.tolist()]


def to_jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON values by the rule of this module (NaN and +-inf become None).

    The result is also picklable and holds no NumPy objects.
    """
    if isinstance(obj, float):  # NumPy's float64 too
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, _PLAIN):
        return obj
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _array(obj)
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    return str(obj)


def _encode(obj: Any, indent: str, level: int) -> str:
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        inner = indent * (level + 1)
        items = [f"{inner}{json.dumps(k)}: {_encode(v, indent, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent * level + "}"
    if isinstance(obj, list) and any(isinstance(v, dict | list) for v in obj):
        inner = indent * (level + 1)
        items = [f"{inner}{_encode(v, indent, level + 1)}" for v in obj]
        return "[\n" + ",\n".join(items) + "\n" + indent * level + "]"
    return json.dumps(obj, allow_nan=False)


def dumps(obj: Any, *, indent: int | None = None) -> str:
    """``obj`` as a JSON document (converted by :func:`to_jsonable` first).

    Parameters
    ----------
    obj : object
        Any result: mappings, sequences, NumPy arrays and scalars.
    indent : int, optional
        Spaces per nesting level of objects and of arrays that hold objects or arrays; arrays of
        plain values are written on one line.  None: the whole document on one line.

    Returns
    -------
    str
        Strict JSON (no NaN or Infinity).
    """
    doc = to_jsonable(obj)
    if indent is None:
        return json.dumps(doc, allow_nan=False)
    return _encode(doc, " " * indent, 0)
