"""``rehearsal ingest``: bring transitions into a dataset (one call to ``sources.ingest``)."""

from __future__ import annotations

import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from cli._common import ENV_FORMS, JsonFlag, emit_json, handle_errors, progress
from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.sources.files import parse_mapping
from rehearsal_data.data.sources.gym import DEFAULT_STEPS

__all__ = ["register"]


class DoneMeans(StrEnum):
    """What a single done column means."""

    terminated = "terminated"
    truncated = "truncated"
    auto = "auto"


class NextObs(StrEnum):
    """Where next_obs comes from."""

    column = "column"
    next_row = "next-row"
    next_row_final = "next-row-final"


class Algo(StrEnum):
    """The stable-baselines3 classes a saved model can be."""

    ppo = "ppo"
    a2c = "a2c"
    sac = "sac"
    td3 = "td3"
    dqn = "dqn"


@handle_errors
def ingest_command(
    source: Annotated[
        str,
        typer.Argument(
            metavar="SOURCE",
            help="gym:ENV (collect on a real env; ENV is "
            f"{ENV_FORMS}), minari:DATASET_ID (a local Minari dataset), or a .parquet/.csv "
            "file or folder.",
            show_default=False,
        ),
    ],
    dataset: Annotated[
        Path,
        typer.Option(
            "--dataset",
            "-d",
            metavar="PATH",
            help="Dataset folder; created on first ingest.",
            show_default=False,
        ),
    ],
    steps: Annotated[
        int | None,
        typer.Option(
            metavar="N",
            help="gym: record exactly N transitions (an episode cut by the budget ends "
            "truncated). Without --steps or --episodes: 1000 steps.",
        ),
    ] = None,
    episodes: Annotated[
        int | None, typer.Option(metavar="N", help="gym: record N whole episodes.")
    ] = None,
    policy: Annotated[
        str,
        typer.Option(
            metavar="random|MODEL.zip|RUN_DIR",
            help="gym: 'random', a saved stable-baselines3 model (.zip), or a 'rehearsal "
            "train' run folder (its last complete checkpoint). A normalizer.json beside the "
            "model (as in every checkpoint) normalizes the observations the model sees, as "
            "in training; the data keeps the raw ones.",
        ),
    ] = "random",
    vecnormalize: Annotated[
        Path | None,
        typer.Option(
            "--vecnormalize",
            metavar="PATH",
            help="gym: a stable-baselines3 VecNormalize pickle (rl-zoo3's vecnormalize.pkl) "
            "whose observation statistics the model was trained with. It is unpickled: "
            "give only a file you trust.",
            show_default=False,
        ),
    ] = None,
    algo: Annotated[
        Algo | None,
        typer.Option(help="gym: the model's SB3 class (default: read from the zip)."),
    ] = None,
    deterministic: Annotated[
        bool,
        typer.Option(
            "--deterministic",
            help="gym: act with the model's deterministic action (default: sample from it).",
        ),
    ] = False,
    seed: Annotated[
        int | None,
        typer.Option(metavar="S", help="gym: seed of the first reset and of the policy."),
    ] = None,
    env: Annotated[
        str | None,
        typer.Option(
            "--env",
            metavar="ENV",
            help=f"files: the env whose spaces the data must fit ({ENV_FORMS}; it is built "
            "once to read them) [default: inferred].",
        ),
    ] = None,
    mapping: Annotated[
        list[str] | None,
        typer.Option(
            "--map",
            metavar="COL=FIELD",
            help="files: take FIELD from column COL ('a,b,c=obs' stacks columns, "
            "'s*=obs' takes s0, s1, ...; 'COL=done' a single done flag, with --done-means; "
            "'truncated=false' a constant flag); repeatable.",
        ),
    ] = None,
    done_means: Annotated[
        DoneMeans | None,
        typer.Option(
            "--done-means",
            help="files: what the done column means: every done terminated, every done "
            "truncated, or auto: truncated on the step reaching --max-episode-steps, "
            "terminated before.",
            show_default=False,
        ),
    ] = None,
    max_episode_steps: Annotated[
        int | None,
        typer.Option(
            "--max-episode-steps",
            metavar="N",
            help="files, with --done-means auto: the episode limit (as Gymnasium's TimeLimit).",
            show_default=False,
        ),
    ] = None,
    next_obs: Annotated[
        NextObs,
        typer.Option(
            "--next-obs",
            help="files: 'column' (a next_obs column), 'next-row' (row t+1's obs; each "
            "episode's last row is dropped) or 'next-row-final' (each episode's last row is "
            "its final state, not a step).",
        ),
    ] = NextObs.column,
    spaces_file: Annotated[
        Path | None,
        typer.Option(
            "--spaces",
            metavar="SPACES.toml|.json",
            help="files: the observation and action spaces, declared in a TOML/JSON file.",
            show_default=False,
        ),
    ] = None,
    keep_info: Annotated[
        bool,
        typer.Option("--keep-info", help="gym, minari, files: keep each step's info as JSON."),
    ] = False,
    json_output: JsonFlag = False,
) -> None:
    """Ingest a source into a versioned dataset: one new version, or nothing on bad input."""
    pairs, constants = parse_mapping(mapping or [])
    options = IngestOptions(
        steps=steps,
        episodes=episodes,
        policy=policy,
        algo=algo.value if algo is not None else None,
        deterministic=deterministic,
        seed=seed,
        env_id=env,
        mapping=pairs,
        constants=constants,
        done_means=done_means.value if done_means is not None else None,
        max_episode_steps=max_episode_steps,
        next_obs=next_obs.value,
        spaces_file=str(spaces_file) if spaces_file is not None else None,
        keep_info=keep_info,
        vecnormalize=str(vecnormalize) if vecnormalize is not None else None,
    )
    # gym advances once per step (or per episode); readers advance by rows, total unknown.
    total = None
    if source.startswith("gym:"):
        total = episodes if episodes is not None else (steps or DEFAULT_STEPS)
    with progress(f"ingest {source}", total) as advance:
        result = ingest(source, dataset, options, advance)
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    if json_output:
        emit_json(result.to_json())
        return
    print(
        f"{result.dataset}: version {result.version} "
        f"(+{result.added_transitions} transitions, +{result.added_episodes} episodes); "
        f"{result.transitions} transitions, {result.episodes} episodes in all"
    )


def register(app: typer.Typer) -> None:
    """Add ``ingest`` to the main app."""
    app.command("ingest")(ingest_command)
