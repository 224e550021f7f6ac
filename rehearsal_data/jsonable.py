"""The library's public JSON objects as text: numpy scalars and arrays become plain JSON.

Every ``--json`` object is built by the library; the CLI and the bench's worker
processes write it with :func:`dumps`, so both print the same text for the same object.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

__all__ = ["dumps", "json_default"]


def json_default(value: Any) -> Any:
    """``json.dumps``'s ``default``: a numpy scalar as its Python value, an array as a
    list, anything else as its ``str``."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps(obj, default=json_default, **kwargs)``."""
    return json.dumps(obj, default=json_default, **kwargs)
