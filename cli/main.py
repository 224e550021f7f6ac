"""The ``rehearsal`` command: a thin face over :mod:`rehearsal_data`.

Each command group lives in its own module and registers itself here; every command is
one library call that a notebook can make too.

What a user sees when something goes wrong is decided here and in
:func:`cli._common.handle_errors`, in one way for every command: one line on stderr,
``error: ...``, naming the flag, file or path at fault, and an exit code:

- 2: bad input — a flag typer cannot parse (``--steps abc``), a missing option, a bad
  value or file, or a disk that refused (read-only, full, a file where a folder is
  expected: ``PATH: Read-only file system``);
- 1: a failure at run time the library reports (an env that crashed), or a bug: an
  exception nobody raised on purpose. A bug is one line too, saying so; set
  ``REHEARSAL_DEBUG=1`` to get its traceback as well.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Sequence
from typing import Any

import typer
from typer.core import TyperGroup

from cli import bench, compile_sim, datasets, eval_sim, ingest, inspect, run, train
from rehearsal_data.errors import os_fault

__all__ = ["DEBUG_ENV", "app", "main"]

#: Set (to anything but empty or 0) to print a bug's traceback after its one line.
DEBUG_ENV = "REHEARSAL_DEBUG"


class OneLineErrors(TyperGroup):
    """The app's click group: every error it lets out is one line (see the module doc)."""

    def main(  # type: ignore[override]
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        if not standalone_mode:  # a caller that handles click's exceptions itself
            return super().main(args, prog_name, complete_var, False, **extra)
        argv = list(sys.argv[1:] if args is None else args)
        try:
            _refuse_empty_values(argv)
            argv = _fill_optional_values(argv)
            code = super().main(argv, prog_name, complete_var, False, **extra)
        except typer.Exit as exc:  # raised outside a command (a callback)
            code = exc.exit_code
        except Exception as exc:
            code = _report(exc, argv)
        except BaseException as exc:  # a Rust panic (pyo3's PanicException) is one
            if isinstance(exc, SystemExit | KeyboardInterrupt | GeneratorExit):
                raise
            code = _report(exc, argv)
        sys.exit(code if isinstance(code, int) else 0)


def _refuse_empty_values(argv: list[str]) -> None:
    """An empty value (``--dataset ""``) would be read as ``.``: refuse it, naming the flag."""
    for i, token in enumerate(argv):
        if token == "--":
            return
        flag = None
        if token == "" and i > 0 and argv[i - 1].startswith("-"):
            flag = argv[i - 1]
        elif token.startswith("--") and token.endswith("=") and "=" not in token[:-1]:
            flag = token[:-1]
        elif token == "":
            raise _Refused("an empty argument; give a value")
        if flag is not None:
            raise _Refused(f"{flag}: an empty value; give one")


def _fill_optional_values(argv: list[str]) -> list[str]:
    """``--ray`` with no value (last, or before another option) becomes ``--ray local``:
    typer has no options whose value may be left out (see ``bench.OPTIONAL_VALUES``)."""
    filled: list[str] = []
    for i, token in enumerate(argv):
        if token == "--":
            return filled + argv[i:]
        filled.append(token)
        after = argv[i + 1] if i + 1 < len(argv) else None
        if token in bench.OPTIONAL_VALUES and (after is None or after.startswith("-")):
            filled.append(bench.OPTIONAL_VALUES[token])
    return filled


class _Refused(Exception):
    """A command line refused before click parsed it."""


def _report(exc: BaseException, argv: list[str]) -> int:
    """Print ``exc`` as one line; the exit code."""
    if isinstance(exc, _Refused):
        return _say(str(exc), 2)
    if type(exc).__name__ == "NoArgsIsHelpError":  # bare `rehearsal` or a bare group: its help
        print(exc.format_message(), file=sys.stderr)  # type: ignore[attr-defined]
        return 2
    if _is_click_error(exc):
        return _say(_usage_message(exc, argv), int(getattr(exc, "exit_code", 2)))
    fault = os_fault(exc)
    if fault is not None:
        return _say(fault.message(), 2)
    if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
        traceback.print_exception(exc)
    return _say(
        f"internal error ({type(exc).__name__}: {_one_line(str(exc)) or 'no message'}); "
        f"this is a bug in rehearsal, please report it with the command that caused it "
        f"({DEBUG_ENV}=1 prints the traceback)",
        1,
    )


def _is_click_error(exc: BaseException) -> bool:
    # typer vendors click (typer._click); its exceptions all carry format_message.
    return isinstance(exc, typer.exceptions.TyperException) and hasattr(exc, "format_message")


def _usage_message(exc: Any, argv: list[str]) -> str:
    """``--steps 'abc': input should be a valid integer ...``: the flag first, then why."""
    param = getattr(exc, "param", None)
    kind = type(exc).__name__
    command = _command_of(getattr(exc, "ctx", None))
    if param is None:
        if kind == "BadOptionUsage" and getattr(exc, "option_name", None):
            return _one_line(exc.format_message())
        return f"{command}: {_one_line(exc.format_message())}"
    name = _param_name(param)
    if kind == "MissingParameter":
        return f"{name}: required (see '{command} --help')"
    message = _one_line(str(getattr(exc, "message", "") or exc.format_message()))
    message = message.removeprefix("Value error, ")
    message = message[:1].lower() + message[1:]
    value = _value_of(param, argv)
    return f"{name} {value!r}: {message}" if value is not None else f"{name}: {message}"


def _command_of(ctx: Any) -> str:
    """``rehearsal datasets show``: the command a context is of (not ``python -m ...``)."""
    names = []
    while ctx is not None and ctx.parent is not None:
        names.append(ctx.info_name)
        ctx = ctx.parent
    return " ".join(["rehearsal", *reversed(names)])


def _param_name(param: Any) -> str:
    if getattr(param, "param_type_name", "") == "option":
        return max(param.opts, key=len)
    metavar = getattr(param, "metavar", None)
    return str(metavar or param.name.upper()).strip("{}")


def _value_of(param: Any, argv: list[str]) -> str | None:
    """The text given to ``param`` on the command line (its last occurrence)."""
    if getattr(param, "param_type_name", "") != "option":
        return None
    found = None
    for i, token in enumerate(argv):
        for opt in param.opts:
            if token == opt and i + 1 < len(argv):
                found = argv[i + 1]
            elif token.startswith(opt + "="):
                found = token[len(opt) + 1 :]
    return found


def _say(message: str, code: int) -> int:
    print(f"error: {message}", file=sys.stderr)
    return code


def _one_line(text: str) -> str:
    return " ".join(text.split())


app = typer.Typer(
    name="rehearsal",
    help="Train control policies with less real data: ingest logged transitions, compile "
    "them into a simulator, rehearse in it between short real sessions.",
    cls=OneLineErrors,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

for module in (ingest, datasets, compile_sim, inspect, eval_sim, train, run, bench):
    module.register(app)


@app.command("version")
def version_command() -> None:
    """Print the installed version of rehearsal."""
    from rehearsal_data import __version__

    print(__version__)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    # ``--env mymodule:MyEnv`` names the user's own module: find it in the folder the
    # command runs in, as ``python -m`` does (a console script starts without it).
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, "")
    app(args=argv)


if __name__ == "__main__":
    main()
