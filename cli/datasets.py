"""``rehearsal datasets show PATH[@VERSION]``: what a dataset holds, version by version."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
import typer
from rich.table import Table

from cli._common import emit_json, handle_errors, stdout
from rehearsal_data.data.spaces import describe_space, space_from_dict, space_to_dict
from rehearsal_data.data.store import TransitionStore, parse_ref

__all__ = ["episode_returns", "register", "summarize"]

datasets_app = typer.Typer(
    name="datasets",
    help="Look at datasets made by 'rehearsal ingest'.",
    no_args_is_help=True,
)


def episode_returns(store: TransitionStore, version: int) -> dict[str, Any]:
    """Return statistics over the complete episodes of ``version``, streaming the table.

    An episode is complete when it starts at step 0 and one of its transitions is
    terminated or truncated. A collection cut by its budget ends truncated, so it counts;
    the later piece of an episode a recorder cut (it starts past step 0) does not.

    Returns:
        ``complete_episodes``, and ``mean``/``std``/``min``/``max`` of their returns
        (None when there is no complete episode).
    """
    _, episodes = store.count(version)
    totals = np.zeros(episodes, dtype=np.float64)
    starts = np.zeros(episodes, dtype=bool)
    ends = np.zeros(episodes, dtype=bool)
    columns = ["episode_id", "step", "reward", "terminated", "truncated"]
    for batch in store.scan(version, columns=columns):
        col = {name: batch.column(name).to_numpy(zero_copy_only=False) for name in columns}
        ep = col["episode_id"]
        if ep.size and ep.max() >= totals.size:  # the store numbers episodes 0..E-1; be safe
            grow = int(ep.max()) + 1 - totals.size
            totals, starts, ends = (
                np.r_[a, np.zeros(grow, a.dtype)] for a in (totals, starts, ends)
            )
        # Episodes are numbered densely, so per-episode sums are one bincount per batch.
        totals += np.bincount(ep, weights=col["reward"], minlength=totals.size)
        starts[ep[col["step"] == 0]] = True
        ends[ep[col["terminated"] | col["truncated"]]] = True
    returns = totals[starts & ends]
    if returns.size == 0:
        return {"complete_episodes": 0, "mean": None, "std": None, "min": None, "max": None}
    return {
        "complete_episodes": int(returns.size),
        "mean": float(returns.mean()),
        "std": float(returns.std()),
        "min": float(returns.min()),
        "max": float(returns.max()),
    }


def summarize(ref: str) -> dict[str, Any]:
    """Everything ``datasets show`` reports about ``PATH[@VERSION]``, as the public JSON object.

    Raises:
        InputError: no dataset at PATH, or an unknown version.
    """
    path, requested = parse_ref(ref)
    store = TransitionStore.open(path)
    version = store.resolve(requested)
    transitions, episodes = store.count(version)
    return {
        "dataset": str(path),
        "version": version,
        "latest_version": store.version,
        "transitions": transitions,
        "episodes": episodes,
        "env_id": store.env_id,
        "observation_space": space_to_dict(store.observation_space),
        "action_space": space_to_dict(store.action_space),
        "spaces_inferred": store.spaces_inferred,
        "versions": [v.to_dict() for v in store.history() if v.version <= version],
        "returns": episode_returns(store, version),
    }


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
    ref: Annotated[
        str,
        typer.Argument(
            metavar="PATH[@VERSION]",
            help="Dataset folder, optionally @VERSION.",
            show_default=False,
        ),
    ],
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


def register(app: typer.Typer) -> None:
    """Add the ``datasets`` group to the main app."""
    app.add_typer(datasets_app, name="datasets")
