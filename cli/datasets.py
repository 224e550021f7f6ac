"""``rehearsal datasets show|export PATH[@VERSION]``: what a dataset holds; taking it elsewhere."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from cli._common import emit_json, handle_errors, progress, stdout
from rehearsal_data.data.export import export_minari, export_parquet
from rehearsal_data.data.spaces import describe_space, space_from_dict
from rehearsal_data.data.store import TransitionStore, parse_ref
from rehearsal_data.data.summary import summarize
from rehearsal_data.errors import InputError

__all__ = ["register"]

#: The ``PATH[@VERSION]`` argument of every ``datasets`` command.
DatasetRef = Annotated[
    str,
    typer.Argument(
        metavar="PATH[@VERSION]",
        help="Dataset folder, optionally @VERSION (default latest).",
        show_default=False,
    ),
]

datasets_app = typer.Typer(
    name="datasets",
    help="Look at datasets made by 'rehearsal ingest', or export them.",
    no_args_is_help=True,
)


def _source_text(source: dict[str, Any]) -> str:
    """``gym:Hopper-v5 policy=random seed=0 steps=1000`` from a version's source record."""
    source = dict(source)
    kind = str(source.pop("kind", "?"))
    source.pop("files", None)  # the folder is named by "path"; the list can be long
    for key in ("env_id", "dataset_id", "path", "run"):
        if key in source:
            kind = f"{kind}:{source.pop(key)}"
            break
    rest = " ".join(f"{k}={v}" for k, v in source.items() if v not in (None, {}, []))
    return f"{kind} {rest}".strip()


def _print(summary: dict[str, Any]) -> None:
    inferred = " (inferred from the data)" if summary["spaces_inferred"] else ""
    head = Table.grid(padding=(0, 2))
    head.add_column(style="bold")
    head.add_column()
    latest = summary["latest_version"]
    shown = f"{summary['version']}" + (
        f" (latest is {latest})" if summary["version"] != latest else " (latest)"
    )
    head.add_row("dataset", summary["dataset"])
    head.add_row("version", shown)
    head.add_row("transitions", f"{summary['transitions']:,}")
    head.add_row("episodes", f"{summary['episodes']:,}")
    head.add_row("env id", summary["env_id"] or "none")
    head.add_row(
        "observations", describe_space(space_from_dict(summary["observation_space"])) + inferred
    )
    head.add_row("actions", describe_space(space_from_dict(summary["action_space"])) + inferred)
    r = summary["returns"]
    if r["complete_episodes"]:
        head.add_row(
            "episode return",
            f"{r['mean']:.2f} ± {r['std']:.2f} (min {r['min']:.2f}, max {r['max']:.2f}) "
            f"over {r['complete_episodes']} complete episodes",
        )
    else:
        head.add_row("episode return", "no complete episodes")
    stdout.print(head)
    versions = Table(title="versions", title_justify="left")
    for name, justify in (
        ("version", "right"),
        ("+transitions", "right"),
        ("+episodes", "right"),
        ("source", "left"),
        ("time (UTC)", "left"),
    ):
        # A source can name a long path: fold it rather than cut it off.
        wrap = {"overflow": "fold"} if name == "source" else {"no_wrap": True}
        versions.add_column(name, justify=justify, **wrap)  # type: ignore[arg-type]
    for v in summary["versions"]:
        versions.add_row(
            str(v["version"]),
            f"{v['added_transitions']:,}",
            f"{v['added_episodes']:,}",
            _source_text(v["source"]),
            v["time"].replace("T", " ").removesuffix("+00:00"),
        )
    stdout.print(versions)


@datasets_app.command("show")
@handle_errors
def show_command(
    ref: DatasetRef,
    json_output: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Show a dataset's size, env, spaces, episode returns and version history."""
    summary = summarize(ref)
    if json_output:
        emit_json(summary)
        return
    _print(summary)


@datasets_app.command("export")
@handle_errors
def export_command(
    ref: DatasetRef,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            metavar="FILE.parquet",
            help="Write one new Parquet file with the store's columns.",
            show_default=False,
        ),
    ] = None,
    minari_id: Annotated[
        str | None,
        typer.Option(
            "--minari",
            metavar="DATASET_ID",
            help="Write a new local Minari dataset (under MINARI_DATASETS_PATH), "
            "e.g. rehearsal/pendulum-v0.",
            show_default=False,
        ),
    ] = None,
    json_output: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Export one version as a Parquet file or a Minari dataset; never overwrites."""
    if (out is None) == (minari_id is None):
        raise InputError(
            "--out and --minari: give one of them, not both"
            if out is not None
            else "give --out FILE.parquet or --minari DATASET_ID"
        )
    # The row count for the bar; the export opens the dataset again (and says what is wrong).
    path, version = parse_ref(ref)
    total = TransitionStore.open(path).count(version)[0]
    with progress(f"export {ref}", total) as advance:
        if out is not None:
            result = export_parquet(ref, out, advance)
        else:
            result = export_minari(ref, str(minari_id), advance)
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    if json_output:
        emit_json(result.to_json())
        return
    where = (
        result.out
        if result.out is not None
        else f"Minari dataset {result.minari_id!r} ({result.minari_episodes} episodes)"
    )
    print(
        f"{result.dataset}@{result.version}: {result.transitions} transitions, "
        f"{result.episodes} episodes -> {where}"
    )


def register(app: typer.Typer) -> None:
    """Add the ``datasets`` group to the main app."""
    app.add_typer(datasets_app, name="datasets")
