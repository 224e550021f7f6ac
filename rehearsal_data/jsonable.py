"""The library's public JSON objects as text: numpy scalars and arrays become plain JSON.

Every ``--json`` object is built by the library; the CLI and the bench's worker
processes write it with :func:`dumps`, so both print the same text for the same object.

The text is strict JSON: a NaN or an infinity (a spread of one seed, a mean of nothing)
is written as ``null``, not as the ``NaN`` Python's ``json`` writes by default, which
strict parsers (``jq``, JavaScript, Go) refuse.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["dumps", "finite", "json_default"]


def json_default(value: Any) -> Any:
    """``json.dumps``'s ``default``: a numpy scalar as its Python value, an array as a
    list (non-finite numbers as None), anything else as its ``str``."""
    if isinstance(value, np.generic):
        return finite(value.item())
    if isinstance(value, np.ndarray):
        return finite(value.tolist())
    return str(value)


def finite(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float (in dicts, lists and tuples) as None."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps(obj, default=json_default, **kwargs)``, strict (no NaN: None)."""
    return json.dumps(finite(obj), default=json_default, allow_nan=False, **kwargs)
