"""The one reading of a filesystem fault (:func:`rehearsal_data.errors.os_fault`)."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from rehearsal_data.errors import OsFault, RehearsalError, os_fault


def test_a_python_oserror_names_its_file() -> None:
    fault = os_fault(OSError(errno.EROFS, "Read-only file system", "/data/new"))
    assert fault == OsFault(errno.EROFS, "/data/new")
    assert fault.message() == "/data/new: Read-only file system"


@pytest.mark.parametrize(
    "text, number, path",
    [
        # deltalake (Rust): no file named
        (
            "Generic LocalFileSystem error: Unable to copy data to file: No space left on "
            "device (os error 28)",
            errno.ENOSPC,
            None,
        ),
        # pyarrow: the file quoted
        (
            "Failed to open local file '/ro/x.parquet'. Detail: [errno 30] Read-only file system",
            errno.EROFS,
            "/ro/x.parquet",
        ),
    ],
)
def test_the_errno_in_a_librarys_text_is_read(text: str, number: int, path: str | None) -> None:
    fault = os_fault(RuntimeError(text))
    assert fault == OsFault(number, path)
    assert fault.message("--dataset d").endswith(": " + fault.reason)
    assert fault.message("--dataset d").startswith(path or "--dataset d")


def test_a_fault_is_found_in_the_cause() -> None:
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device", "/full/f")
        except OSError as exc:
            raise RehearsalError("committing failed") from exc
    except RehearsalError as wrapped:
        assert os_fault(wrapped) == OsFault(errno.ENOSPC, "/full/f")


def test_other_errors_are_no_fault() -> None:
    assert os_fault(ValueError("bad value")) is None
    assert os_fault(OSError(errno.EPIPE, "Broken pipe")) is None  # not the disk's doing
    assert os_fault(RuntimeError("[errno 32] Broken pipe")) is None


def test_a_path_under_a_file_says_which_file(tmp_path: Path) -> None:
    (tmp_path / "log.csv").write_text("a\n")
    under = tmp_path / "log.csv" / "sub"
    fault = os_fault(NotADirectoryError(errno.ENOTDIR, "Not a directory", str(under)))
    assert fault is not None
    assert fault.message() == f"{under}: Not a directory ({tmp_path / 'log.csv'} is a file)"
    exists = os_fault(FileExistsError(errno.EEXIST, "File exists", str(tmp_path / "log.csv")))
    assert exists is not None and "a file, where a folder is needed" in exists.reason
