"""What the tests of the simulator commands share: a compiled Pendulum artifact and its
holdouts (the ``sim_setup`` fixture, tests/cli/conftest.py), and how they call the CLI."""

from __future__ import annotations

from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


def run(*args: object):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(result, code: int, message: str) -> None:
    assert result.exit_code == code, result.stdout
    assert result.stdout == "" and result.stderr.count("\n") == 1
    assert message in result.stderr
