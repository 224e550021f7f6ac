"""``rehearsal inspect ARTIFACT``: a simulator's coverage (one library call)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from cli._common import check_artifact, emit_json, handle_errors, stdout
from rehearsal_data.errors import InputError

__all__ = ["inspect_command", "register"]


@handle_errors
def inspect_command(
    artifact: Annotated[
        Path, typer.Argument(help="An artifact directory made by 'rehearsal compile-sim'.")
    ],
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
    per_cell: Annotated[
        Path | None, typer.Option("--per-cell", help="Write one CSV row per cell to this file.")
    ] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Save coverage histograms to this PNG.")
    ] = None,
) -> None:
    """Coverage of a simulator: transitions, distinct actions, dead ends and radius per cell."""
    from rehearsal_data.sim.coverage import inspect_report
    from rehearsal_data.sim.tables import load_tables

    if plot is not None and plot.suffix.lower() != ".png":
        raise InputError(f"--plot {plot}: expected a .png file name")
    check_artifact(artifact)
    tables, _ = load_tables(artifact)
    report = inspect_report(tables, artifact, per_cell=per_cell, plot=plot)
    if json_out:
        emit_json(report)
        return
    cov = report["coverage"]
    table = Table(title=f"artifact {report['artifact_id'][:16]} ({artifact})", show_header=False)
    table.add_row("cells", str(report["cells"]))
    table.add_row("transitions", str(report["transitions"]))
    for m, share in cov["cells_with_at_least"].items():
        table.add_row(f"cells with >= {m} distinct actions", f"{100 * share:.1f}%")
    table.add_row("empty cells", str(cov["empty_cells"]))
    table.add_row("dead-end cells (reached, nothing leaves)", str(cov["dead_end_cells"]))
    table.add_row("transitions into a dead end", str(cov["dead_end_transitions"]))
    table.add_row("terminal transitions", str(cov["terminal_transitions"]))
    per = cov["transitions_per_cell"]
    table.add_row("transitions per cell (median / max)", f"{per['median']:g} / {per['max']:g}")
    table.add_row("cell radius (median, scaled)", f"{cov['radius']['median']:.3g}")
    stdout.print(table)
    for key in ("per_cell", "plot"):
        if key in report:
            stdout.print(f"wrote {report[key]}")


def register(app: typer.Typer) -> None:
    """Add ``inspect`` to the main app."""
    app.command("inspect")(inspect_command)
