"""``rehearsal compile-sim PATH[@VERSION] --out DIR``: compile a dataset into a simulator."""

from __future__ import annotations

import sys
import warnings
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from cli._common import JsonFlag, emit_json, handle_errors, progress
from rehearsal_data.errors import InputError

__all__ = ["compile_command", "register"]


class DiscretizerChoice(StrEnum):
    """The discretizers ``--discretizer`` accepts."""

    kmeans = "kmeans"
    grid = "grid"
    auto = "auto"


class ScalingChoice(StrEnum):
    """The scalings ``--scaling`` accepts."""

    standard = "standard"
    none = "none"


@handle_errors
def compile_command(
    ref: Annotated[
        str, typer.Argument(metavar="PATH[@VERSION]", help="Dataset (and version; default latest).")
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Artifact directory: new, empty, or the same artifact.")
    ],
    discretizer: Annotated[
        DiscretizerChoice,
        typer.Option(help="How observations become cells (auto = auto-sized grid)."),
    ] = DiscretizerChoice.kmeans,
    cells: Annotated[
        str, typer.Option(metavar="K|auto", help="Number of cells, or auto.")
    ] = "auto",
    seed: Annotated[int, typer.Option(help="Seed of every random choice.")] = 0,
    scaling: Annotated[
        ScalingChoice, typer.Option(help="Per-dimension scaling of observations and actions.")
    ] = ScalingChoice.standard,
    min_transitions: Annotated[
        float, typer.Option(help="Grid: smallest cell; auto: target mean transitions per cell.")
    ] = 10,
    max_cells: Annotated[
        int | None,
        typer.Option(help="Cap on the cells --cells auto may pick (default 4096 for kmeans)."),
    ] = None,
    fit_sample: Annotated[
        int, typer.Option(help="Fit the discretizer on at most this many rows.")
    ] = 1_000_000,
    parent: Annotated[
        Path | None, typer.Option(help="Warm start: reuse this artifact's scaling and discretizer.")
    ] = None,
    streamed: Annotated[
        bool | None,
        typer.Option(
            "--streamed/--in-memory",
            help="Compile from rows spilled to disk in bounded memory, or all in memory; the "
            "artifact is the same [default: streamed when the in-memory compile would need "
            "more than half the available memory].",
            show_default=False,
        ),
    ] = None,
    json_output: JsonFlag = False,
) -> None:
    """Compile a dataset version into a simulator artifact (discretizer + action index)."""
    from rehearsal_data.data.store import TransitionStore, parse_ref
    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    path, version = parse_ref(ref)
    parsed_cells: int | str = cells.strip()
    if parsed_cells != "auto":
        try:
            parsed_cells = int(parsed_cells)
        except ValueError:
            raise InputError(
                f"--cells: expected a positive integer or 'auto', got {cells!r}"
            ) from None
    config = CompileConfig(
        discretizer=discretizer.value,
        cells=parsed_cells,
        scaling=scaling.value,
        seed=seed,
        min_transitions=min_transitions,
        max_cells=max_cells,
        fit_sample=fit_sample,
    )
    store = TransitionStore.open(path)
    total, _ = store.count(store.resolve(version))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with progress("compiling", total=total) as advance:
            artifact = compile_sim(
                store, version, out, config, parent=parent, progress=advance, streamed=streamed
            )
    for warning in caught:
        print(f"warning: {' '.join(str(warning.message).split())}", file=sys.stderr)
    result = artifact.summary()
    if json_output:
        emit_json(result)
        return
    print(
        f"artifact {result['artifact_id'][:12]} at {result['path']}: {result['cells']} cells, "
        f"{result['transitions']} transitions from {result['dataset']['path']}@"
        f"{result['dataset']['version']} ({result['empty_cells']} empty cells)"
    )


def register(app: typer.Typer) -> None:
    """Add ``compile-sim`` to the main app."""
    app.command("compile-sim")(compile_command)
