"""A dataset version as one Parquet file with the store's columns (see :mod:`.export`)."""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from pathlib import Path

import pyarrow.parquet as pq

from rehearsal_data.data.export.common import ExportResult, dataset_record, has_info, open_version
from rehearsal_data.data.schema import PARQUET_META_KEY, REQUIRED_COLUMNS
from rehearsal_data.data.sources.base import Advance, no_progress
from rehearsal_data.errors import InputError, RehearsalError

__all__ = ["export_parquet"]


def _check_out(out: Path) -> None:
    if out.suffix.lower() != ".parquet":
        raise InputError(
            f"--out {str(out)!r}: expected a .parquet file name, got suffix {out.suffix!r}"
        )
    if out.exists() or out.is_symlink():
        raise InputError(
            f"--out {str(out)!r} already exists; rehearsal never overwrites (give a new file name)"
        )
    parent = out.parent
    if not parent.is_dir():
        raise InputError(f"--out {str(out)!r}: the folder {str(parent)!r} does not exist")


def export_parquet(
    ref: str | os.PathLike[str], out: str | os.PathLike[str], advance: Advance = no_progress
) -> ExportResult:
    """Write the rows of ``PATH[@VERSION]`` to a new Parquet file, with the store's columns.

    Vectors are ``fixed_size_list<float64>[width]`` columns (a ``Discrete`` action is one
    element holding the integer); ``info`` is written only when some row kept one. The
    file's key-value metadata ``rehearsal`` holds the dataset's path, version,
    fingerprint, env id and spaces as JSON. The file is written under a temporary name in
    the same folder and linked into place, so it appears whole or not at all, and an
    existing file is never replaced.

    Args:
        ref: the dataset, optionally ``@VERSION`` (default latest).
        out: the new file (``.parquet``); its folder must exist.
        advance: progress callback, called with the number of rows written.

    Raises:
        InputError: no dataset, an unknown or empty version, ``out`` exists, has another
            suffix, or its folder is missing (nothing is written).
    """
    out = Path(out)
    _check_out(out)
    store, version, transitions, episodes = open_version(ref)
    names = [*REQUIRED_COLUMNS, "source"]
    if has_info(store, version):
        names.append("info")
    # Not mkstemp: its 0600 mode would stay on the file; this one gets the umask's mode.
    tmp = out.parent / f".{out.name}.{secrets.token_hex(6)}.tmp"
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        writer: pq.ParquetWriter | None = None
        meta = {PARQUET_META_KEY: json.dumps(dataset_record(store, version)).encode()}
        written = 0
        try:
            for batch in store.scan(version, columns=names):
                if writer is None:
                    writer = pq.ParquetWriter(tmp, batch.schema.with_metadata(meta))
                writer.write_batch(batch)
                written += batch.num_rows
                advance(batch.num_rows)
        finally:
            if writer is not None:
                writer.close()
        if written != transitions:  # the store's own count disagrees with its rows
            raise RehearsalError(
                f"{store.path}@{version}: read {written} rows, the version records {transitions}"
            )
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        _link_new(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return ExportResult(str(store.path), version, transitions, episodes, out=str(out))


def _link_new(tmp: Path, out: Path) -> None:
    """Put ``tmp`` at ``out`` atomically, failing rather than replacing an existing ``out``."""
    try:
        os.link(tmp, out)  # unlike rename, link refuses an existing target
    except FileExistsError:
        raise InputError(
            f"--out {str(out)!r} already exists; rehearsal never overwrites (give a new file name)"
        ) from None
    except OSError:  # a filesystem without hard links: rename, after checking once more
        if out.exists():
            raise InputError(
                f"--out {str(out)!r} already exists; rehearsal never overwrites "
                "(give a new file name)"
            ) from None
        os.rename(tmp, out)
    with contextlib.suppress(OSError):  # make the new name durable where the OS allows it
        dir_fd = os.open(out.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
