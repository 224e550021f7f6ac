"""``rehearsal run POLICY --env ENV``: run a trained policy on the system (one call to
``train.deploy.run_policy``), its returns shown, its transitions optionally recorded."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from cli._common import ENV_FORMS, JsonFlag, emit_json, handle_errors, progress, stdout
from cli.ingest import Algo
from rehearsal_data.errors import InputError

__all__ = ["register"]


@handle_errors
def run_command(
    policy: Annotated[
        str,
        typer.Argument(
            metavar="POLICY",
            help="A 'rehearsal train' run folder (its last checkpoint), RUN_DIR/best (the "
            "kept policy), a checkpoint folder, a stable-baselines3 model .zip, or 'random' "
            "(a baseline). A normalizer.json beside the model normalizes what it sees, as "
            "in training.",
            show_default=False,
        ),
    ],
    env: Annotated[
        str,
        typer.Option(
            "--env",
            metavar="ENV",
            help=f"The system to run it on: {ENV_FORMS}.",
            show_default=False,
        ),
    ],
    episodes: Annotated[
        int, typer.Option(metavar="N", help="Whole episodes to run (deterministic actions).")
    ] = 5,
    seed: Annotated[int, typer.Option(metavar="S", help="Episode k resets with S + k.")] = 0,
    record: Annotated[
        Path | None,
        typer.Option(
            "--record",
            metavar="DATASET",
            help="Record every transition into this dataset as one new version (created "
            "with the env's spaces if new); each episode is durable when it ends.",
            show_default=False,
        ),
    ] = None,
    algo: Annotated[
        Algo | None,
        typer.Option(help="The model's SB3 class (default: read from the zip)."),
    ] = None,
    vecnormalize: Annotated[
        Path | None,
        typer.Option(
            "--vecnormalize",
            metavar="PATH",
            help="A stable-baselines3 VecNormalize pickle the model was trained with (a "
            "model from elsewhere; unpickled: only a file you trust).",
            show_default=False,
        ),
    ] = None,
    json_output: JsonFlag = False,
) -> None:
    """Run a trained policy on the system for N episodes and show what each returned."""
    from rehearsal_data.train.deploy import run_policy

    with progress(f"run on {env}", episodes) as advance:
        try:
            result = run_policy(
                policy,
                env,
                episodes,
                seed=seed,
                record=record,
                algo=algo.value if algo is not None else None,
                vecnormalize=str(vecnormalize) if vecnormalize is not None else None,
                on_episode=lambda *_: advance(1),
            )
        except InputError as exc:
            # The policy loader names its input as ingest's flag; here it is the argument.
            text = str(exc)
            if text.startswith("--policy "):
                raise InputError("POLICY " + text.removeprefix("--policy ")) from None
            raise
    if json_output:
        emit_json(result.to_json())
        return
    print(f"policy {result.policy.get('policy', policy)} on {result.env}")
    table = Table()
    table.add_column("episode", justify="right")
    table.add_column("seed", justify="right")
    table.add_column("return", justify="right")
    table.add_column("steps", justify="right")
    for k, (ret, length) in enumerate(zip(result.returns, result.lengths, strict=True)):
        table.add_row(str(k), str(seed + k), f"{ret:.2f}", str(length))
    stdout.print(table)
    print(
        f"mean return {result.mean_return:.2f} ± {result.std_return:.2f} over "
        f"{result.episodes} deterministic episodes, {result.steps} env steps"
    )
    if result.dataset is not None:
        print(
            f"recorded: {result.dataset} version {result.version} "
            f"(+{result.steps} transitions; {result.transitions} in all)"
        )


def register(app: typer.Typer) -> None:
    """Add ``run`` to the main app."""
    app.command("run")(run_command)
