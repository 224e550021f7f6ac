"""Errors shared by every wing.

The CLI maps :class:`InputError` to exit code 2 (bad usage or bad input, one line on
stderr, no traceback) and any other :class:`RehearsalError` to exit code 1 (a failure at
run time). Library callers catch them like any exception.
"""

from __future__ import annotations

__all__ = ["InputError", "RehearsalError"]


class RehearsalError(Exception):
    """Base class of the errors rehearsal raises on purpose."""


class InputError(RehearsalError, ValueError):
    """Bad input: a file, field, flag or value that is not what was expected.

    The message is one line that names the offending file, field or flag, says what was
    expected and what came.
    """
