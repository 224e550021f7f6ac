"""The journal's file format: packed episodes in an Arrow IPC stream.

A journal (:mod:`.journal`) is an Arrow IPC stream: a schema message whose metadata holds
the writer's source, the journal's id and the packed layout's widths, then one record
batch per episode, then the end-of-stream marker. A packed batch has one ``rows`` column,
``fixed_size_list<float64>[W]``, one row per transition laid out by :class:`PackedLayout`
(plus an ``info`` string column when infos are kept). :class:`HeaderTemplate` writes a
packed batch's message without pyarrow, byte for byte what pyarrow would write;
:func:`read_journal` reads a stream back, dropping a batch torn by a crash.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from gymnasium import spaces

from rehearsal_data.data.schema import box_limits
from rehearsal_data.data.spaces import action_dim, obs_dim

__all__ = [
    "END_OF_STREAM",
    "PACKED_HEAD",
    "HeaderTemplate",
    "PackedLayout",
    "batch_message",
    "header_template",
    "journal_schema",
    "read_journal",
]

SOURCE_KEY = b"rehearsal.source"
#: The IPC stream's end marker (continuation token, then a zero length).
END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"
ID_KEY = b"rehearsal.journal"
#: Set on packed journals: the widths of obs and action, as JSON.
LAYOUT_KEY = b"rehearsal.layout"
#: The scalar columns at the head of each packed row, in order (booleans as 0/1).
PACKED_HEAD = ("step", "terminated", "truncated", "reward")
_BIG = float(np.finfo(np.float64).max)


class PackedLayout:
    """Where each column sits in a packed journal row, and the limits each value must meet.

    A row is ``step, terminated, truncated, reward, obs[d], action[a], next_obs[d]``, all
    float64 (a Discrete action as its index). ``low``/``high`` bound every value of a
    row at once (with the store's slack on Box bounds; ``±max float`` where a space is
    unbounded, so the same comparisons also refuse NaN and inf).
    """

    def __init__(self, observation_space: spaces.Space[Any], action_space: spaces.Space[Any]):
        d, a = obs_dim(observation_space), action_dim(action_space)
        self.obs_width, self.action_width = d, a
        self.width = len(PACKED_HEAD) + 2 * d + a
        h = len(PACKED_HEAD)
        self.obs = slice(h, h + d)
        self.action = slice(h + d, h + d + a)
        self.next_obs = slice(h + d + a, h + 2 * d + a)
        low = np.full(self.width, -_BIG)
        high = np.full(self.width, _BIG)
        low[:3] = 0.0  # step >= 0; the two flags are 0 or 1
        high[1:3] = 1.0
        limits = box_limits(observation_space)  # type: ignore[arg-type]
        if limits is not None:
            for part in (self.obs, self.next_obs):
                low[part] = np.maximum(limits[2], -_BIG)
                high[part] = np.minimum(limits[3], _BIG)
        self.discrete = not isinstance(action_space, spaces.Box)
        if self.discrete:
            start = int(action_space.start)  # type: ignore[attr-defined]
            low[self.action] = start
            high[self.action] = start + int(action_space.n) - 1  # type: ignore[attr-defined]
        else:
            limits = box_limits(action_space)  # type: ignore[arg-type]
            if limits is not None:
                low[self.action] = np.maximum(limits[2], -_BIG)
                high[self.action] = np.minimum(limits[3], _BIG)
        self.low, self.high = low, high

    def ok(self, rows: np.ndarray) -> bool:
        """Whether every value of ``rows`` fits (finite, in bounds, integers where due, steps rising)."""
        if not ((rows >= self.low).all() and (rows <= self.high).all()):
            return False
        ints = rows[:, self.action.start : self.action.stop] if self.discrete else None
        head = rows[:, :3]
        if not (head == np.rint(head)).all() or (
            ints is not None and not (ints == np.rint(ints)).all()
        ):
            return False
        step = rows[:, 0]
        return bool((step[1:] > step[:-1]).all())

    def columns(self, rows: np.ndarray) -> dict[str, Any]:
        """The store's columns of packed ``rows`` (vector columns are views of ``rows``)."""
        return {
            "step": rows[:, 0].astype(np.int64),
            "obs": rows[:, self.obs],
            "action": rows[:, self.action],
            "reward": rows[:, 3],
            "next_obs": rows[:, self.next_obs],
            "terminated": rows[:, 1] != 0,
            "truncated": rows[:, 2] != 0,
        }

    def pack(self, valid: dict[str, Any]) -> np.ndarray:
        """Validated columns (:func:`~rehearsal_data.data.schema.validate_columns`) as packed rows."""
        n = valid["obs"].shape[0]
        rows = np.empty((n, self.width))
        rows[:, 0] = valid["step"]
        rows[:, 1] = valid["terminated"]
        rows[:, 2] = valid["truncated"]
        rows[:, 3] = valid["reward"]
        rows[:, self.obs] = valid["obs"]
        rows[:, self.action] = valid["action"]
        rows[:, self.next_obs] = valid["next_obs"]
        return rows


class HeaderTemplate:
    """The metadata of an n-row packed record batch message, for any n, without pyarrow.

    A packed batch (one ``fixed_size_list<float64>`` column, no nulls) is an IPC message
    whose body is exactly the rows' bytes; its metadata differs from one n to another
    only in a few 64-bit lengths (the batch's and the column's rows, the values' count,
    the body's and the buffer's bytes). :meth:`make` finds them by comparing pyarrow's
    own messages for 1 and 2 rows, and checks the result against pyarrow for other
    sizes; if anything differs it returns None and every batch goes through pyarrow.
    """

    def __init__(self, template: bytes, fields: list[tuple[int, int]], width: int) -> None:
        self.template, self.fields, self.width = template, fields, width
        self.cache: dict[int, bytes] = {}

    @classmethod
    def make(cls, message: Callable[[np.ndarray], bytes], width: int) -> HeaderTemplate | None:
        def header(rows: np.ndarray) -> bytes | None:
            data = message(rows)
            body = rows.nbytes
            return data[:-body] if len(data) > body and data[-body:] == rows.tobytes() else None

        rng = np.random.default_rng(0)
        one, two = header(rng.random((1, width))), header(rng.random((2, width)))
        if one is None or two is None or len(one) != len(two):
            return None
        fields: list[tuple[int, int]] = []
        covered: set[int] = set()
        for off in range(0, len(one) - 7, 8):
            a, b = struct.unpack_from("<q", one, off)[0], struct.unpack_from("<q", two, off)[0]
            if a != b:
                if b != 2 * a or a not in (1, width, 8 * width):
                    return None
                fields.append((off, a))
                covered.update(range(off, off + 8))
        if any(one[i] != two[i] for i in range(len(one)) if i not in covered):
            return None
        made = cls(one, fields, width)
        for n in (3, 37, 1000):
            if made(n) != header(rng.random((n, width))):
                return None
        made.cache.clear()
        return made

    def __call__(self, n: int) -> bytes:
        cached = self.cache.get(n)
        if cached is None:
            buf = bytearray(self.template)
            for off, per_row in self.fields:
                struct.pack_into("<q", buf, off, per_row * n)
            cached = bytes(buf)
            if len(self.cache) < 4096:
                self.cache[n] = cached
        return cached


#: The header template of each row width (None where pyarrow's messages did not fit one).
_TEMPLATES: dict[int, HeaderTemplate | None] = {}


def header_template(width: int, message: Callable[[np.ndarray], bytes]) -> HeaderTemplate | None:
    """The header template of packed batches of ``width`` (made once per width)."""
    if width not in _TEMPLATES:
        # The message depends on the width alone (schema metadata is not part of it).
        _TEMPLATES[width] = HeaderTemplate.make(message, width)
    return _TEMPLATES[width]


def journal_schema(
    layout: PackedLayout, source: dict[str, Any], journal_id: str, keep_info: bool
) -> pa.Schema:
    """The schema of a journal of ``layout``'s rows (an ``info`` column with ``keep_info``),
    its metadata the writer's ``source``, the journal's id and the layout's widths."""
    fields = [pa.field("rows", pa.list_(pa.float64(), layout.width), nullable=False)]
    if keep_info:
        fields.append(pa.field("info", pa.string(), nullable=True))
    widths = {"obs": layout.obs_width, "action": layout.action_width}
    return pa.schema(fields).with_metadata(
        {
            SOURCE_KEY: json.dumps(source).encode(),
            ID_KEY: journal_id.encode(),
            LAYOUT_KEY: json.dumps(widths).encode(),
        }
    )


def batch_message(
    schema: pa.Schema, rows: np.ndarray, info: Sequence[str | None] | None = None
) -> bytes:
    """Packed ``rows`` (and their infos, if the schema keeps them) as one Arrow IPC record
    batch message, built by pyarrow."""
    width = schema.field("rows").type.list_size
    arrays = [pa.FixedSizeListArray.from_arrays(pa.array(rows.reshape(-1)), width)]
    if "info" in schema.names:
        n = rows.shape[0]
        arrays.append(pa.array(info, pa.string()) if info is not None else pa.nulls(n, pa.string()))
    return pa.RecordBatch.from_arrays(arrays, schema=schema).serialize().to_pybytes()


def read_journal(path: Path) -> tuple[list[pa.RecordBatch], pa.Schema | None, dict[str, Any], str]:
    """Every whole batch of a journal (a torn last batch is dropped), its schema, source and id."""
    batches: list[pa.RecordBatch] = []
    source: dict[str, Any] = {}
    journal_id = path.stem
    try:
        reader = pa.ipc.open_stream(pa.memory_map(str(path)))
    except (pa.ArrowInvalid, OSError):
        return batches, None, source, journal_id
    meta = reader.schema.metadata or {}
    source = json.loads(meta.get(SOURCE_KEY, b"{}"))
    journal_id = meta.get(ID_KEY, journal_id.encode()).decode()
    while True:
        try:
            batches.append(reader.read_next_batch())
        except StopIteration:
            break
        except (pa.ArrowInvalid, OSError):  # torn write at a crash
            break
    return batches, reader.schema, source, journal_id
