"""Errors shared by every wing, and the one reading of a filesystem fault.

The CLI maps :class:`InputError` and :class:`StorageError` to exit code 2 (bad usage,
bad input, or a disk that refused: one line on stderr, no traceback) and any other
:class:`RehearsalError` to exit code 1 (a failure at run time). Library callers catch
them like any exception.

A fault of the disk reaches Python in three shapes: an :class:`OSError` with an errno
and a file name (Python's own I/O), a pyarrow error whose text says ``[errno 30]``, and
a deltalake (Rust) error whose text says ``(os error 28)``. :func:`os_fault` reads all
three, so the CLI words every one of them as ``PATH: Read-only file system``.
"""

from __future__ import annotations

import errno
import os
import re
from dataclasses import dataclass
from pathlib import Path

__all__ = ["InputError", "OsFault", "RehearsalError", "StorageError", "os_fault"]


class RehearsalError(Exception):
    """Base class of the errors rehearsal raises on purpose."""


class InputError(RehearsalError, ValueError):
    """Bad input: a file, field, flag or value that is not what was expected.

    The message is one line that names the offending file, field or flag, says what was
    expected and what came.
    """


class StorageError(RehearsalError):
    """The disk refused a read or a write: read-only, full, no permission, a file where a
    folder is expected. The message names the path and the OS's reason."""


#: The errnos that are the disk's or the path's doing, not a bug: the CLI reports them as
#: bad input (exit 2), naming the path.
FAULT_ERRNOS = frozenset(
    getattr(errno, name)
    for name in (
        "EROFS", "ENOSPC", "EDQUOT", "EACCES", "EPERM", "ENOTDIR", "EISDIR", "EEXIST",
        "ENOENT", "ENAMETOOLONG", "ELOOP", "EFBIG", "EIO", "ENOTEMPTY", "EMFILE", "ENFILE",
        "EXDEV", "EBUSY", "ETXTBSY", "ENXIO", "ENODEV",
    )
    if hasattr(errno, name)
)  # fmt: skip

# "[errno 30]" (pyarrow), "(os error 28)" (Rust's std::io::Error), "[Errno 2]" (Python).
_ERRNO_IN_TEXT = re.compile(r"\[errno (\d+)\]|\(os error (\d+)\)", re.IGNORECASE)


@dataclass(frozen=True)
class OsFault:
    """A filesystem fault read from an exception.

    Attributes:
        errno: the OS error number.
        path: the file the OS named, if it named one.
    """

    errno: int
    path: str | None = None

    @property
    def reason(self) -> str:
        """The OS's words for it (``Read-only file system``), and what a path under a
        file means."""
        text = os.strerror(self.errno)
        if self.errno == errno.EEXIST and self.path is not None and Path(self.path).is_file():
            text += " (a file, where a folder is needed)"
        if self.errno == errno.ENOTDIR and self.path is not None:
            blocker = _file_on_the_way(Path(self.path))
            if blocker is not None:
                text += f" ({blocker} is a file)"
        return text

    def message(self, where: str | None = None) -> str:
        """``PATH: reason``; ``where`` names the path when the OS did not."""
        named = self.path or where
        return f"{named}: {self.reason}" if named else self.reason


def os_fault(exc: BaseException) -> OsFault | None:
    """The filesystem fault ``exc`` is, or was caused by (``raise ... from``); else None.

    Only the errnos in :data:`FAULT_ERRNOS` count: any other OSError is left to be
    reported as what it is.
    """
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, OSError) and current.errno in FAULT_ERRNOS:
            name = current.filename
            return OsFault(int(current.errno or 0), None if name is None else os.fsdecode(name))
        match = _ERRNO_IN_TEXT.search(str(current))
        if match is not None:
            number = int(match.group(1) or match.group(2))
            if number in FAULT_ERRNOS:
                return OsFault(number, _quoted_path(str(current)))
        current = current.__cause__
    return None


def _quoted_path(text: str) -> str | None:
    """The file pyarrow names in its message (``Failed to open local file '/x/y'``)."""
    match = re.search(r"file '([^']+)'", text)
    return match.group(1) if match else None


def _file_on_the_way(path: Path) -> Path | None:
    """The nearest ancestor of ``path`` that is a file (why ``a.csv/sub`` is no folder)."""
    for parent in path.parents:
        if parent.is_file():
            return parent
    return None
