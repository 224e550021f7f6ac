"""``rehearsal datasets show|verify|export|files PATH[@VERSION]``: what a dataset holds,
whether it is intact, taking it elsewhere, the files other tools read."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from cli._common import JsonFlag, emit_json, handle_errors, progress, stdout
from rehearsal_data.data.export import export_minari, export_parquet
from rehearsal_data.data.readers import version_files
from rehearsal_data.data.spaces import describe_space, space_from_dict
from rehearsal_data.data.store import TransitionStore, parse_ref
from rehearsal_data.data.summary import summarize
from rehearsal_data.data.verify import verify_dataset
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

#: The ``--json`` flag of every ``datasets`` command.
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
    foreign = [v["version"] for v in summary["versions"] if v["foreign"]]
    if foreign and summary["version"] < foreign[-1]:
        later = ", ".join(str(v) for v in foreign if v > summary["version"])
        shown = (
            f"{summary['version']} (latest rehearsal wrote; later {later} by another Delta "
            "writer, not read)"
        )
    else:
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
    check = summary["integrity"]
    head.add_row(
        "integrity",
        f"verified ({check['files']} files hashed against their commit's sha256)"
        if check["status"] == "verified"
        else f"unverified ({check['unverified_files']} of {check['files']} files written before "
        "rehearsal kept checksums: sizes and footers checked)",
    )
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
        unknown = v["foreign"]  # another writer's commit: its counts are not known
        versions.add_row(
            str(v["version"]),
            "?" if unknown else f"{v['added_transitions']:,}",
            "?" if unknown else f"{v['added_episodes']:,}",
            _source_text(v["source"]),
            v["time"].replace("T", " ").removesuffix("+00:00"),
        )
    stdout.print(versions)


@datasets_app.command("show")
@handle_errors
def show_command(
    ref: DatasetRef,
    json_output: JsonFlag = False,
) -> None:
    """Show a dataset's size, env, spaces, episode returns and version history."""
    summary = summarize(ref)
    if json_output:
        emit_json(summary)
        return
    _print(summary)


def _print_verify(report: dict[str, Any]) -> None:
    checked = report["checked"]
    print(
        f"{report['dataset']}: {report['status']}: {checked['log_entries']} log entries "
        f"({checked['hashed_log_entries']} hashed), {checked['files']} data files, "
        f"{checked['bytes']:,} bytes ({checked['hashed_files']} hashed)"
    )
    for v in report["versions"]:
        added = v["files_added"]
        files = (
            "its files folded into a checkpoint"
            if added is None
            else f"{added} file{'' if added == 1 else 's'} added"
        )
        why = "" if v["recorded"] else " (no record: written before rehearsal kept checksums)"
        print(f"  version {v['version']}: {v['status']}, {files}{why}")
    for problem in report["problems"]:
        print(f"  problem: {problem}")


@datasets_app.command("verify")
@handle_errors
def verify_command(
    ref: DatasetRef,
    json_output: JsonFlag = False,
) -> None:
    """Check every log entry and data file (or one version's) against the checksums
    recorded at commit; exit 2 if anything is missing, truncated or altered."""
    report = verify_dataset(ref)
    if json_output:
        emit_json(report)
    else:
        _print_verify(report)
    problems = report["problems"]
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InputError(f"{problems[0]}{more}")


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
    json_output: JsonFlag = False,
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


@datasets_app.command("files")
@handle_errors
def files_command(
    ref: DatasetRef,
    json_output: JsonFlag = False,
) -> None:
    """List the Parquet files holding one version (absolute paths, one a line, in dataset
    order), checked against their commits first: for DuckDB, Arrow or Spark."""
    path, version = parse_ref(ref)
    store = TransitionStore.open(path)
    resolved = store.resolve(version)  # fixed now: a version landing meanwhile changes nothing
    files = version_files(path, resolved)
    if json_output:
        emit_json(
            {
                "dataset": str(path),
                "version": resolved,
                "transitions": store.count(resolved)[0],
                "files": files,
            }
        )
        return
    for file in files:
        print(file)


def register(app: typer.Typer) -> None:
    """Add the ``datasets`` group to the main app."""
    app.add_typer(datasets_app, name="datasets")
