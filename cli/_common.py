"""What every command shares: error handling, JSON output, progress on stderr."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, ParamSpec, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from rehearsal_data.errors import InputError, OsFault, RehearsalError, StorageError, os_fault
from rehearsal_data.jsonable import dumps

P = ParamSpec("P")
R = TypeVar("R")

#: Human output goes to stdout; logs and progress to stderr so ``--json`` stays clean.
stdout = Console()
stderr = Console(stderr=True)


#: Every command's ``--json`` flag (one JSON object on stdout, :func:`emit_json`).
JsonFlag = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]

#: What an ``--env`` (and ``ingest gym:``) takes, for the commands' help.
ENV_FORMS = (
    "a registered Gymnasium id (e.g. Pendulum-v1), or your own env as module:Class "
    "(a gymnasium.Env subclass) or module:factory (a function returning one)"
)


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` as one line on stderr and return the Exit to raise."""
    # Plain print: rich would wrap a long message over several lines.
    print(f"error: {message}", file=sys.stderr)
    return typer.Exit(code)


#: A command's path options, in the order a fault the OS named no file for is put on
#: (deltalake's Rust errors name none): the dataset first, which only deltalake writes.
_PATH_OPTIONS = (("dataset", "--dataset"), ("out", "--out"), ("export", "--export"))


def handle_errors(fn: Callable[P, R]) -> Callable[P, R]:
    """Turn library errors into one line on stderr and an exit code.

    2: bad input (:class:`InputError`) or a disk that refused (:class:`StorageError`, or
    any error that is a filesystem fault, :func:`~rehearsal_data.errors.os_fault`:
    ``PATH: Read-only file system``); 1: a failure at run time (another
    :class:`RehearsalError`); 130: interrupted. Anything else is a bug, reported by
    :func:`cli.main.main`.
    """

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except (InputError, StorageError) as exc:
            raise fail(_one_line(exc), 2) from None
        except KeyboardInterrupt:
            raise fail("interrupted", 130) from None
        except Exception as exc:
            fault = os_fault(exc)
            if fault is not None:
                raise fail(_one_line(_fault_line(fault, kwargs)), 2) from None
            if isinstance(exc, RehearsalError):
                raise fail(_one_line(exc), 1) from None
            raise

    return wrapper


def _fault_line(fault: OsFault, kwargs: dict[str, Any]) -> str:
    """``PATH: reason``, naming the path option typed rather than a temporary file beside
    it (``.out.parquet.1f2e.tmp``, written first and renamed into place)."""
    if fault.path is not None:
        faulty = Path(fault.path).absolute()
        for name, flag in _PATH_OPTIONS:
            value = kwargs.get(name)
            if value is None:
                continue
            target = Path(value).absolute()
            if faulty.parent == target.parent and faulty.name.startswith(f".{target.name}"):
                return f"{flag} {value}: {fault.reason}"
    return fault.message(_named_path(kwargs))


def _named_path(kwargs: dict[str, Any]) -> str | None:
    """``--dataset PATH``: the path option a fault with no file name is put on."""
    for name, flag in _PATH_OPTIONS:
        value = kwargs.get(name)
        if value is not None:
            return f"{flag} {value}"
    return None


def _one_line(exc: BaseException | str) -> str:
    return " ".join(str(exc).split())


def emit_json(obj: Any) -> None:
    """Print exactly one JSON object on stdout."""
    sys.stdout.write(dumps(obj) + "\n")
    sys.stdout.flush()


def progress_bar() -> Progress:
    """The commands' one progress display on stderr: description, bar, done/total, times."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=stderr,
        transient=False,
    )


@contextmanager
def progress(
    description: str, total: int | None, enabled: bool = True
) -> Iterator[Callable[[int], None]]:
    """A progress bar on stderr (shown only on a terminal); yields ``advance(n)``."""
    if not enabled or not stderr.is_terminal:

        def skip(n: int = 1) -> None:
            pass

        yield skip
        return
    bar = progress_bar()
    with bar:
        task = bar.add_task(description, total=total)

        def advance(n: int = 1) -> None:
            bar.advance(task, n)

        yield advance


def check_folder(flag: str, path: Path) -> None:
    """Refuse a folder option that names a file, or a path under a file, before any work.

    Raises:
        InputError: ``--out PATH: is a file, not a folder`` or ``--out PATH: not a
            directory (PARENT is a file)``.
    """
    if path.exists() and not path.is_dir():
        raise InputError(f"{flag} {path}: is a file, not a folder")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{flag} {path}: not a directory ({parent} is a file)")
            return


def check_artifact(artifact: Path) -> None:
    """Refuse an ARTIFACT argument that names nothing (before the loader's own checks)."""
    if not artifact.exists():
        raise InputError(f"ARTIFACT {artifact}: no such artifact directory")
