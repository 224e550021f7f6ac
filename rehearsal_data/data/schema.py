"""The transition table's schema and the checks every row passes before it is stored.

A transition is ``(episode_id, step, obs, action, reward, next_obs, terminated,
truncated, source)`` plus an optional JSON ``info``. Vectors are stored as float64 lists
of a fixed width (``obs_dim`` for observations, ``act_dim`` for actions; a ``Discrete``
action is one element holding the integer). Data that does not fit the dataset's spaces
is refused, never fixed: NaN or inf anywhere, a wrong width, an action outside a Box's
bounds or not a valid Discrete index, an observation outside a bounded Box.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from gymnasium import spaces

from rehearsal_data.data.spaces import action_dim, obs_dim
from rehearsal_data.errors import InputError

__all__ = [
    "PARQUET_META_KEY",
    "REQUIRED_COLUMNS",
    "SIDE_DIR",
    "VECTOR_COLUMNS",
    "Columns",
    "arrow_schema",
    "box_limits",
    "columns_from_arrow",
    "columns_to_arrow",
    "columns_to_batch",
    "validate_columns",
]

#: Columns every input must provide (``source`` is set by the store, ``info`` is optional).
REQUIRED_COLUMNS = (
    "episode_id",
    "step",
    "obs",
    "action",
    "reward",
    "next_obs",
    "terminated",
    "truncated",
)
VECTOR_COLUMNS = ("obs", "action", "next_obs")
#: Key of an exported Parquet file's key-value metadata holding the dataset's record (JSON:
#: ``env_id``, ``observation_space``, ``action_space``, ``spaces_inferred``, ...), which the
#: files source reads back so that an exported dataset re-ingests with its own spaces.
PARQUET_META_KEY = b"rehearsal"
#: A dataset's side files (journals, the append lock) live in this folder inside it; Delta
#: ignores directories starting with "_".
SIDE_DIR = "_rehearsal"

#: Validated columns: ``obs``/``next_obs`` (n, obs_dim) float64, ``action`` (n, act_dim)
#: float64, ``reward`` (n,) float64, ``episode_id``/``step`` (n,) int64, ``terminated``/
#: ``truncated`` (n,) bool, and optionally ``info`` (a list of n JSON strings or None).
Columns = dict[str, Any]

# Relative slack on Box bounds: float32 envs round, and bounds travel through JSON.
_BOUND_TOL = 1e-5


def arrow_schema(with_info: bool = False) -> pa.Schema:
    """The schema rows are written with (vectors as variable lists: Delta has no fixed-size type)."""
    fields = [
        pa.field("episode_id", pa.int64(), nullable=False),
        pa.field("step", pa.int64(), nullable=False),
        pa.field("obs", pa.list_(pa.float64()), nullable=False),
        pa.field("action", pa.list_(pa.float64()), nullable=False),
        pa.field("reward", pa.float64(), nullable=False),
        pa.field("next_obs", pa.list_(pa.float64()), nullable=False),
        pa.field("terminated", pa.bool_(), nullable=False),
        pa.field("truncated", pa.bool_(), nullable=False),
        pa.field("source", pa.string(), nullable=False),
    ]
    if with_info:
        fields.append(pa.field("info", pa.string(), nullable=True))
    return pa.schema(fields)


# Made once: building a schema per episode shows in the recorder's per-episode cost.
_SCHEMAS = {False: arrow_schema(with_info=False), True: arrow_schema(with_info=True)}


def _as_matrix(name: str, values: Any, width: int, where: str) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(
            f"{where}: column '{name}' must hold numbers, got {_kind(values)}"
        ) from None
    if arr.ndim == 1 and width == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim > 2:
        arr = arr.reshape(arr.shape[0], -1)
    if arr.ndim != 2 or arr.shape[1] != width:
        got = arr.shape[1] if arr.ndim == 2 else f"shape {arr.shape}"
        raise InputError(f"{where}: column '{name}' must have width {width}, got {got}")
    return arr


def _kind(values: Any) -> str:
    arr = np.asarray(values, dtype=object)
    return f"{arr.dtype} values like {arr.reshape(-1)[:1].tolist()}" if arr.size else "nothing"


def _first_bad_row(mask: np.ndarray) -> int:
    rows = np.flatnonzero(mask.reshape(mask.shape[0], -1).any(axis=1))
    return int(rows[0])


def _check_finite(name: str, arr: np.ndarray, where: str) -> None:
    finite = np.isfinite(arr)
    if finite.all():
        return
    row = _first_bad_row(~finite)
    raise InputError(
        f"{where}: column '{name}' holds NaN or inf (first at row {row}: "
        f"{np.asarray(arr[row]).tolist()}); rehearsal stores finite numbers only"
    )


#: id(space) → (space, (low, high, lowest allowed, highest allowed) or None if unbounded).
#: The recorder validates one short episode at a time against the same spaces, and
#: working the bounds out again each time shows in its per-episode cost.
_BOX_LIMITS: dict[int, tuple[spaces.Box, Any]] = {}


def box_limits(space: spaces.Box) -> Any:
    """(low, high, lowest allowed, highest allowed) of a Box as flat float64, or None if unbounded."""
    cached = _BOX_LIMITS.get(id(space))
    if cached is not None and cached[0] is space:
        return cached[1]
    if not (space.bounded_below.any() or space.bounded_above.any()):
        limits = None  # nothing to check; spares the per-episode cost on envs like Hopper
    else:
        low = space.low.reshape(-1).astype(np.float64)
        high = space.high.reshape(-1).astype(np.float64)
        slack_lo = _BOUND_TOL * np.maximum(1.0, np.abs(np.where(np.isfinite(low), low, 0.0)))
        slack_hi = _BOUND_TOL * np.maximum(1.0, np.abs(np.where(np.isfinite(high), high, 0.0)))
        limits = (low, high, low - slack_lo, high + slack_hi)
    if len(_BOX_LIMITS) >= 64:
        _BOX_LIMITS.clear()
    _BOX_LIMITS[id(space)] = (space, limits)  # holds the space, so its id is not reused
    return limits


def _check_box(name: str, arr: np.ndarray, space: spaces.Box, where: str) -> None:
    limits = box_limits(space)
    if limits is None:
        return
    low, high, lowest, highest = limits
    outside = (arr < lowest) | (arr > highest)
    if outside.any():
        row = _first_bad_row(outside)
        raise InputError(
            f"{where}: column '{name}' row {row} is {arr[row].tolist()}, outside the space's "
            f"bounds [{low.tolist()}, {high.tolist()}] (rehearsal refuses rather than clips)"
        )


def validate_columns(
    columns: Mapping[str, Any],
    observation_space: spaces.Space[Any],
    action_space: spaces.Space[Any],
    where: str = "input",
) -> Columns:
    """Check columns against the spaces and return them as typed numpy arrays.

    Args:
        columns: the required columns (see :data:`REQUIRED_COLUMNS`), each array-like with
            one entry per transition; ``obs``/``next_obs``: (n, obs_dim), ``action``:
            (n, act_dim) or (n,) for Discrete; optional ``info``: n JSON strings or None.
        observation_space: the dataset's Box observation space.
        action_space: the dataset's Box or Discrete action space.
        where: names the input in error messages (a file, an env, a dataset).

    Returns:
        The validated columns (a new dict; the input is not modified).

    Raises:
        InputError: on a missing column, a wrong width, a non-finite value, an action
            outside the action space, an observation outside a bounded observation space,
            duplicate ``(episode_id, step)`` pairs, or no rows at all.
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise InputError(
            f"{where}: missing column(s) {', '.join(missing)}; "
            f"expected {', '.join(REQUIRED_COLUMNS)}"
        )
    d_obs, d_act = obs_dim(observation_space), action_dim(action_space)
    out: Columns = {
        "obs": _as_matrix("obs", columns["obs"], d_obs, where),
        "next_obs": _as_matrix("next_obs", columns["next_obs"], d_obs, where),
        "action": _as_matrix("action", columns["action"], d_act, where),
    }
    n = out["obs"].shape[0]
    if n == 0:
        raise InputError(f"{where}: no transitions to store")
    for name in ("episode_id", "step", "reward", "terminated", "truncated"):
        arr = np.asarray(columns[name])
        if arr.ndim != 1:
            arr = arr.reshape(-1)
        out[name] = arr
    for name, arr in out.items():
        if arr.shape[0] != n:
            raise InputError(
                f"{where}: column '{name}' has {arr.shape[0]} rows, column 'obs' has {n}"
            )
    try:
        out["reward"] = out["reward"].astype(np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: column 'reward' must hold numbers") from None
    for name in ("episode_id", "step"):
        out[name] = _as_integers(name, out[name], where)
    for name in ("terminated", "truncated"):
        out[name] = _as_bools(name, out[name], where)
    for name in ("obs", "next_obs", "action", "reward"):
        _check_finite(name, out[name], where)
    for name in ("obs", "next_obs"):
        # obs_dim() above has refused anything but a Box.
        _check_box(name, out[name], cast(spaces.Box, observation_space), where)
    if isinstance(action_space, spaces.Box):
        _check_box("action", out["action"], action_space, where)
    else:  # action_dim() above has refused anything but a Box or a Discrete
        _check_discrete(out["action"], cast(spaces.Discrete, action_space), where)
    _check_unique_steps(out["episode_id"], out["step"], where)
    if "info" in columns and columns["info"] is not None:
        info = list(columns["info"])
        if len(info) != n:
            raise InputError(f"{where}: column 'info' has {len(info)} rows, column 'obs' has {n}")
        out["info"] = [None if v is None else str(v) for v in info]
    return out


def _as_integers(name: str, arr: np.ndarray, where: str) -> np.ndarray:
    if arr.dtype.kind == "i" or (arr.dtype.kind == "u" and arr.dtype.itemsize < 8):
        return arr.astype(np.int64, copy=False)  # integers already (the recorder's case)
    try:
        as_float = arr.astype(np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: column '{name}' must hold integers") from None
    if not np.all(np.isfinite(as_float)) or np.any(as_float != np.round(as_float)):
        raise InputError(f"{where}: column '{name}' must hold integers")
    return as_float.astype(np.int64)


def _as_bools(name: str, arr: np.ndarray, where: str) -> np.ndarray:
    if arr.dtype == np.bool_:
        return arr
    try:
        as_float = arr.astype(np.float64)
    except (TypeError, ValueError):
        as_float = None
    if as_float is None or not np.all(np.isin(as_float, (0.0, 1.0))):
        raise InputError(f"{where}: column '{name}' must hold booleans (true/false or 0/1)")
    return as_float.astype(bool)


def _check_discrete(action: np.ndarray, space: spaces.Discrete, where: str) -> None:
    a = action[:, 0]
    lo, hi = int(space.start), int(space.start) + int(space.n) - 1
    bad = (a != np.round(a)) | (a < lo) | (a > hi)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{where}: column 'action' row {row} is {a[row]:g}, not a valid action of "
            f"Discrete({space.n}) (an integer in {lo}..{hi})"
        )


def _check_unique_steps(episode_id: np.ndarray, step: np.ndarray, where: str) -> None:
    same = episode_id[1:] == episode_id[:-1]
    if np.all(episode_id[1:] >= episode_id[:-1]) and np.all(step[1:][same] > step[:-1][same]):
        return  # the usual layout (sorted, steps rising) is unique by construction: skip the sort
    pairs = np.stack([episode_id, step], axis=1)
    if np.unique(pairs, axis=0).shape[0] != pairs.shape[0]:
        _, idx, counts = np.unique(pairs, axis=0, return_index=True, return_counts=True)
        ep, st = pairs[idx[np.argmax(counts > 1)]]
        raise InputError(f"{where}: episode {ep} has step {st} more than once")


def columns_to_arrow(columns: Columns, source: str, with_info: bool) -> pa.Table:
    """Build the table that is written (validated columns + the version's source tag)."""
    return pa.Table.from_batches([columns_to_batch(columns, source, with_info)])


#: Rows up to which the constant parts of a batch (list offsets, the source tag, an empty
#: info column) are zero-copy slices of arrays made once: the recorder writes one short
#: episode at a time, where building them again is a sizeable share of its cost.
_SHARED_ROWS = 4096
_SHARED: dict[Any, pa.Array] = {}


def _shared(key: Any, make: Any, n: int) -> pa.Array:
    if n > _SHARED_ROWS:
        return make(n)
    arr = _SHARED.get(key)
    if arr is None:
        if len(_SHARED) >= 64:
            _SHARED.clear()
        arr = _SHARED[key] = make(_SHARED_ROWS)
    return arr.slice(0, n)


def _offsets(m: int, width: int) -> pa.Array:
    """The ``m`` list offsets of ``m - 1`` lists of ``width`` values each."""
    return pa.array(np.arange(0, m * width, width, dtype=np.int32))


def columns_to_batch(columns: Columns, source: str, with_info: bool) -> pa.RecordBatch:
    """:func:`columns_to_arrow` as one record batch (what the journal writes per episode)."""
    n = columns["obs"].shape[0]
    schema = _SCHEMAS[with_info]

    def vec(arr: np.ndarray) -> pa.Array:
        width = arr.shape[1]
        flat = pa.array(np.ascontiguousarray(arr, dtype=np.float64).reshape(-1))
        offsets = _shared(("offsets", width), lambda m: _offsets(m, width), n + 1)
        return pa.ListArray.from_arrays(offsets, flat)

    arrays: list[pa.Array] = [
        pa.array(columns["episode_id"], pa.int64()),
        pa.array(columns["step"], pa.int64()),
        vec(columns["obs"]),
        vec(columns["action"]),
        pa.array(columns["reward"], pa.float64()),
        vec(columns["next_obs"]),
        pa.array(columns["terminated"], pa.bool_()),
        pa.array(columns["truncated"], pa.bool_()),
        _shared(("source", source), lambda m: pa.repeat(pa.scalar(source, pa.string()), m), n),
    ]
    if with_info:
        info = columns.get("info")
        arrays.append(
            pa.array(info, pa.string())
            if info is not None
            else _shared("no info", lambda m: pa.nulls(m, pa.string()), n)
        )
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


def columns_from_arrow(
    batch: pa.RecordBatch | pa.Table, widths: Mapping[str, int]
) -> dict[str, np.ndarray]:
    """Numpy columns from stored rows; vector columns become (n, width) float64 matrices."""
    out: dict[str, np.ndarray] = {}
    for name in batch.schema.names:
        col = batch.column(name)
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        if name in VECTOR_COLUMNS:
            flat = pc.list_flatten(col).to_numpy(zero_copy_only=False)
            out[name] = flat.reshape(len(col), widths[name])
        elif name in ("source", "info"):
            out[name] = np.asarray(col.to_pylist(), dtype=object)
        else:
            out[name] = col.to_numpy(zero_copy_only=False)
    return out
