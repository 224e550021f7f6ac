"""``rehearsal inspect ARTIFACT`` (coverage) and ``rehearsal eval-sim ARTIFACT`` (fidelity)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from cli._common import emit_json, handle_errors, stdout
from rehearsal_data.errors import InputError

__all__ = ["eval_sim_command", "inspect_command", "register"]


class Lookup(StrEnum):
    """The simulator's lookup rule (``SimEnvConfig.lookup``)."""

    action = "action"
    joint = "joint"


def _loaded(artifact: Path) -> tuple[Any, Any]:
    """(tables, loaded artifact) of an artifact directory."""
    from rehearsal_data.sim.tables import load_tables

    if not artifact.exists():
        raise InputError(f"ARTIFACT {artifact}: no such artifact directory")
    return load_tables(artifact)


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
    from rehearsal_data.sim.coverage import coverage_report, plot_coverage, write_per_cell_csv

    if plot is not None and plot.suffix.lower() != ".png":
        raise InputError(f"--plot {plot}: expected a .png file name")
    tables, _ = _loaded(artifact)
    report = coverage_report(tables)
    report["path"] = str(artifact)
    if per_cell is not None:
        write_per_cell_csv(tables, per_cell)
        report["per_cell"] = str(per_cell)
    if plot is not None:
        plot_coverage(tables, plot)
        report["plot"] = str(plot)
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


@handle_errors
def eval_sim_command(
    artifact: Annotated[
        Path, typer.Argument(help="An artifact directory made by 'rehearsal compile-sim'.")
    ],
    holdout: Annotated[
        str, typer.Option("--holdout", help="Held-out real transitions: a dataset PATH[@VERSION].")
    ],
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
    horizon: Annotated[
        int, typer.Option("--horizon", help="Longest open-loop horizon, in steps.")
    ] = 100,
    lookup: Annotated[
        Lookup, typer.Option("--lookup", help="The simulator's lookup rule.")
    ] = Lookup.action,
    k: Annotated[int, typer.Option("--k", help="Draw among the k nearest stored actions.")] = 1,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the draws among tied transitions.")
    ] = 0,
) -> None:
    """Fidelity of a simulator on held-out real transitions, each figure beside a trivial baseline."""
    from rehearsal_data.sim.fidelity import fidelity_from_store
    from rehearsal_data.sim.options import SimEnvConfig

    if horizon < 1:
        raise InputError(f"--horizon: expected an integer >= 1, got {horizon}")
    config = SimEnvConfig(lookup=lookup.value, k=k)
    tables, loaded = _loaded(artifact)
    report = fidelity_from_store(
        tables,
        holdout,
        horizon=horizon,
        config=config,
        seed=seed,
        compiled_from=loaded.manifest.get("dataset") if loaded is not None else None,
    )
    if json_out:
        emit_json(report)
        return
    one = report["one_step"]
    stdout.print(
        f"artifact {report['artifact_id']} on {report['holdout']['path']}@{report['holdout']['version']}: "
        f"{one['transitions']} of {report['holdout']['transitions']} held-out transitions in covered cells "
        f"({100 * one['covered_share']:.1f}%)"
        + (
            f"; only transitions added after version {report['holdout']['after_version']}, "
            "which the artifact was compiled from"
            if report["holdout"]["after_version"] is not None
            else ""
        )
    )
    table = Table(title="one step")
    for col in ("figure", "simulator", "baseline", "baseline is"):
        table.add_column(col)
    for key, label in (
        ("next_obs_error", "next-obs error (scaled L2)"),
        ("reward_mae", "reward error (MAE)"),
        ("termination_agreement", "termination agreement"),
        ("action_distance", "nearest-action distance"),
    ):
        if key in one:
            fig = one[key]
            table.add_row(label, _num(fig["sim"]), _num(fig["baseline"]), fig["baseline_name"])
    stdout.print(table)
    loop = Table(title=f"open loop ({report['open_loop']['episodes']} episodes)")
    for col in (
        "h",
        "episodes",
        "sim running",
        "obs error",
        "baseline",
        "return error",
        "baseline",
    ):
        loop.add_column(col)
    for row in report["open_loop"]["horizons"]:
        loop.add_row(
            str(row["h"]),
            str(row["episodes"]),
            f"{100 * row['sim_running']:.0f}%",
            _num(row["obs_error"]["sim"]),
            _num(row["obs_error"]["baseline"]),
            _num(row["return_error"]["sim"]),
            _num(row["return_error"]["baseline"]),
        )
    stdout.print(loop)


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def register(app: typer.Typer) -> None:
    """Add ``inspect`` and ``eval-sim`` to the main app."""
    app.command("inspect")(inspect_command)
    app.command("eval-sim")(eval_sim_command)
