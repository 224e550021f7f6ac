"""A dataset read by other tools: which Parquet files hold a version.

A dataset is a plain Delta Lake table, so the tools of the field read it without
rehearsal: polars (``pl.read_delta(path, version=v)``), Spark with Delta
(``spark.read.format("delta").option("versionAsOf", v).load(path)``), and anything that
reads Parquet, given the files of the version. :func:`version_files` lists them, checked
first against the sha256 each commit recorded, so a damaged file is refused by name here
rather than read by a tool that cannot tell (the readers above check nothing).

The store is append-only: version ``v``'s files are those of version ``v - 1`` plus the
ones its commit added, and no file ever changes, so a list once made stays valid.
Vector columns (``obs``, ``action``, ``next_obs``) are Parquet lists of float64 of one
width per column (Delta has no fixed-size list type); docs/datasets.md shows how each
tool turns them into arrays.

Example:
    >>> import duckdb
    >>> files = version_files("data/pendulum", version=1)
    >>> duckdb.sql("SELECT count(*) FROM read_parquet($files)", params={"files": files}).fetchall()
    [(1000,)]
"""

from __future__ import annotations

import os

from rehearsal_data.data.store import TransitionStore

__all__ = ["version_files"]


def version_files(
    path: str | os.PathLike[str], version: int | None = None, *, verify: bool = True
) -> list[str]:
    """The absolute paths of the Parquet files holding one version of a dataset.

    In dataset order (by episode, then step): a reader that keeps the files' order
    (DuckDB's ``read_parquet``, pyarrow) returns the rows as
    :meth:`~rehearsal_data.data.store.TransitionStore.scan` does. The same files as
    deltalake's ``DeltaTable(path, version=version).file_uris()``. Version 0, the empty
    table, has none.

    Args:
        path: the dataset folder.
        version: the version (default latest).
        verify: check every file's size and sha256 against its commit's record first
            (~0.25 s per 1M Hopper transitions), as the store does before it reads.

    Raises:
        InputError: no dataset at ``path``, or no such version.
        CorruptDatasetError: with ``verify``, a file of the version is missing, truncated
            or altered (an ``InputError`` too).
    """
    store = TransitionStore.open(path)
    resolved = store.resolve(version)
    if verify:
        store.ensure_intact(resolved)
    return [str(file) for file in store.files(resolved)]
