"""Strict JSON text of the library's objects (:mod:`rehearsal_data.jsonable`)."""

from __future__ import annotations

import json
import math

import numpy as np

from rehearsal_data.jsonable import dumps, finite


def _strict(text: str) -> object:
    def refuse(name: str) -> None:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_nan_and_infinity_are_null_at_any_depth() -> None:
    obj = {
        "mean": float("nan"),
        "ci": [1.0, float("inf")],
        "numpy": np.float64("nan"),
        "array": np.array([1.5, np.nan, -np.inf]),
        "nested": ({"std": -math.inf},),
        "fine": 2.5,
        "count": np.int64(3),
    }
    assert _strict(dumps(obj)) == {
        "mean": None,
        "ci": [1.0, None],
        "numpy": None,
        "array": [1.5, None, None],
        "nested": [{"std": None}],
        "fine": 2.5,
        "count": 3,
    }


def test_finite_keeps_everything_else() -> None:
    obj = {"a": [1, "x", None, True], "b": 0.0}
    assert finite(obj) == obj
