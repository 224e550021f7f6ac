"""Flags generated from an options dataclass (``cli/_options.py``), on a throwaway one."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Literal

import typer
from typer.testing import CliRunner

from cli._common import handle_errors
from cli._options import Given, with_options
from rehearsal_data.options import OptionError, check_choices, option, options_of, parse_options


def _steps(value: object) -> int | None:
    if value in (None, "none"):
        return None
    if isinstance(value, str) and value.isdigit():
        return int(value)
    raise ValueError("expected N or none")


@dataclass(frozen=True)
class Rollout:
    every: int = option(250, help="Real steps between rounds.")
    ratio: float = option(0.5, help="Share of simulated transitions.")
    mode: Literal["fifo", "reservoir"] = option("fifo", help="How the buffer forgets.")
    horizon: int | None = option(5, help="Steps per rollout.", parse=_steps, metavar="H|none")

    def __post_init__(self) -> None:
        check_choices(self)
        if self.every < 1:
            raise OptionError("every", f"expected an integer >= 1, got {self.every!r}")


SEEN: dict[str, Rollout] = {}
app = typer.Typer(pretty_exceptions_enable=False)


@app.command()
@handle_errors
@with_options(
    Rollout, "rollout", into="rollout", defaults=Rollout(every=100), aliases={"every": "--every"}
)
def train(
    name: Annotated[str, typer.Option("--name")] = "run",
    rollout: Given = Given(),
) -> None:
    SEEN[name] = parse_options(Rollout, rollout.values)


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})


def test_one_flag_per_field_with_its_help_and_the_commands_default() -> None:
    result = invoke("--help")
    assert result.exit_code == 0, result.output
    flags = set(re.findall(r"--rollout-[a-z-]+", result.stdout))
    assert flags == {o.flag("rollout") for o in options_of(Rollout)}
    assert "Real steps between rounds. [default: 100]" in result.stdout  # the command's
    assert "fifo|reservoir" in result.stdout and "H|none" in result.stdout
    assert "--every" not in result.stdout.replace("--rollout-every", "")  # an alias is hidden


def test_the_values_given_reach_the_command_by_field() -> None:
    result = invoke("--name", "a", "--rollout-every", "7", "--rollout-horizon", "none",
                    "--rollout-mode", "reservoir")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert SEEN["a"] == Rollout(every=7, horizon=None, mode="reservoir")
    assert invoke("--name", "b", "--every", "9").exit_code == 0  # by the old name
    assert SEEN["b"].every == 9 and SEEN["b"].ratio == 0.5


def test_a_library_error_is_named_by_the_flag_typed() -> None:
    for args, message in (
        (["--rollout-every", "0"], "error: --rollout-every: expected an integer >= 1, got 0"),
        (["--every", "0"], "error: --every: expected an integer >= 1, got 0"),
        (["--rollout-horizon", "x"], "error: --rollout-horizon: expected N or none, got 'x'"),
        (
            ["--rollout-mode", "lifo"],
            "error: --rollout-mode: expected one of ['fifo', 'reservoir'], got 'lifo'",
        ),
        (
            ["--every", "3", "--rollout-every", "4"],
            "error: --every: the old name of --rollout-every",
        ),
    ):
        result = invoke(*args)
        assert result.exit_code == 2, result.output
        assert result.stderr.count("\n") == 1 and result.stderr.startswith(message)


def test_a_new_field_is_a_new_flag() -> None:
    @dataclass(frozen=True)
    class More(Rollout):
        keep: int = option(20, help="Rounds kept.")

    more = typer.Typer()

    @more.command()
    @with_options(More, "rollout", into="rollout")
    def cmd(rollout: Given = Given()) -> None:
        print(parse_options(More, rollout.values).keep)

    result = CliRunner().invoke(more, ["--rollout-keep", "3"])
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == "3"
