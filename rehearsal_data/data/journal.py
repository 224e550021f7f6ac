"""Episode-at-a-time writing with a crash-safe journal.

A Delta commit per episode would be slow (a random Hopper episode lasts ~5 ms; a commit
takes longer) and would leave thousands of tiny versions. Instead, an
:class:`EpisodeWriter` appends each finished episode to a journal file (an Arrow IPC
stream under ``<dataset>/_rehearsal/journal/``) and flushes it to the operating system
before :meth:`EpisodeWriter.add_episode` returns, so a killed process (``kill -9``, an
exception, Ctrl-C) loses at most the episode in progress.

The journal holds each episode *packed*: one record batch per episode with a single
``rows`` column, ``fixed_size_list<float64>[W]``, one row per transition laid out as
:data:`PACKED_HEAD` then ``obs``, ``action``, ``next_obs`` (plus an ``info`` string column
when infos are kept). That is one numpy matrix per episode, checked against the spaces
in a handful of numpy calls and written as one Arrow message; the store's columns
(list arrays, episode ids, the source tag) are built once per commit instead of per
episode, where they cost several times the recording of the steps themselves. Journals
in the earlier layout (the store's own columns per batch) are still read and recovered
(the file format, and writing a batch without pyarrow: :mod:`.journal_format`). The journal is also
``fsync``-ed at most every ``sync_seconds`` (and at every commit), which bounds what a
power cut can take. :meth:`EpisodeWriter.commit` turns the journal into one dataset
version and starts a new journal.

A journal whose writer died is committed by the next :func:`recover` (called by every
new writer): the version's source is the dead writer's, marked ``"recovered": true``.
Recovery is idempotent: a journal whose commit landed but whose file was not yet removed
is recognised by its id in the commit log and only removed.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pyarrow as pa
from gymnasium import spaces

from rehearsal_data.data.journal_format import (
    END_OF_STREAM,
    LAYOUT_KEY,
    PACKED_HEAD,
    PackedLayout,
    batch_message,
    header_template,
    journal_schema,
    read_journal,
)
from rehearsal_data.data.schema import (
    SIDE_DIR,
    arrow_schema,
    columns_from_arrow,
    validate_columns,
)
from rehearsal_data.errors import InputError
from rehearsal_data.killpoints import kill_point

__all__ = ["PACKED_HEAD", "EpisodeWriter", "JournalTarget", "PackedLayout", "recover"]


class JournalTarget(Protocol):
    """What the journal needs of a dataset (a :class:`~.store.TransitionStore` is one).

    The journal writes through this and never imports the store, which imports it.
    """

    @property
    def path(self) -> Path:
        """The dataset's folder (journals live under ``PATH/_rehearsal/journal``)."""
        ...

    @property
    def observation_space(self) -> spaces.Space[Any]: ...

    @property
    def action_space(self) -> spaces.Space[Any]: ...

    def vector_widths(self) -> dict[str, int]:
        """The widths of ``obs``, ``next_obs`` and ``action``."""
        ...

    def check_spaces(
        self, observation_space: spaces.Space[Any], action_space: spaces.Space[Any], what: str
    ) -> None:
        """Refuse data of other spaces than the dataset's (what a recorder checks first)."""
        ...

    def committed_journals(self, last: int = 50) -> set[str]:
        """Ids of the journals the last ``last`` versions committed."""
        ...

    def commit_validated(
        self, valid: dict[str, Any], source: dict[str, Any], journal_id: str | None = None
    ) -> int:
        """Commit columns :func:`~.schema.validate_columns` has checked, as one version."""
        ...


def _journal_dir(store: JournalTarget) -> Path:
    return store.path / SIDE_DIR / "journal"


class EpisodeWriter:
    """Durable per-episode writer for one source; use as a context manager.

    Args:
        store: the dataset to write to.
        source: what the data comes from (recorded with every version it commits).
        sync_seconds: fsync the journal at most this often (0 = after every episode).
        keep_info: whether episodes may carry an ``info`` column (JSON per step).

    Example:
        >>> with store.writer({"kind": "gym", "env_id": "Pendulum-v1"}) as w:
        ...     w.add_episode(columns)  # durable when this returns
        ...     version = w.commit()    # one new dataset version
    """

    def __init__(
        self,
        store: JournalTarget,
        source: dict[str, Any],
        *,
        sync_seconds: float = 1.0,
        keep_info: bool = False,
    ) -> None:
        self.store = store
        self.source = source
        self.sync_seconds = sync_seconds
        self.keep_info = keep_info
        self.recorded_transitions = 0  # durable in the journal or committed, in total
        self.recorded_episodes = 0
        self.committed_versions: list[int] = []
        self._pending_transitions = 0
        self._pending_episodes = 0
        self._file: Any = None
        # The journal's schema while its stream is open (None once closed).
        self._stream: pa.Schema | None = None
        self._last_sync = 0.0
        self._closed = False
        self._on_close: list[Callable[[], object]] = []
        self.layout = PackedLayout(store.observation_space, store.action_space)
        self._where_kind = source.get("kind")
        self._open_journal()

    # -- the journal file -----------------------------------------------------------------

    def _open_journal(self) -> None:
        directory = _journal_dir(self.store)
        directory.mkdir(parents=True, exist_ok=True)
        self.journal_id = uuid.uuid4().hex
        self.journal_path = directory / f"{self.journal_id}.arrows"
        # Made under another name and locked before it gets its own: recovery (which
        # looks for "*.arrows") never sees a live journal unlocked.
        making = directory / f".{self.journal_id}.arrows.new"
        self._file = open(making, "wb")  # noqa: SIM115 - lives as long as the writer
        # Held while the writer lives, so recovery never takes a live journal.
        fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.replace(making, self.journal_path)
        schema = journal_schema(self.layout, self.source, self.journal_id, self.keep_info)
        # An Arrow IPC stream, byte for byte what ``pa.ipc.new_stream`` writes, but each
        # message goes out in one ``write``: the stream writer on a Python file calls back
        # into Python once per buffer (a dozen per episode), which shows in the recording cost.
        self._file.write(schema.serialize())
        self._stream = schema
        self._header = None if self.keep_info else header_template(self.layout.width, self._message)
        # Handed to the OS, not fsync-ed: the file holds no episode yet, so a power cut
        # now loses nothing; the next fsync is due ``sync_seconds`` from here, as before.
        self._file.flush()
        self._last_sync = time.monotonic()

    def _sync(self, force: bool = False) -> None:
        self._file.flush()
        now = time.monotonic()
        if force or now - self._last_sync >= self.sync_seconds:
            os.fsync(self._file.fileno())
            self._last_sync = now

    def _close_journal(self, remove: bool) -> None:
        if self._stream is not None:
            self._file.write(END_OF_STREAM)
            self._stream = None
        if self._file is not None:
            self._file.close()
            self._file = None
        if remove:
            with contextlib.suppress(FileNotFoundError):
                self.journal_path.unlink()

    # -- public API -----------------------------------------------------------------------

    @property
    def pending_transitions(self) -> int:
        """Transitions durable in the journal but not yet committed as a version."""
        return self._pending_transitions

    def describe_kept(self) -> str:
        """What this writer kept so far, for the message of a recording that failed."""
        if self.committed_versions:
            return (
                f"the {self.recorded_transitions} transitions recorded before it are committed "
                f"as version {self.committed_versions[-1]}"
            )
        if self.pending_transitions:
            return (
                f"the {self.pending_transitions} transitions recorded before it are kept in the "
                "dataset's journal and committed by the next ingest"
            )
        return "no transition was recorded"

    def add_episode(self, columns: Mapping[str, Any]) -> int:
        """Validate one episode (or a piece of one) and make it durable.

        Args:
            columns: the episode's rows (``episode_id`` may be omitted: each call is one
                episode); see :func:`rehearsal_data.data.schema.validate_columns`.

        Returns:
            The number of transitions written.

        Raises:
            InputError: if the rows do not fit the dataset's spaces (nothing is written).
        """
        if self._closed:
            raise RuntimeError("this EpisodeWriter is closed")
        columns = dict(columns)
        n = len(columns["reward"])
        columns["episode_id"] = np.zeros(n, dtype=np.int64)
        valid = validate_columns(
            columns, self.store.observation_space, self.store.action_space, where=self._where()
        )
        return self._write(self.layout.pack(valid), valid.get("info"))

    def add_packed(self, rows: np.ndarray, info: Sequence[str | None] | None = None) -> int:
        """:meth:`add_episode` for rows already packed as :attr:`layout` lays them out.

        What the :class:`~rehearsal_data.data.recorder.Recorder` calls: the same checks as
        :func:`~rehearsal_data.data.schema.validate_columns`, in a few whole-matrix
        comparisons (a refused episode is then checked column by column, for the message).

        Args:
            rows: (n, layout.width) float64, C-contiguous; one episode, steps rising.
            info: n JSON strings (or None each) when the writer keeps infos.

        Raises:
            InputError: if the rows do not fit the dataset's spaces (nothing is written).
        """
        if self._closed:
            raise RuntimeError("this EpisodeWriter is closed")
        layout = self.layout
        if rows.ndim != 2 or rows.shape[1] != layout.width or rows.shape[0] == 0:
            raise InputError(
                f"{self._where()}: expected packed rows of shape (n >= 1, {layout.width}), "
                f"got {rows.shape}"
            )
        if rows.dtype != np.float64 or not rows.flags.c_contiguous:
            rows = np.ascontiguousarray(rows, dtype=np.float64)
        if not layout.ok(rows):
            columns = {**layout.columns(rows), "episode_id": np.zeros(len(rows), np.int64)}
            validate_columns(  # raises the precise message
                columns, self.store.observation_space, self.store.action_space, self._where()
            )
            raise InputError(
                f"{self._where()}: packed rows need whole-number steps, rising, and 0/1 flags"
            )
        if info is not None and len(info) != rows.shape[0]:
            raise InputError(
                f"{self._where()}: 'info' has {len(info)} rows, the episode has {rows.shape[0]}"
            )
        return self._write(rows, info)

    def _where(self) -> str:
        return f"episode {self.recorded_episodes} of {self._where_kind}"

    def _message(self, rows: np.ndarray, info: Sequence[str | None] | None = None) -> bytes:
        """The packed rows as one Arrow IPC record batch message, built by pyarrow."""
        assert self._stream is not None
        return batch_message(self._stream, rows, info)

    def _write(self, rows: np.ndarray, info: Sequence[str | None] | None) -> int:
        assert self._stream is not None  # open while not closed
        n = rows.shape[0]
        if self._header is not None:
            # The message is its metadata (only lengths and offsets, see HeaderTemplate)
            # and then the rows' bytes as they are: no pyarrow call per episode.
            self._file.write(self._header(n))
            self._file.write(rows.data)
        else:
            self._file.write(self._message(rows, info))
        self._sync()
        self._pending_transitions += n
        self._pending_episodes += 1
        self.recorded_transitions += n
        self.recorded_episodes += 1
        return n

    def commit(self) -> int | None:
        """Commit the journal's episodes as one dataset version; None if there were none."""
        if self._pending_transitions == 0:
            return None
        self._sync(force=True)
        batches, schema, _, _ = read_journal(self.journal_path)
        assert schema is not None  # written and synced by this writer
        version = _commit_journal(self.store, batches, schema, self.source, self.journal_id)
        kill_point("journal-commit")
        self._close_journal(remove=True)
        self._pending_transitions = self._pending_episodes = 0
        self.committed_versions.append(version)
        if not self._closed:
            self._open_journal()
        return version

    def on_close(self, callback: Callable[[], object]) -> None:
        """Call ``callback`` before the final commit (recorders flush their cut episodes)."""
        self._on_close.append(callback)

    def close(self) -> int | None:
        """Commit what is pending and release the journal. Returns the last new version.

        Recorders attached to this writer first record the episode they have in progress,
        cut where it stands.
        """
        if self._closed:
            return None
        try:
            for callback in self._on_close:
                callback()
        finally:
            # Whatever a callback raised, the episodes already durable are committed.
            self._closed = True
            version = self.commit()
            self._close_journal(remove=True)
        return version

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        # Finished episodes are real data the user paid for: commit them even when the
        # block failed.
        self.close()


def _journal_columns(
    store: JournalTarget, batches: list[pa.RecordBatch], schema: pa.Schema
) -> dict[str, Any]:
    """The store's columns of a journal's batches (one episode per batch when packed)."""
    if LAYOUT_KEY not in (schema.metadata or {}):  # the earlier layout: the store's columns
        table = pa.Table.from_batches(batches, schema=schema).cast(arrow_schema(with_info=True))
        cols: dict[str, Any] = columns_from_arrow(
            table.drop_columns(["source"]), store.vector_widths()
        )
        if "info" in cols:
            cols["info"] = list(cols["info"])
        return cols
    layout = PackedLayout(store.observation_space, store.action_space)
    widths = json.loads(schema.metadata[LAYOUT_KEY])
    if (widths["obs"], widths["action"]) != (layout.obs_width, layout.action_width):
        raise InputError(
            f"{store.path}: a journal of obs width {widths['obs']} and action width "
            f"{widths['action']} does not fit the dataset's spaces"
        )
    lengths = np.array([b.num_rows for b in batches], dtype=np.int64)
    packed = pa.Table.from_batches(batches, schema=schema).column("rows").combine_chunks()
    rows = packed.flatten().to_numpy().reshape(-1, layout.width)
    cols = layout.columns(rows)
    cols["episode_id"] = np.repeat(np.arange(len(batches), dtype=np.int64), lengths)
    if "info" in schema.names:
        cols["info"] = [v for b in batches for v in b.column("info").to_pylist()]
    return cols


def _commit_journal(
    store: JournalTarget,
    batches: list[pa.RecordBatch],
    schema: pa.Schema,
    source: dict[str, Any],
    journal_id: str,
) -> int:
    cols = _journal_columns(store, batches, schema)
    if "info" in cols and all(v is None for v in cols["info"]):
        cols.pop("info")
    return store.commit_validated(cols, source, journal_id=journal_id)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except FileNotFoundError:  # committed and removed by its writer since the listing
        return 0.0


def recover(store: JournalTarget) -> list[int]:
    """Commit journals left by writers that died; returns the versions made.

    A journal still locked by a live writer is left alone.
    """
    directory = _journal_dir(store)
    if not directory.is_dir():
        return []
    versions = []
    for path in sorted(directory.glob("*.arrows"), key=_mtime):
        try:
            fh = open(path, "rb")  # noqa: SIM115 - closed below
        except FileNotFoundError:
            continue  # committed and removed by its writer meanwhile
        with fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                continue  # a live writer's
            # Read only now, under the journal's lock: its writer may have committed it
            # (and let go of it) since this recovery began.
            done = store.committed_journals()
            batches, schema, source, journal_id = read_journal(path)
            rows = sum(b.num_rows for b in batches)
            if schema is not None and rows and journal_id not in done:
                versions.append(
                    _commit_journal(
                        store, batches, schema, {**source, "recovered": True}, journal_id
                    )
                )
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
    return versions
