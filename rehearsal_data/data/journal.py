"""Episode-at-a-time writing with a crash-safe journal.

A Delta commit per episode would be slow (a random Hopper episode lasts ~5 ms; a commit
takes longer) and would leave thousands of tiny versions. Instead, an
:class:`EpisodeWriter` appends each finished episode to a journal file (an Arrow IPC
stream under ``<dataset>/_rehearsal/journal/``) and flushes it to the operating system
before :meth:`EpisodeWriter.add_episode` returns, so a killed process (``kill -9``, an
exception, Ctrl-C) loses at most the episode in progress. The journal is also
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
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from rehearsal_data.data.schema import (
    arrow_schema,
    columns_from_arrow,
    columns_to_batch,
    validate_columns,
)

if TYPE_CHECKING:
    from rehearsal_data.data.store import TransitionStore

__all__ = ["EpisodeWriter", "recover"]

_SOURCE_KEY = b"rehearsal.source"
#: The IPC stream's end marker (continuation token, then a zero length).
_END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"
_ID_KEY = b"rehearsal.journal"


def _journal_dir(store: TransitionStore) -> Path:
    from rehearsal_data.data.store import SIDE_DIR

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
        store: TransitionStore,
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
        self._open_journal()

    # -- the journal file -----------------------------------------------------------------

    def _open_journal(self) -> None:
        directory = _journal_dir(self.store)
        directory.mkdir(parents=True, exist_ok=True)
        self.journal_id = uuid.uuid4().hex
        self.journal_path = directory / f"{self.journal_id}.arrows"
        self._file = open(self.journal_path, "wb")  # noqa: SIM115 - lives as long as the writer
        # Held while the writer lives, so recovery never takes a live journal.
        fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        schema = arrow_schema(with_info=True).with_metadata(
            {_SOURCE_KEY: json.dumps(self.source).encode(), _ID_KEY: self.journal_id.encode()}
        )
        # An Arrow IPC stream, byte for byte what ``pa.ipc.new_stream`` writes, but each
        # message goes out in one ``write``: the stream writer on a Python file calls back
        # into Python once per buffer (a dozen per episode), which shows in the recording cost.
        self._file.write(schema.serialize())
        self._stream = schema
        self._sync(force=True)

    def _sync(self, force: bool = False) -> None:
        self._file.flush()
        now = time.monotonic()
        if force or now - self._last_sync >= self.sync_seconds:
            os.fsync(self._file.fileno())
            self._last_sync = now

    def _close_journal(self, remove: bool) -> None:
        if self._stream is not None:
            self._file.write(_END_OF_STREAM)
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
        columns["episode_id"] = np.full(n, self._pending_episodes, dtype=np.int64)
        valid = validate_columns(
            columns,
            self.store.observation_space,
            self.store.action_space,
            where=f"episode {self.recorded_episodes} of {self.source.get('kind')}",
        )
        if not self.keep_info:
            valid.pop("info", None)
        assert self._stream is not None  # open while not closed
        self._file.write(columns_to_batch(valid, "", with_info=True).serialize())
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
        table = _read_journal(self.journal_path)[0]
        version = _commit_table(self.store, table, self.source, self.journal_id)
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


def _read_journal(path: Path) -> tuple[pa.Table, dict[str, Any], str]:
    """Read every whole batch of a journal (a torn last batch is dropped)."""
    batches: list[pa.RecordBatch] = []
    source: dict[str, Any] = {}
    journal_id = path.stem
    try:
        reader = pa.ipc.open_stream(pa.memory_map(str(path)))
    except (pa.ArrowInvalid, OSError):
        return arrow_schema(with_info=True).empty_table(), source, journal_id
    meta = reader.schema.metadata or {}
    source = json.loads(meta.get(_SOURCE_KEY, b"{}"))
    journal_id = meta.get(_ID_KEY, journal_id.encode()).decode()
    while True:
        try:
            batches.append(reader.read_next_batch())
        except StopIteration:
            break
        except (pa.ArrowInvalid, OSError):  # torn write at a crash
            break
    schema = arrow_schema(with_info=True)
    table = (
        pa.Table.from_batches(batches, schema=reader.schema).cast(schema)
        if batches
        else schema.empty_table()
    )
    return table, source, journal_id


def _commit_table(
    store: TransitionStore, table: pa.Table, source: dict[str, Any], journal_id: str
) -> int:
    cols = columns_from_arrow(table.drop_columns(["source"]), store._widths())
    if "info" in cols and all(v is None for v in cols["info"]):
        cols.pop("info")
    cols = {k: (list(v) if k == "info" else v) for k, v in cols.items()}
    return store._commit(cols, source, journal_id=journal_id)


def recover(store: TransitionStore) -> list[int]:
    """Commit journals left by writers that died; returns the versions made.

    A journal still locked by a live writer is left alone.
    """
    directory = _journal_dir(store)
    if not directory.is_dir():
        return []
    versions = []
    done = store.committed_journals()
    for path in sorted(directory.glob("*.arrows"), key=lambda p: p.stat().st_mtime):
        with open(path, "rb") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                continue  # a live writer's
            table, source, journal_id = _read_journal(path)
            if table.num_rows and journal_id not in done:
                versions.append(
                    _commit_table(store, table, {**source, "recovered": True}, journal_id)
                )
        path.unlink()
    return versions
