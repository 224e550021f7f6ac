"""The transition store: an append-only, versioned table of real transitions.

Every transition a user paid for lands here and is never rewritten. The table is a Delta
Lake table (Parquet files plus a commit log) at a directory of its own:

- every append is one atomic Delta commit, and its version number is the dataset's
  version (version 0 is the empty table made by :meth:`TransitionStore.create`);
- a crash in the middle of an append leaves the previous version intact and readable,
  because a Delta commit becomes visible only when its log entry is written;
- every version stays readable (``PATH@VERSION``), with the source that added it (env,
  policy, seed, Minari id, file, training run) and the time, in the commit's metadata;
- the env id and the spaces live in the table's description, written once at creation.

Writers that produce data an episode at a time (collection on a real env, the trainer's
real phases) use :meth:`TransitionStore.writer`, which makes each finished episode
durable in a journal at once and commits the lot as one version (see
:mod:`rehearsal_data.data.journal`).

One process appends to a dataset at a time (an advisory lock serialises appends made on
one machine, and the creation of a new dataset: two first ingests into one new folder both
land); any number may read.

Every commit records the sha256 and size of its log entry and of the files it added
(:mod:`rehearsal_data.data.integrity`). Opening a dataset checks the log against the
records; reading a version (:meth:`TransitionStore.scan`) and appending to one hash its
files first (each file once per opened store). A damaged file is refused by name
(:class:`~rehearsal_data.data.integrity.CorruptDatasetError`) before anything is read
from it or built on it.

Example:
    >>> store = TransitionStore.create("data/pendulum", env.observation_space,
    ...                                env.action_space, env_id="Pendulum-v1")
    >>> store.append(columns, source={"kind": "file", "path": "log.parquet"})
    1
    >>> TransitionStore.open("data/pendulum").count()
    (200, 1)
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from deltalake import (
    ColumnProperties,
    CommitProperties,
    DeltaTable,
    WriterProperties,
    write_deltalake,
)
from deltalake.exceptions import DeltaError, TableNotFoundError
from gymnasium import spaces

from rehearsal_data.data.integrity import (
    CorruptDatasetError,
    VersionCheck,
    check_files,
    check_log,
    describe_log_error,
    read_records,
    write_record,
)
from rehearsal_data.data.journal import EpisodeWriter
from rehearsal_data.data.journal import recover as recover_journals
from rehearsal_data.data.schema import (
    SIDE_DIR,
    VECTOR_COLUMNS,
    arrow_schema,
    columns_from_arrow,
    columns_to_arrow,
    validate_columns,
)
from rehearsal_data.data.spaces import (
    action_dim,
    check_same_spaces,
    check_supported,
    obs_dim,
    space_from_dict,
    space_to_dict,
)
from rehearsal_data.errors import InputError

__all__ = ["FORMAT", "FORMAT_VERSION", "TransitionStore", "VersionInfo", "parse_ref"]

FORMAT = "rehearsal.transitions"
FORMAT_VERSION = 1
_META_KEY = "rehearsal"


#: Dictionary encoding only where values repeat (the source tag, episode ids, infos): on
#: the float and step columns it is tried and given up per page, and costs ~40% of a
#: small write (a 5,000-row Hopper commit 10.0 -> 5.9 ms CPU, 1.30 -> 1.05 MB; 1M rows
#: 1.11 -> 0.81 s, 211 -> 209 MB).
_DICTIONARY = ColumnProperties(dictionary_enabled=True)
_WRITER_PROPERTIES = WriterProperties(
    default_column_properties=ColumnProperties(dictionary_enabled=False),
    column_properties={"source": _DICTIONARY, "episode_id": _DICTIONARY, "info": _DICTIONARY},
)


@contextmanager
def _lock(path: Path) -> Iterator[None]:
    """The dataset's advisory lock (``PATH/_rehearsal/append.lock``), held exclusively:
    appends and the creation of the table take it, so they never race."""
    side = path / SIDE_DIR
    side.mkdir(parents=True, exist_ok=True)
    with open(side / "append.lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _holds_only_the_lock(path: Path) -> bool:
    """Whether a folder holds nothing but a side folder with the lock file (left by a
    creation that lost the race, or one refused before the table was made)."""
    entries = list(path.iterdir())
    if not entries:
        return True
    if [e.name for e in entries] != [SIDE_DIR] or not entries[0].is_dir():
        return False
    return all(e.name == "append.lock" for e in entries[0].iterdir())


def parse_ref(ref: str | os.PathLike[str]) -> tuple[Path, int | None]:
    """Split ``PATH[@VERSION]`` into the path and the version (None = latest).

    Raises:
        InputError: when the part after ``@`` is not a non-negative integer.
    """
    text = os.fspath(ref)
    if "@" in text:
        head, _, tail = text.rpartition("@")
        if not tail.isdigit():
            raise InputError(
                f"'{text}': the version after '@' must be a whole number, got '{tail}'"
            )
        return Path(head), int(tail)
    return Path(text), None


@dataclass(frozen=True)
class VersionInfo:
    """One commit of a dataset.

    Attributes:
        version: the version number (0 is the empty table made at creation).
        added_transitions: transitions the commit added.
        added_episodes: episodes the commit added.
        transitions: transitions in the dataset at this version.
        episodes: episodes in the dataset at this version.
        source: what the data came from (``kind`` plus kind-specific fields).
        timestamp: commit time, ISO 8601 UTC.
        foreign: committed by another Delta writer (no rehearsal record): its counts are
            unknown (0 here) and rehearsal neither counts nor appends to it.
    """

    version: int
    added_transitions: int
    added_episodes: int
    transitions: int
    episodes: int
    source: dict[str, Any]
    timestamp: str
    foreign: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "added_transitions": self.added_transitions,
            "added_episodes": self.added_episodes,
            "transitions": self.transitions,
            "episodes": self.episodes,
            "source": self.source,
            "time": self.timestamp,
            "foreign": self.foreign,
        }


def source_tag(source: Mapping[str, Any]) -> str:
    """The short string stored in each row's ``source`` column, e.g. ``gym:Hopper-v5``."""
    if "tag" in source:
        return str(source["tag"])
    kind = str(source.get("kind", "unknown"))
    for key in ("env_id", "dataset_id", "path", "run"):
        if key in source:
            return f"{kind}:{source[key]}"
    return kind


class TransitionStore:
    """A versioned, append-only dataset of transitions. Make one with :meth:`create` or :meth:`open`."""

    def __init__(self, path: Path, table: DeltaTable, header: dict[str, Any]) -> None:
        self.path = path
        self._table = table
        self._header = header
        self.observation_space: spaces.Space[Any] = space_from_dict(header["observation_space"])
        self.action_space: spaces.Space[Any] = space_from_dict(header["action_space"])
        self.env_id: str | None = header.get("env_id")
        self.spaces_inferred: bool = bool(header.get("spaces_inferred", False))
        self._history: list[VersionInfo] | None = None
        #: The rehearsal record of versions this object committed (saves reading the log).
        self._known_meta: dict[int, dict[str, Any]] = {}
        #: The integrity records of the versions (:mod:`.integrity`), by version.
        self._records: dict[int, dict[str, Any]] = read_records(path)
        #: Files this object has hashed and found intact (see ``check_files``): a file is
        #: hashed once per opened store, again only if its size or mtime changes.
        self._hashed: set[tuple[str, int, int, int]] = set()
        self._file_lists: dict[int, list[tuple[str, int]]] = {}

    # -- making and opening ---------------------------------------------------------------

    @classmethod
    def create(
        cls,
        path: str | os.PathLike[str],
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        env_id: str | None = None,
        *,
        spaces_inferred: bool = False,
    ) -> TransitionStore:
        """Create an empty dataset (version 0) for data of these spaces.

        Raises:
            InputError: if ``path`` already holds a dataset or other files, or the spaces
                are not supported.
        """
        path = Path(path)
        check_supported(observation_space, action_space)
        cls._check_new_folder(path)
        path.mkdir(parents=True, exist_ok=True)
        with _lock(path):
            cls._check_new_folder(path)  # another process may have made it meanwhile
            return cls._create_locked(
                path, observation_space, action_space, env_id, spaces_inferred
            )

    @classmethod
    def _check_new_folder(cls, path: Path) -> None:
        if cls.exists(path):
            raise InputError(f"{path}: a dataset already exists there")
        if path.exists() and (not path.is_dir() or not _holds_only_the_lock(path)):
            raise InputError(f"{path}: exists and is not empty; give a new folder for the dataset")

    @classmethod
    def _create_locked(
        cls,
        path: Path,
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        env_id: str | None,
        spaces_inferred: bool,
    ) -> TransitionStore:
        header = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "env_id": env_id,
            "observation_space": space_to_dict(observation_space),
            "action_space": space_to_dict(action_space),
            "spaces_inferred": spaces_inferred,
        }
        meta = {
            "source": {"kind": "create"},
            "added_transitions": 0,
            "added_episodes": 0,
            "transitions": 0,
            "episodes": 0,
            "next_episode_id": 0,
        }
        table = DeltaTable.create(
            path,
            arrow_schema(with_info=True),
            description=json.dumps(header),
            # Every version stays readable: deltalake's checkpoints would otherwise delete
            # log entries older than 30 days (the versions' history).
            configuration={"delta.enableExpiredLogCleanup": "false"},
            commit_properties=CommitProperties(custom_metadata={_META_KEY: json.dumps(meta)}),
        )
        write_record(path, 0)
        return cls(path, table, header)

    @staticmethod
    def exists(path: str | os.PathLike[str]) -> bool:
        """Whether ``path`` holds a Delta table (a dataset or, if foreign, something else)."""
        return (Path(path) / "_delta_log").is_dir()

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> TransitionStore:
        """Open an existing dataset.

        Raises:
            InputError: if there is no dataset at ``path``, or it was written by something
                else or by a newer rehearsal.
        """
        path = Path(path)
        if not cls.exists(path):
            raise InputError(
                f"{path}: no dataset there (expected a folder made by 'rehearsal ingest')"
            )
        # The log is checked against the records before Delta reads it: a damaged entry is
        # named, and a vanished newest one is seen (Delta would show the version before).
        check_log(path, read_records(path))
        try:
            try:
                table = DeltaTable(path)
            except TableNotFoundError:
                if not (path / SIDE_DIR / "append.lock").is_file():
                    raise
                # A log folder without its first entry: another process may be making the
                # dataset (under the lock). Wait for it, then look again.
                with _lock(path):
                    table = DeltaTable(path)
        except TableNotFoundError:
            raise InputError(
                f"{path}: no dataset there (expected a folder made by 'rehearsal ingest')"
            ) from None
        except DeltaError as exc:
            raise describe_log_error(path, exc) from None
        try:
            header = json.loads(table.metadata().description or "")
        except json.JSONDecodeError:
            header = {}
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise InputError(f"{path}: a Delta table, but not a rehearsal dataset")
        if int(header.get("format_version", 0)) > FORMAT_VERSION:
            raise InputError(
                f"{path}: dataset format version {header['format_version']} is newer than this "
                f"rehearsal reads ({FORMAT_VERSION}); upgrade rehearsal"
            )
        return cls(path, table, header)

    @classmethod
    def open_or_create(
        cls,
        path: str | os.PathLike[str],
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        env_id: str | None = None,
        *,
        spaces_inferred: bool = False,
        what: str | None = None,
    ) -> TransitionStore:
        """Open the dataset at ``path`` and check it takes these spaces, or create it.

        Two processes doing this at once on a new folder make one dataset: the second
        waits for the first's creation and opens it.

        Args:
            what: names the new data in a message on differing spaces (default the env id).

        Raises:
            InputError: if the existing dataset's spaces differ from the given ones.
        """
        path = Path(path)
        if not cls.exists(path):
            check_supported(observation_space, action_space)
            try:
                cls._check_new_folder(path)
            except InputError:
                # Another process may have made the dataset since the check above: then
                # it is opened below. Anything else in the folder is refused.
                if not cls.exists(path):
                    raise
            path.mkdir(parents=True, exist_ok=True)
            with _lock(path):
                if not cls.exists(path):
                    cls._check_new_folder(path)
                    return cls._create_locked(
                        path, observation_space, action_space, env_id, spaces_inferred
                    )
        store = cls.open(path)
        store.check_spaces(observation_space, action_space, what=what or env_id or "the new data")
        return store

    def check_spaces(
        self, observation_space: spaces.Space[Any], action_space: spaces.Space[Any], what: str
    ) -> None:
        """Refuse data whose spaces differ from the dataset's, naming both."""
        check_same_spaces(
            (self.observation_space, self.action_space),
            (observation_space, action_space),
            lambda name, mine, theirs: (
                f"{self.path}: {what} has {name} space {theirs}, the dataset has {mine}"
            ),
        )

    # -- versions -------------------------------------------------------------------------

    @property
    def version(self) -> int:
        """The latest version."""
        return int(self._table.version())

    def history(self) -> list[VersionInfo]:
        """Every version, oldest first."""
        if self._history is None:
            infos = []
            for entry in self._table.history():
                foreign = _META_KEY not in entry
                meta: dict[str, Any] = (
                    {"source": {"kind": "other writer", "operation": entry.get("operation")}}
                    if foreign
                    else json.loads(entry[_META_KEY])
                )
                infos.append(
                    VersionInfo(
                        version=int(entry["version"]),
                        added_transitions=int(meta.get("added_transitions", 0)),
                        added_episodes=int(meta.get("added_episodes", 0)),
                        transitions=int(meta.get("transitions", 0)),
                        episodes=int(meta.get("episodes", 0)),
                        source=dict(meta.get("source", {})),
                        timestamp=datetime.fromtimestamp(entry["timestamp"] / 1000, UTC).isoformat(
                            timespec="seconds"
                        ),
                        foreign=foreign,
                    )
                )
            self._history = sorted(infos, key=lambda v: v.version)
        return self._history

    def _meta(self, version: int) -> dict[str, Any]:
        known = self._known_meta.get(version)
        if known is not None:  # written by this object: a version's record never changes
            return dict(known)
        for entry in self._table.history(limit=max(1, self.version - version + 1)):
            if int(entry["version"]) == version:
                if _META_KEY not in entry:
                    # Committed by another Delta writer: its counts and episode ids are
                    # unknown, so building on it would renumber episodes from 0 again.
                    raise InputError(
                        f"{self.path}: version {version} was not written by rehearsal (its "
                        "commit has no rehearsal record); rehearsal neither counts nor "
                        "appends to it: write with rehearsal only, and read the versions "
                        "before it as PATH@VERSION"
                    )
                return json.loads(entry[_META_KEY])
        raise InputError(f"{self.path}: version {version} has no rehearsal record")

    def resolve(self, version: int | None) -> int:
        """The given version, checked to exist, or the latest.

        Raises:
            InputError: for a version that does not exist.
        """
        latest = self.version
        if version is None:
            return latest
        if not 0 <= version <= latest:
            raise InputError(f"{self.path}: unknown version {version}; versions are 0..{latest}")
        return version

    def count(self, version: int | None = None) -> tuple[int, int]:
        """(transitions, episodes) in the dataset at ``version`` (default latest)."""
        meta = self._meta(self.resolve(version))
        return int(meta.get("transitions", 0)), int(meta.get("episodes", 0))

    def fingerprint(self, version: int | None = None) -> str:
        """A stable identifier of the data at ``version``.

        The table's id, the version, and a digest of the names of the version's Parquet
        files. The store is append-only, so within one table the version alone would
        identify the content; but a copied dataset (``cp -r``, as the shipped ones are
        used) keeps its table id, and two copies appended to separately reach the same
        version with different rows. Every append writes files with fresh unique names,
        so the file names tell such forks apart.
        """
        resolved = self.resolve(version)
        names = sorted(Path(name).name for name, _ in self._files(resolved))
        digest = hashlib.sha256("\n".join(names).encode()).hexdigest()[:16]
        return f"{self._table.metadata().id}@{resolved}:{digest}"

    # -- writing --------------------------------------------------------------------------

    def append(self, columns: Mapping[str, Any] | pa.Table, source: Mapping[str, Any]) -> int:
        """Validate transitions and commit them as one new version.

        Episode ids in the input only group rows; the store gives each input episode a new
        id after the dataset's last one (in order of first appearance), and stores rows
        grouped by episode, in input order within each.

        Args:
            columns: the required columns (:data:`rehearsal_data.data.schema.REQUIRED_COLUMNS`)
                as array-likes, or a pyarrow table of them.
            source: what the data came from; needs ``kind``; recorded with the version.

        Returns:
            The new version number.

        Raises:
            InputError: if the data does not fit the dataset's spaces (nothing is written).
        """
        if isinstance(columns, pa.Table):
            columns = columns_from_arrow(columns, self.vector_widths())
        valid = validate_columns(
            columns,
            self.observation_space,
            self.action_space,
            where=str(source.get("path", source_tag(source))),
        )
        return self.commit_validated(valid, dict(source))

    def commit_validated(
        self, valid: dict[str, Any], source: dict[str, Any], journal_id: str | None = None
    ) -> int:
        """Commit columns already checked, as one version: what :meth:`append` does after
        :func:`~rehearsal_data.data.schema.validate_columns`, and what a writer's journal
        (:mod:`.journal`) does with its episodes.

        Episode ids are renumbered after the dataset's last one, under the append lock.

        Args:
            valid: columns as ``validate_columns`` returns them.
            source: recorded with the version (needs ``kind``).
            journal_id: the journal the rows come from, recorded so that recovering it
                again commits nothing (:meth:`committed_journals`).

        Returns:
            The new version number.
        """
        order, new_ids, n_episodes = _group_by_episode(valid["episode_id"])
        with _lock(self.path):
            # Re-read the log under the lock: another writer may have committed meanwhile.
            self._refresh()
            # Never build on a damaged version.
            self.ensure_intact(self.version)
            prev = self._meta(self.version)
            base = int(prev.get("next_episode_id", 0))
            if order is None:  # already grouped (a journal's episodes): no reordered copy
                rows = dict(valid)
            else:
                rows = {
                    k: (v[order] if isinstance(v, np.ndarray) else [v[i] for i in order])
                    for k, v in valid.items()
                }
            rows["episode_id"] = new_ids + base
            table = columns_to_arrow(rows, source_tag(source), with_info=True)
            meta = {
                "source": source,
                "added_transitions": int(table.num_rows),
                "added_episodes": n_episodes,
                "transitions": int(prev.get("transitions", 0)) + int(table.num_rows),
                "episodes": int(prev.get("episodes", 0)) + n_episodes,
                "next_episode_id": base + n_episodes,
            }
            if journal_id is not None:
                meta["journal"] = journal_id
            write_deltalake(
                self._table,
                table,
                mode="append",
                writer_properties=_WRITER_PROPERTIES,
                commit_properties=CommitProperties(custom_metadata={_META_KEY: json.dumps(meta)}),
            )
            # Writing through the table object moves it to the new version (no reopen).
            self._table.update_incremental()
            self._history = None
            version = self.version
            self._records[version] = write_record(self.path, version)
            self._known_meta[version] = json.loads(json.dumps(meta))
            return version

    def _refresh(self) -> None:
        """Catch up with commits made since this object read the log (by other writers):
        their records, checked log entries, and the table's new versions (an incremental
        update reads only the new log entries; a reopen reads all)."""
        self._records = read_records(self.path)
        check_log(self.path, self._records)
        try:
            self._table.update_incremental()
        except DeltaError as exc:
            raise describe_log_error(self.path, exc) from None
        self._history = None

    def committed_journals(self, last: int = 50) -> set[str]:
        """Journal ids committed by the last ``last`` versions (to make recovery idempotent),
        read from the log as it is now."""
        self._refresh()
        ids = set()
        for entry in self._table.history(limit=last):
            meta = json.loads(entry.get(_META_KEY, "{}"))
            if "journal" in meta:
                ids.add(meta["journal"])
        return ids

    def writer(
        self, source: Mapping[str, Any], *, sync_seconds: float = 1.0, keep_info: bool = False
    ) -> EpisodeWriter:
        """A writer that makes each finished episode durable at once and commits on close.

        Episodes left in journals by a writer that crashed are committed first (their
        version's source says ``"recovered": true``). A damaged dataset is refused first,
        before anything is recorded for it.
        """
        self.ensure_intact()
        recover_journals(self)
        return EpisodeWriter(self, dict(source), sync_seconds=sync_seconds, keep_info=keep_info)

    def recover(self) -> list[int]:
        """Commit the episodes of crashed writers' journals; returns the new versions."""
        return recover_journals(self)

    # -- reading --------------------------------------------------------------------------

    def vector_widths(self) -> dict[str, int]:
        """The width of each vector column (``obs``, ``next_obs``, ``action``): what
        :func:`~rehearsal_data.data.schema.columns_from_arrow` takes to read a scan's batches."""
        d_obs, d_act = obs_dim(self.observation_space), action_dim(self.action_space)
        return {"obs": d_obs, "next_obs": d_obs, "action": d_act}

    def files(self, version: int | None = None) -> list[Path]:
        """The absolute paths of the Parquet files holding ``version`` (default latest), in
        dataset order: what another reader (DuckDB, Arrow, Spark) reads for that version.

        Nothing is checked here; :func:`rehearsal_data.data.readers.version_files` checks
        the files against their commits first.

        Raises:
            InputError: for a version that does not exist.
        """
        root = self.path.absolute()
        return [root / name for name, _ in self._files(self.resolve(version))]

    def _files(self, version: int) -> list[tuple[str, int]]:
        """The version's Parquet files (name in the folder, size per the log), in dataset
        order (by episode id, then step). A version never changes: kept once read."""
        known = self._file_lists.get(version)
        if known is not None:
            return known
        try:
            table = DeltaTable(self.path, version=version)
        except DeltaError as exc:
            raise describe_log_error(self.path, exc) from None
        actions = pa.table(table.get_add_actions(flatten=True))
        if actions.num_rows == 0:
            return []
        keys = zip(
            actions.column("min.episode_id").to_pylist(),
            actions.column("max.episode_id").to_pylist(),
            actions.column("min.step").to_pylist(),
            actions.column("path").to_pylist(),
            actions.column("size_bytes").to_pylist(),
            strict=True,
        )
        self._file_lists[version] = [(str(p), int(size)) for *_, p, size in sorted(keys)]
        return self._file_lists[version]

    # -- integrity ------------------------------------------------------------------------

    def verify(self, version: int | None = None, *, digests: bool = True) -> VersionCheck:
        """Check the files of ``version`` (default latest) against the commits' records.

        The store is append-only, so the latest version's files are every version's. Each
        file must be there at the size its commit wrote; with ``digests``, a recorded
        file's sha256 must match too (~0.25 s per 1M Hopper transitions; a file this
        object found intact is not hashed again while its size and mtime stay the same);
        without, and for files written before records existed, its Parquet footer must read.

        Returns:
            The report (``problems`` is empty when the version is intact).
        """
        resolved = self.resolve(version)
        return check_files(
            self.path,
            resolved,
            self._files(resolved),
            self._records,
            digests=digests,
            hashed=self._hashed,
        )

    @property
    def records(self) -> dict[int, dict[str, Any]]:
        """The versions' integrity records (:mod:`.integrity`), by version; a version
        written before records existed has none."""
        return dict(self._records)

    def ensure_intact(self, version: int | None = None, *, digests: bool = True) -> VersionCheck:
        """:meth:`verify`, raising on the first problem.

        Raises:
            CorruptDatasetError: a file of the version is missing, truncated or altered.
        """
        report = self.verify(version, digests=digests)
        if report.problems:
            raise CorruptDatasetError(
                f"{report.problems[0]}; {self.path}@{report.version} is damaged "
                "(rehearsal datasets verify lists every problem)"
            )
        return report

    def scan(
        self,
        version: int | None = None,
        columns: Sequence[str] | None = None,
        batch_size: int = 65_536,
    ) -> Iterator[pa.RecordBatch]:
        """Stream the rows of ``version`` in dataset order, in batches.

        Vector columns come back as ``fixed_size_list<float64>[width]``.

        Args:
            version: the version to read (default latest).
            columns: the columns to read (default all).
            batch_size: rows per batch, at most.

        Raises:
            CorruptDatasetError: at the call, before any batch: a file of the version is
                missing, or differs from what its commit wrote (every file is hashed).
        """
        resolved = self.resolve(version)
        files = [str(self.path / name) for name, _ in self._files(resolved)]
        self.ensure_intact(resolved)
        schema = arrow_schema(with_info=True)
        names = list(columns) if columns else schema.names
        unknown = [n for n in names if n not in schema.names]
        if unknown:
            raise ValueError(f"unknown column(s) {unknown}; the store has {schema.names}")
        widths = self.vector_widths()
        types = {
            n: pa.list_(pa.float64(), widths[n]) if n in VECTOR_COLUMNS else schema.field(n).type
            for n in names
        }
        out_schema = pa.schema([pa.field(n, types[n]) for n in names])
        return self._batches(files, names, types, out_schema, batch_size)

    @staticmethod
    def _batches(
        files: list[str],
        names: list[str],
        types: dict[str, pa.DataType],
        out_schema: pa.Schema,
        batch_size: int,
    ) -> Iterator[pa.RecordBatch]:
        # One file at a time, in dataset order, through ParquetFile.iter_batches: it reads
        # a row group as it is consumed. pyarrow.dataset read far ahead of a slow consumer
        # (~0.8 GB held while exporting 3M+ rows, whatever its readahead settings).
        for path in files:
            with pq.ParquetFile(path) as pf:
                present = [n for n in names if n in pf.schema_arrow.names]
                for batch in pf.iter_batches(batch_size=batch_size, columns=present):
                    if batch.num_rows == 0:
                        continue
                    arrays = []
                    for name in names:
                        if name in present:
                            col = batch.column(name)
                            if col.type != types[name]:
                                col = col.cast(types[name])
                        else:  # a file written before the column existed (``info``)
                            col = pa.nulls(batch.num_rows, types[name])
                        arrays.append(col)
                    yield pa.RecordBatch.from_arrays(arrays, schema=out_schema)

    def read_numpy(
        self, version: int | None = None, columns: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]:
        """All rows of ``version`` as numpy arrays (``obs``: (n, obs_dim) float64, ...).

        For data larger than memory, use :meth:`scan`.
        """
        names = list(columns) if columns else arrow_schema(with_info=True).names
        widths = self.vector_widths()
        parts = [columns_from_arrow(b, widths) for b in self.scan(version, names)]
        if not parts:
            empty: dict[str, np.ndarray] = {}
            for name in names:
                if name in VECTOR_COLUMNS:
                    empty[name] = np.zeros((0, widths[name]))
                elif name in ("source", "info"):
                    empty[name] = np.zeros(0, dtype=object)
                else:
                    field = arrow_schema(with_info=True).field(name)
                    empty[name] = np.zeros(0, dtype=field.type.to_pandas_dtype())
            return empty
        return {name: np.concatenate([p[name] for p in parts]) for name in names}

    def __repr__(self) -> str:
        return f"TransitionStore({str(self.path)!r}, version={self.version})"


def _group_by_episode(episode_id: np.ndarray) -> tuple[np.ndarray | None, np.ndarray, int]:
    """Row order grouping rows by episode (first appearance; stable within) and 0-based new ids.

    The order is None when the rows are grouped already (ids never decrease), as a
    journal's are.
    """
    if episode_id.shape[0] and bool((episode_id[1:] >= episode_id[:-1]).all()):
        starts = np.empty(episode_id.shape[0], dtype=bool)
        starts[0] = True
        np.not_equal(episode_id[1:], episode_id[:-1], out=starts[1:])
        dense = np.cumsum(starts, dtype=np.int64) - 1
        return None, dense, int(dense[-1]) + 1
    _, first, inverse = np.unique(episode_id, return_index=True, return_inverse=True)
    rank_of_unique = np.argsort(np.argsort(first))  # rank by first appearance
    dense = rank_of_unique[inverse]
    order = np.argsort(dense, kind="stable")
    return order, dense[order].astype(np.int64), int(first.shape[0])
