"""``rehearsal datasets verify``: check a whole dataset, or one version, against its records.

A library call, so a notebook gets the same answer as the command line::

    from rehearsal_data.data.verify import verify_dataset
    verify_dataset("data/hopper")["status"]     # "verified", "unverified" or "corrupt"

Every log entry is checked when the dataset is opened (its sha256 against the record
written at its commit; the newest recorded one must be there), then every data file of
the version (default latest: in an append-only store its files are every version's) is
hashed against its record. A damaged dataset gives a report with ``status`` ``"corrupt"``
and one line per problem, not an exception: the report is what the command prints.
"""

from __future__ import annotations

import os
from typing import Any

from rehearsal_data.data.integrity import CorruptDatasetError, added_files
from rehearsal_data.data.store import TransitionStore, parse_ref

__all__ = ["verify_dataset"]


def verify_dataset(ref: str | os.PathLike[str]) -> dict[str, Any]:
    """Check ``PATH[@VERSION]`` (every version when no version is given).

    Returns:
        The public JSON object of ``datasets verify --json``: ``dataset``, ``version``
        (the one checked, or null for all), ``latest_version``, ``status``, ``checked``
        (``log_entries``, ``hashed_log_entries``, ``files``, ``bytes``, ``hashed_files``,
        ``unverified_files``),
        ``versions`` (per version: ``version``, ``status``, ``recorded``, ``files_added``)
        and ``problems`` (one line each).

    Raises:
        InputError: no dataset at PATH, a foreign one, or an unknown version.
    """
    path, requested = parse_ref(ref)
    report: dict[str, Any] = {
        "dataset": str(path),
        "version": requested,
        "latest_version": None,
        "status": "corrupt",
        "checked": {
            "log_entries": 0,
            "hashed_log_entries": 0,
            "files": 0,
            "bytes": 0,
            "hashed_files": 0,
            "unverified_files": 0,
        },
        "versions": [],
        "problems": [],
    }
    try:
        store = TransitionStore.open(path)
    except CorruptDatasetError as exc:  # the log: nothing further can be read
        report["problems"].append(str(exc))
        return report
    version = store.resolve(requested)
    report["latest_version"] = store.version
    try:
        check = store.verify(version)
    except CorruptDatasetError as exc:
        report["problems"].append(str(exc))
        return report
    records = store.records
    damaged = set(check.damaged)
    versions = []
    for v in range(version + 1):
        try:
            added = added_files(path, v)
        except CorruptDatasetError as exc:
            if v in records:  # a recorded entry: check_log has seen it; can't be missing
                report["problems"].append(str(exc))
            added = None  # folded into a checkpoint: its files are checked with the version
        hit = added is not None and any(name in damaged for name in added)
        status = "corrupt" if hit else ("verified" if v in records else "unverified")
        versions.append(
            {
                "version": v,
                "status": status,
                "recorded": v in records,
                "files_added": None if added is None else len(added),
            }
        )
    problems = report["problems"] + check.problems
    report.update(
        status="corrupt" if problems else check.status,
        checked={
            "log_entries": version + 1,
            "hashed_log_entries": sum(1 for v in range(version + 1) if v in records),
            "files": check.files,
            "bytes": check.bytes,
            "hashed_files": check.verified_files,
            "unverified_files": check.unverified_files,
        },
        versions=versions,
        problems=problems,
    )
    if any(v["status"] == "unverified" for v in versions) and report["status"] == "verified":
        report["status"] = "unverified"
    return report
