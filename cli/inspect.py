"""``rehearsal inspect ARTIFACT``: a simulator's coverage (one library call)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from cli._common import JsonFlag, check_artifact, emit_json, handle_errors, stdout
from rehearsal_data.errors import InputError

__all__ = ["inspect_command", "register"]


@handle_errors
def inspect_command(
    artifact: Annotated[
        Path, typer.Argument(help="An artifact directory made by 'rehearsal compile-sim'.")
    ],
    json_out: JsonFlag = False,
    per_cell: Annotated[
        Path | None,
        typer.Option("--per-cell", help="Write one CSV row per cell to this new file."),
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            help="Save coverage histograms and per-dimension coverage to this new PNG.",
        ),
    ] = None,
    state_map: Annotated[
        Path | None,
        typer.Option(
            "--map",
            help="Save a state-space map to this new PNG: cell centres projected to 2-D (PCA), "
            "coloured by transitions and by distinct actions (Box actions: action gap).",
        ),
    ] = None,
    run: Annotated[
        Path | None,
        typer.Option(
            "--run",
            metavar="RUN_DIR",
            help="With --map: draw the real states this 'rehearsal train' run recorded.",
        ),
    ] = None,
) -> None:
    """Coverage of a simulator: transitions, distinct actions, dead ends and radius per cell."""
    from rehearsal_data.sim.coverage import inspect_report
    from rehearsal_data.sim.tables import load_tables

    for flag, value in (("--plot", plot), ("--map", state_map)):
        if value is not None and value.suffix.lower() != ".png":
            raise InputError(f"{flag} {value}: expected a .png file name")
    if run is not None and state_map is None:
        raise InputError("--run draws a run's states on the map; give --map MAP.png too")
    for flag, out in (("--per-cell", per_cell), ("--plot", plot), ("--map", state_map)):
        if out is not None and (out.exists() or out.is_symlink()):
            raise InputError(
                f"{flag} {str(out)!r} already exists; rehearsal never overwrites "
                "(give a new file name)"
            )
    check_artifact(artifact)
    tables, _ = load_tables(artifact)
    visited, visited_from = None, None
    if run is not None:
        from rehearsal_data.train.run_states import run_states

        try:
            states = run_states(run)
        except InputError as exc:
            raise InputError(f"--run: {exc}") from None
        if states.obs.shape[1] != tables.obs_dim:
            raise InputError(
                f"--run {run}: its states have {states.obs.shape[1]} values, the artifact's "
                f"observations {tables.obs_dim} (a run of another system?)"
            )
        visited, visited_from = states.obs, states.describe()
    report = inspect_report(
        tables,
        artifact,
        per_cell=per_cell,
        plot=plot,
        state_map=state_map,
        visited=visited,
        visited_from=visited_from,
    )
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
    table.add_row(
        "mean member distance to centre (median, scaled)", f"{cov['radius_mean']['median']:.3g}"
    )
    if cov["action_gap"] is not None:
        table.add_row(
            "action gap: probe to nearest stored action (median, scaled)",
            f"{cov['action_gap']['median']:.3g}",
        )
    if "visited" in report:
        table.add_row("real states of the run drawn on the map", str(report["visited"]["states"]))
    stdout.print(table)
    stdout.print(_dimensions_table(cov["dimensions"]))
    for key in ("per_cell", "plot", "map"):
        if key in report:
            stdout.print(f"wrote {report[key]}")


def _dimensions_table(dims: list[dict[str, Any]]) -> Table:
    """Per observation dimension: the data's spread against the space's bounds."""
    table = Table(title="coverage per observation dimension")
    for col in (
        "dim",
        "min",
        "q05",
        "median",
        "q95",
        "max",
        "space low",
        "space high",
        "% of range",
    ):
        table.add_column(col, justify="right")

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.3g}"

    for d in dims:
        share = d["share_of_range"]
        table.add_row(
            str(d["dim"]),
            *(num(d[k]) for k in ("min", "q05", "q50", "q95", "max")),
            "-inf" if d["low"] is None else num(d["low"]),
            "inf" if d["high"] is None else num(d["high"]),
            "-" if share is None else f"{100 * share:.0f}%",
        )
    return table


def register(app: typer.Typer) -> None:
    """Add ``inspect`` to the main app."""
    app.command("inspect")(inspect_command)
