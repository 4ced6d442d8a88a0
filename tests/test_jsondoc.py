"""The one JSON rule: numpy values unwrapped, NaN and +-inf as null, strict JSON out."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hisrig.jsondoc import dumps, to_jsonable


def test_non_finite_values_are_null_wherever_they_are() -> None:
    doc = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.array([1.0, np.nan, -np.inf]),
           "d": np.float64("nan"), "e": (np.float32(2.5), np.int64(3), np.bool_(True)),
           "f": np.array([[1, 2], [3, 4]]), 7: Path("x/y")}
    out = to_jsonable(doc)
    assert out == {"a": None, "b": [None, None, 1.5], "c": [1.0, None, None], "d": None,
                   "e": [2.5, 3, True], "f": [[1, 2], [3, 4]], "7": "x/y"}
    assert type(out["e"][1]) is int and type(out["e"][2]) is bool and type(to_jsonable(np.float64(2.0))) is float
    for indent in (None, 1, 2):
        text = dumps(doc, indent=indent)
        assert "NaN" not in text and "Infinity" not in text
        assert json.loads(text) == out


def test_indented_documents_parse_to_what_the_standard_encoder_writes() -> None:
    rng = np.random.default_rng(0)
    doc = {"f_hz": rng.normal(size=50), "frf": {"x": {"y": {"re": rng.normal(size=5).tolist(), "im": []}}},
           "modes": [{"name": "bounce", "zeta": 0.2, "ci": [0.1, 0.3]}, {}], "empty": {}, "nested": [[1, 2], [3]]}
    plain = json.loads(json.dumps(to_jsonable(doc)))
    text = dumps(doc, indent=2)
    assert json.loads(text) == plain
    assert text.startswith('{\n  "f_hz": [') and '\n  "empty": {}' in text
    assert json.loads(dumps(doc)) == plain and "\n" not in dumps(doc)
    # floats written exactly as the standard library writes them (round trip to the same bits)
    assert json.loads(text)["f_hz"] == doc["f_hz"].tolist()
