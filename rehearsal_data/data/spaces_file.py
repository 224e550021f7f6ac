"""Spaces declared in a small TOML or JSON file, for data of a system without a Gymnasium env.

Logs of a rig come without an env to read spaces from, and inferring them from the data
bounds the actions by what was tried, not by what the rig accepts. A spaces file states
them::

    # spaces.toml
    [observation_space]          # a Box
    low = [-1.0, -1.0, -8.0]     # one bound per dimension, or one number for all
    high = [1.0, 1.0, 8.0]       # TOML writes infinity as inf / -inf
    # shape = [3]                # needed only when both bounds are single numbers
    # dtype = "float32"          # the default, as Gymnasium's Box

    [action_space]
    type = "Discrete"            # or "Box" (the default), with low/high/shape/dtype
    n = 3
    # start = 0

The same keys in JSON (``spaces.json``); there bounds may also be ``"inf"``/``"-inf"``
strings, so the ``observation_space``/``action_space`` objects of ``rehearsal datasets
show --json`` can be pasted in as they are.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.spaces import check_supported
from rehearsal_data.errors import InputError

__all__ = ["SPACE_KEYS", "read_spaces_file"]

#: The two tables a spaces file holds.
SPACE_KEYS = ("observation_space", "action_space")
_BOX_KEYS = {"type", "low", "high", "shape", "dtype"}
_DISCRETE_KEYS = {"type", "n", "start"}


def read_spaces_file(path: str | Path) -> tuple[spaces.Box, spaces.Box | spaces.Discrete]:
    """The (observation, action) spaces a ``.toml`` or ``.json`` file declares.

    Raises:
        InputError: naming the file and key for a missing file, a parse error, an unknown
            key, or bounds that do not make a space.
    """
    path = Path(path)
    where = f"--spaces {str(path)!r}"
    if not path.is_file():
        raise InputError(f"{where}: no such file")
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise InputError(f"{where}: expected a .toml or .json file, got suffix {path.suffix!r}")
    try:
        text = path.read_text()
        data = tomllib.loads(text) if suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{where}: cannot be parsed ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected tables {' and '.join(SPACE_KEYS)}")
    unknown = sorted(set(data) - set(SPACE_KEYS))
    missing = [k for k in SPACE_KEYS if k not in data]
    if unknown or missing:
        said = [f"missing {', '.join(missing)}"] if missing else []
        said += [f"unknown {', '.join(unknown)}"] if unknown else []
        raise InputError(f"{where}: expected tables {' and '.join(SPACE_KEYS)} ({'; '.join(said)})")
    obs = _space(data["observation_space"], f"{where} observation_space")
    act = _space(data["action_space"], f"{where} action_space")
    try:
        check_supported(obs, act)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return obs, act  # type: ignore[return-value]


def _space(table: Any, where: str) -> spaces.Space[Any]:
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table of keys, got {table!r}")
    kind = table.get("type", "Box")
    if kind == "Discrete":
        _no_unknown(table, _DISCRETE_KEYS, where)
        n: Any = table.get("n")
        start: Any = table.get("start", 0)
        if not _is_int(n) or n < 1 or not _is_int(start):
            raise InputError(
                f"{where}: a Discrete space needs an integer n >= 1 (and an integer start), "
                f"got n={n!r}, start={start!r}"
            )
        return spaces.Discrete(int(n), start=int(start))
    if kind != "Box":
        raise InputError(f"{where}: type {kind!r}; expected 'Box' or 'Discrete'")
    _no_unknown(table, _BOX_KEYS, where)
    for key in ("low", "high"):
        if key not in table:
            raise InputError(f"{where}: a Box needs 'low' and 'high' (missing {key!r})")
    try:
        dtype = np.dtype(table.get("dtype", "float32"))
    except TypeError:
        raise InputError(f"{where}: dtype {table['dtype']!r} is not a numpy dtype") from None
    if not np.issubdtype(dtype, np.floating):
        raise InputError(f"{where}: dtype {dtype} must be a float type (float32 or float64)")
    low, high = _bound(table["low"], where, "low"), _bound(table["high"], where, "high")
    shape = table.get("shape")
    if shape is not None:
        if not isinstance(shape, list) or not all(_is_int(s) and s >= 1 for s in shape):
            raise InputError(f"{where}: shape must be a list of positive integers, got {shape!r}")
        shape = tuple(int(s) for s in shape)
    elif low.ndim == 0 and high.ndim == 0:
        raise InputError(f"{where}: low and high are single numbers; give the shape too")
    else:
        shape = (low if low.ndim else high).shape
    try:
        low, high = np.broadcast_to(low, shape), np.broadcast_to(high, shape)
    except ValueError:
        raise InputError(
            f"{where}: low {list(np.shape(low))} and high {list(np.shape(high))} do not fit "
            f"shape {list(shape)}"
        ) from None
    if np.any(low > high):
        i = int(np.argmax((low > high).reshape(-1)))
        raise InputError(
            f"{where}: low must not exceed high, got {low.reshape(-1)[i]} > {high.reshape(-1)[i]} "
            f"at dimension {i}"
        )
    return spaces.Box(low=low.astype(dtype), high=high.astype(dtype), shape=shape, dtype=dtype)


def _bound(value: Any, where: str, key: str) -> np.ndarray:
    def number(v: Any) -> float:
        if isinstance(v, str) and v in ("inf", "-inf", "+inf"):
            return float(v)
        if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v):
            raise InputError(f"{where}: {key} must hold numbers (or inf/-inf), got {v!r}")
        return float(v)

    if isinstance(value, list):
        if not value or any(isinstance(v, list) for v in value):
            raise InputError(f"{where}: {key} must be a number or a flat list of numbers")
        return np.asarray([number(v) for v in value], dtype=np.float64)
    return np.asarray(number(value), dtype=np.float64)


def _no_unknown(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise InputError(
            f"{where}: unknown key(s) {', '.join(unknown)}; expected {', '.join(sorted(allowed))}"
        )


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)
