"""The ``rehearsal`` command: a thin face over :mod:`rehearsal_data`.

Each command group lives in its own module and registers itself here; every command is
one library call that a notebook can make too.
"""

from __future__ import annotations

import os
import sys

import typer

from cli import bench, compile_sim, datasets, eval_sim, ingest, inspect, run, train

app = typer.Typer(
    name="rehearsal",
    help="Train control policies with less real data: ingest logged transitions, compile "
    "them into a simulator, rehearse in it between short real sessions.",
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
