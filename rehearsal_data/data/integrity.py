"""A dataset's integrity: what each commit records, and how a version is checked.

Delta Lake's log says which Parquet files make a version and how long each is, but not
what they hold: one flipped byte in a part file reads back as a changed number, and a
deleted newest log entry makes the dataset look one version older. So after every commit
the store writes a *record* into its side folder, ``_rehearsal/versions/<version>.json``:

- the version number (the side folder thus knows the newest version it committed, and a
  vanished log entry is seen);
- the size and sha256 of the commit's log entry, ``_delta_log/<version>.json`` (the log
  holds the spaces, the counts and each version's source);
- the size and sha256 of every Parquet file the commit added.

Checks (:func:`check_log`, :func:`check_files`) compare the files on disk with the
records and name the first file that differs. A dataset, or a version, written before
records existed (or by another Delta writer) has none: it is *unverified*; its files are
still checked against the sizes in the log and for a readable Parquet footer.

A record is written right after its commit (write to a temporary name, ``fsync``,
rename), so a process killed between the two (a few milliseconds) leaves that one
version unverified, never wrongly refused.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from rehearsal_data.data.schema import SIDE_DIR
from rehearsal_data.errors import InputError

__all__ = [
    "RECORD_FORMAT",
    "CorruptDatasetError",
    "VersionCheck",
    "added_files",
    "check_files",
    "check_log",
    "describe_log_error",
    "log_entry",
    "read_records",
    "sha256_file",
    "write_record",
]

RECORD_FORMAT = "rehearsal.version"
LOG_DIR = "_delta_log"


class CorruptDatasetError(InputError):
    """A dataset's file differs from what its commit recorded, or is missing or unreadable.

    An :class:`~rehearsal_data.errors.InputError` (the CLI exits 2): the data given is
    not what it should be, and nothing is read from it or built on it.
    """


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file, read in chunks (~0.25 s per 200 MB on one core)."""
    with path.open("rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def log_entry(path: Path, version: int) -> Path:
    """The Delta log entry of ``version`` in the dataset at ``path``."""
    return path / LOG_DIR / f"{version:020d}.json"


def _records_dir(path: Path) -> Path:
    return path / SIDE_DIR / "versions"


def _file_entry(file: Path) -> dict[str, Any]:
    return {"size": file.stat().st_size, "sha256": sha256_file(file)}


def added_files(path: Path, version: int) -> list[str]:
    """The data files ``version``'s log entry adds (names in the dataset's folder).

    Raises:
        CorruptDatasetError: the entry is missing or does not parse.
    """
    entry = log_entry(path, version)
    names = []
    try:
        for line in entry.read_text().splitlines():
            action = json.loads(line) if line.strip() else {}
            if isinstance(action, dict) and isinstance(action.get("add"), dict):
                names.append(str(action["add"]["path"]))
    except FileNotFoundError:
        raise CorruptDatasetError(
            f"{entry}: missing (the log entry of version {version})"
        ) from None
    except (OSError, UnicodeDecodeError, ValueError, KeyError):
        raise CorruptDatasetError(f"{entry}: not a readable Delta log entry") from None
    return names


def write_record(path: Path, version: int) -> dict[str, Any]:
    """Record ``version``'s log entry and the files it added; returns the record.

    Called by the store, under its append lock, right after the commit landed.
    """
    entry = log_entry(path, version)
    files = {name: _file_entry(path / name) for name in added_files(path, version)}
    record = {
        "format": RECORD_FORMAT,
        "version": version,
        "log": {"name": f"{LOG_DIR}/{entry.name}", **_file_entry(entry)},
        "files": files,
    }
    directory = _records_dir(path)
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / f"{version:020d}.json"
    tmp = directory / f".{final.name}.{os.getpid()}.tmp"
    with tmp.open("w") as fh:
        fh.write(json.dumps(record, sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    return record


def read_records(path: Path) -> dict[int, dict[str, Any]]:
    """Every version's record, by version (empty for a dataset written before records).

    Raises:
        CorruptDatasetError: a record that does not parse (named).
    """
    directory = _records_dir(path)
    if not directory.is_dir():
        return {}
    records: dict[int, dict[str, Any]] = {}
    for file in sorted(directory.glob("*.json")):
        try:
            record = json.loads(file.read_text())
            version = int(record["version"])
            ok = (
                record.get("format") == RECORD_FORMAT
                and file.stem == f"{version:020d}"
                and isinstance(record["files"], dict)
                and {"size", "sha256"} <= set(record["log"])
            )
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
            ok = False
        if not ok:
            raise CorruptDatasetError(
                f"{file}: not a readable integrity record (the dataset's side metadata is damaged)"
            )
        records[version] = record
    return records


def _checkpointed(log_dir: Path, version: int) -> bool:
    """Whether a Delta checkpoint at or after ``version`` stands in for older log entries."""
    for file in log_dir.glob("*.checkpoint*.parquet"):
        head = file.name.split(".", 1)[0]
        if head.isdigit() and int(head) >= version:
            return True
    return False


def check_log(path: Path, records: dict[int, dict[str, Any]]) -> None:
    """Check every recorded log entry before Delta reads the log.

    Raises:
        CorruptDatasetError: a recorded entry that is missing (the newest one always
            counts; an older one only if no checkpoint replaces it) or whose size or
            sha256 differs from the record.
    """
    if not records:
        return
    newest = max(records)
    log_dir = path / LOG_DIR
    for version, record in sorted(records.items()):
        entry = log_entry(path, version)
        try:
            size = entry.stat().st_size
        except FileNotFoundError:
            if version == newest or not _checkpointed(log_dir, version):
                raise CorruptDatasetError(
                    f"{entry}: missing; the dataset committed version {version} "
                    f"(recorded in {SIDE_DIR}/versions), so its log has lost it"
                ) from None
            continue
        if size != record["log"]["size"] or sha256_file(entry) != record["log"]["sha256"]:
            raise CorruptDatasetError(
                f"{entry}: corrupt (size or sha256 differs from the record written at commit)"
            )


def _first_bad_line(entry: Path) -> int | None:
    """The number of the first line of a log entry that is not JSON, or None."""
    try:
        lines = entry.read_text().splitlines()
    except UnicodeDecodeError:
        return 1
    for number, line in enumerate(lines, 1):
        try:
            if line.strip():
                json.loads(line)
        except json.JSONDecodeError:
            return number
    return None


def describe_log_error(path: Path, error: Exception) -> CorruptDatasetError:
    """One line naming the log entry Delta could not load, for an error it raised."""
    log_dir = path / LOG_DIR
    for entry in sorted(log_dir.glob("*.json")):
        number = _first_bad_line(entry)
        if number is not None:
            return CorruptDatasetError(
                f"{entry}: not a readable Delta log entry (line {number} is not JSON); "
                "the dataset's log is broken"
            )
    first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return CorruptDatasetError(f"{log_dir}: the dataset's log does not load ({first})")


@dataclass
class VersionCheck:
    """What checking one version's files found.

    Attributes:
        version: the version checked.
        files: data files the version is made of.
        bytes: their total size.
        verified_files: files with a record, checked against it (by sha256 when
            ``digests``, else by size and footer).
        digests: whether the recorded files were hashed.
        problems: one line per damaged file (empty when intact).
        damaged: the damaged files' names, as in the log.
    """

    version: int
    files: int = 0
    bytes: int = 0
    verified_files: int = 0
    digests: bool = True
    problems: list[str] = field(default_factory=list)
    damaged: list[str] = field(default_factory=list)

    def _damaged(self, name: str, problem: str) -> None:
        self.damaged.append(name)
        self.problems.append(problem)

    @property
    def unverified_files(self) -> int:
        """Files no record covers (written before records existed): size and footer only."""
        return self.files - self.verified_files

    @property
    def status(self) -> str:
        """``"corrupt"``, ``"unverified"`` (some files have no record) or ``"verified"``."""
        if self.problems:
            return "corrupt"
        return "unverified" if self.unverified_files else "verified"

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "status": self.status,
            "files": self.files,
            "bytes": self.bytes,
            "verified_files": self.verified_files,
            "unverified_files": self.unverified_files,
            "digests": self.digests,
            "problems": list(self.problems),
        }


def check_files(
    path: Path,
    version: int,
    files: Iterable[tuple[str, int]],
    records: dict[int, dict[str, Any]],
    *,
    digests: bool,
    hashed: set[tuple[str, int, int, int]] | None = None,
) -> VersionCheck:
    """Check a version's data files: present, of the committed size, and unchanged.

    Args:
        path: the dataset.
        version: the version the files make (for the report).
        files: (name relative to ``path``, size the log gives) of each file.
        records: :func:`read_records`.
        digests: hash every recorded file (else size and Parquet footer only).
        hashed: files found intact by an earlier call, as (name, size, mtime_ns, inode):
            not hashed again while those stay the same; files found intact are added.

    Returns:
        The report; ``problems`` names each missing, truncated, altered or unreadable file.
    """
    recorded: dict[str, dict[str, Any]] = {}
    for record in records.values():
        recorded.update(record["files"])
    report = VersionCheck(version, digests=digests)
    for name, log_size in files:
        file = path / name
        entry = recorded.get(name)
        report.files += 1
        report.verified_files += entry is not None
        try:
            stat = file.stat()
        except FileNotFoundError:
            report._damaged(name, f"{file}: missing (a data file of version {version})")
            continue
        size = stat.st_size
        report.bytes += size
        key = (name, size, stat.st_mtime_ns, stat.st_ino)
        expected = int(entry["size"]) if entry is not None else int(log_size)
        if size != expected:
            report._damaged(
                name, f"{file}: {size} bytes, its commit wrote {expected} (truncated or altered)"
            )
        elif entry is not None and digests:
            if hashed is not None and key in hashed:
                continue
            if sha256_file(file) != entry["sha256"]:
                report._damaged(
                    name, f"{file}: corrupt (sha256 differs from the one recorded at commit)"
                )
            elif hashed is not None:
                hashed.add(key)
        else:
            try:
                pq.read_metadata(file)
            except (pa.ArrowException, OSError) as exc:
                first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                report._damaged(name, f"{file}: not a readable Parquet file ({first})")
    return report
