"""Pulling the store's fields out of an Arrow table's columns, with messages naming them.

Every function takes ``where`` (the file, for messages) and refuses rather than guesses:
nulls, non-numbers, lists of uneven length, flags other than true/false or 0/1.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rehearsal_data.errors import InputError

__all__ = [
    "check_finite",
    "check_no_nulls",
    "check_steps",
    "flags",
    "floats",
    "integers",
    "is_integer_type",
    "numbered",
    "scalar",
    "show_id",
    "vector",
]


def numbered(names: list[str], pattern: str, where: str, flag: str | None) -> list[str]:
    """Columns ``prefix<i>suffix`` for a ``prefix*suffix`` pattern, ordered by i, 0..k without gaps."""
    prefix, _, suffix = pattern.partition("*")
    rx = re.compile(re.escape(prefix) + r"(\d+)" + re.escape(suffix) + r"$")
    hits = sorted((int(m.group(1)), c) for c in names if (m := rx.match(c)))
    if not hits:
        if flag is not None:
            raise InputError(f"{where}: {flag} matches no column; the file has {names}")
        return []
    numbers = [i for i, _ in hits]
    if numbers != list(range(len(numbers))):
        raise InputError(
            f"{where}: columns {pattern} must be numbered 0..{len(numbers) - 1} without gaps, got {numbers}"
        )
    return [c for _, c in hits]


def is_integer_type(t: pa.DataType) -> bool:
    """Whether a column (or a list column's items) holds integers."""
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        t = t.value_type
    return pa.types.is_integer(t)


def check_no_nulls(col: pa.ChunkedArray, where: str, name: str) -> None:
    """Refuse a column with a missing value, naming the first row."""
    if col.null_count:
        row = int(pc.index(pc.is_null(col), True).as_py())
        raise InputError(f"{where}: column {name!r} has a missing value at row {row}")


def vector(table: pa.Table, cols: list[str], where: str, fld: str) -> np.ndarray:
    """A (n, d) float64 array from one list column, one scalar column, or several scalars."""
    if len(cols) > 1:
        return np.stack([floats(table, [c], where, fld) for c in cols], axis=1)
    name = cols[0]
    col = table.column(name)
    check_no_nulls(col, where, name)
    t = col.type
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        arr = col.combine_chunks()
        lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False)
        if len(lengths) and (lengths != lengths[0]).any():
            row = int(np.argmax(lengths != lengths[0]))
            raise InputError(
                f"{where}: column {name!r} for '{fld}' has rows of different lengths "
                f"({int(lengths[0])} at row 0, {int(lengths[row])} at row {row})"
            )
        values = pc.list_flatten(arr)
        if values.null_count:
            raise InputError(
                f"{where}: column {name!r} for '{fld}' has missing values inside its lists"
            )
        if not (pa.types.is_integer(values.type) or pa.types.is_floating(values.type)):
            raise InputError(
                f"{where}: column {name!r} for '{fld}' must hold numbers, got lists of {values.type}"
            )
        width = int(lengths[0]) if len(lengths) else 0
        if width == 0:
            raise InputError(f"{where}: column {name!r} for '{fld}' holds empty lists")
        return values.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, width)
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        return _json_lists(col, where, name, fld)
    return floats(table, [name], where, fld)[:, None]


def _json_lists(col: pa.ChunkedArray, where: str, name: str, fld: str) -> np.ndarray:
    rows = []
    for i, text in enumerate(col.to_pylist()):
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            raise InputError(
                f"{where}: column {name!r} for '{fld}' must hold numbers or JSON lists, got {text[:40]!r} at row {i}"
            ) from None
        rows.append(value if isinstance(value, list) else [value])
    try:
        out = np.asarray(rows, dtype=np.float64)
    except (ValueError, TypeError):
        raise InputError(
            f"{where}: column {name!r} for '{fld}' has lists of different lengths or non-numbers"
        ) from None
    if out.ndim != 2 or out.shape[1] == 0:
        raise InputError(
            f"{where}: column {name!r} for '{fld}' must hold flat non-empty lists of numbers"
        )
    return out


def scalar(table: pa.Table, cols: list[str], where: str, fld: str) -> np.ndarray:
    """(n,) values of the one column a scalar field takes (no lists, no nulls)."""
    if len(cols) != 1:
        raise InputError(f"{where}: field '{fld}' takes one column, got {cols}")
    col = table.column(cols[0])
    check_no_nulls(col, where, cols[0])
    if (
        pa.types.is_list(col.type)
        or pa.types.is_large_list(col.type)
        or pa.types.is_fixed_size_list(col.type)
    ):
        raise InputError(
            f"{where}: column {cols[0]!r} for '{fld}' must hold single values, got {col.type}"
        )
    return col.to_numpy()


def _typed(
    table: pa.Table,
    cols: list[str],
    where: str,
    fld: str,
    accept: Callable[[pa.DataType], bool],
    kind: str,
    dtype: type[np.generic],
) -> np.ndarray:
    values = scalar(table, cols, where, fld)
    col_type = table.column(cols[0]).type
    if not accept(col_type):
        raise InputError(
            f"{where}: column {cols[0]!r} for '{fld}' must hold {kind}, got {col_type}"
        )
    return values.astype(dtype)


def _is_number(t: pa.DataType) -> bool:
    return pa.types.is_integer(t) or pa.types.is_floating(t)


def floats(table: pa.Table, cols: list[str], where: str, fld: str) -> np.ndarray:
    """(n,) float64 from one numeric column."""
    return _typed(table, cols, where, fld, _is_number, "numbers", np.float64)


def integers(table: pa.Table, cols: list[str], where: str, fld: str) -> np.ndarray:
    """(n,) int64 from one integer column (floats are refused, not rounded)."""
    return _typed(table, cols, where, fld, pa.types.is_integer, "integers", np.int64)


def flags(table: pa.Table, cols: list[str], where: str, fld: str) -> np.ndarray:
    """(n,) bool from a boolean column, or an integer one holding only 0 and 1."""
    col = table.column(cols[0])
    values = scalar(table, cols, where, fld)
    if pa.types.is_boolean(col.type):
        return values.astype(bool)
    if pa.types.is_integer(col.type):
        bad = (values != 0) & (values != 1)
        if bad.any():
            row = int(np.argmax(bad))
            raise InputError(
                f"{where}: column {cols[0]!r} for '{fld}' must be true/false or 0/1, got {values[row]} at row {row}"
            )
        return values.astype(bool)
    raise InputError(f"{where}: column {cols[0]!r} for '{fld}' must hold booleans, got {col.type}")


def check_finite(
    vectors: dict[str, np.ndarray],
    reward: np.ndarray,
    step: np.ndarray,
    episode_raw: np.ndarray,
    where: str,
) -> None:
    """Refuse NaN or infinity, naming the field, the file's row, its episode and step."""
    for name, values in (*vectors.items(), ("reward", reward)):
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            got = values[row].tolist() if values.ndim > 1 else float(values[row])
            raise InputError(
                f"{where}: field '{name}' must be finite, got {got} at row {row} "
                f"(episode {show_id(episode_raw[row])}, step {int(step[row])})"
            )


def show_id(value: object) -> str:
    """An episode id as the user wrote it (``7``, ``'run-3'``), not numpy's repr."""
    return repr(value.item() if isinstance(value, np.generic) else value)


def check_steps(episode: np.ndarray, step: np.ndarray, raw_ids: np.ndarray, where: str) -> None:
    """Each episode's steps, sorted, must be exactly k, k+1, …, k+T-1 (k ≥ 0 its first)."""
    starts = np.r_[True, episode[1:] != episode[:-1]]
    first_row = np.maximum.accumulate(np.where(starts, np.arange(len(step)), 0))
    if (step[starts] < 0).any():
        i = int(np.flatnonzero(starts)[np.argmax(step[starts] < 0)])
        raise InputError(
            f"{where}: episode {show_id(raw_ids[i])} starts at step {int(step[i])}; steps count from 0"
        )
    expected = step[first_row] + np.arange(len(step)) - first_row
    bad = step != expected
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{where}: episode {show_id(raw_ids[i])} must have consecutive steps without gaps "
            f"or repeats, expected step {int(expected[i])}, got {int(step[i])}"
        )
