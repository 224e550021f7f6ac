"""Parquet and CSV logs: a file, or a folder of them, read into the store's layout.

A file needs no mapping when it has the store's columns — ``episode_id, step, obs,
action, reward, next_obs, terminated, truncated`` — with each vector either one column
of lists (Parquet ``list``/``fixed_size_list``; in CSV a JSON list such as
``"[0.1, 0.2]"``) or flat numbered columns ``obs_0 … obs_k`` (ordered by number, so
``obs_10`` follows ``obs_9``). Other names are mapped with ``--map SPEC=FIELD``, where
SPEC is one column (``r=reward``), a comma list stacked in order
(``x,y,theta=obs``), or a prefix with ``*`` standing for the number (``s*=obs`` takes
``s0, s1, …``); a single done column and constant flags are mapped too
(:mod:`~rehearsal_data.data.sources.mapping`), and per-tick logs without next_obs take it
from the next row (:mod:`~rehearsal_data.data.sources.ticks`).

Rules, chosen so nothing is guessed silently:

- ``episode_id`` and ``step`` are required; rows are ordered by (episode, step), and
  each episode's steps must run k, k+1, k+2, … without gaps. k is usually 0; a log that
  began mid-episode, or the piece after a cut that the trainer's recorder stores (and
  ``datasets export`` writes), starts later. Episode ids may be any type
  (integers, strings); they are keys only — the store numbers episodes itself. In a
  folder, episodes are keyed per file (the same id in two files is two episodes).
- ``terminated``/``truncated`` are booleans, or integers holding only 0 and 1.
- No nulls anywhere; no NaN or infinity.
- Columns that are neither stored nor mapped are ignored and listed in the result's notes.
- In a folder, files and folders whose names start with ``_`` or ``.`` are skipped (as
  pyarrow.dataset does: ``_SUCCESS``, ``_temporary/``), and a Delta table is refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from rehearsal_data.data.schema import PARQUET_META_KEY, VECTOR_COLUMNS
from rehearsal_data.data.sources import columns, mapping, ticks
from rehearsal_data.data.sources.base import (
    Advance,
    IngestOptions,
    IngestResult,
    Transitions,
    commit_block,
    infer_spaces,
    no_progress,
)
from rehearsal_data.data.spaces import space_from_dict
from rehearsal_data.data.spaces_file import read_spaces_file
from rehearsal_data.errors import InputError

__all__ = ["FIELDS", "SUFFIXES", "FileData", "find_files", "ingest", "parse_mapping", "read_files"]

FIELDS = mapping.FIELDS
parse_mapping = mapping.parse_mapping
VECTOR_FIELDS = VECTOR_COLUMNS
SUFFIXES = (".parquet", ".csv")


@dataclass
class FileData:
    """What a file source read.

    Attributes:
        block: every transition, ordered by (episode, step).
        integer_actions: the action came from one integer-typed column (see ``infer_spaces``).
        files: the files read, in order.
        notes: remarks for the user (e.g. ignored columns).
        recorded: the dataset record every file carries when they are all exports of one
            dataset's spaces (``rehearsal datasets export``), else None.
        fields: what each store field was taken from (see :class:`mapping.Resolved`), the
            same for every file, or ``{"per_file": {file: fields}}`` when files differ.
        dropped_rows: rows that are not transitions (the last row of each episode when
            next_obs comes from the next row).
    """

    block: Transitions
    integer_actions: bool
    files: list[Path]
    notes: list[str]
    recorded: dict[str, Any] | None = None
    fields: dict[str, Any] | None = None
    dropped_rows: int = 0


def find_files(path: Path) -> list[Path]:
    """The .parquet/.csv files a source path names (a folder is searched recursively).

    Raises:
        InputError: when the path is missing, has another suffix, or the folder holds none.
    """
    if not path.exists():
        raise InputError(f"source file {str(path)!r} does not exist")
    if path.is_file():
        if path.suffix.lower() not in SUFFIXES:
            raise InputError(
                f"source file {str(path)!r}: expected a .parquet or .csv file, got suffix {path.suffix!r}"
            )
        return [path]
    if (path / "_delta_log").is_dir():
        raise InputError(
            f"source folder {str(path)!r} is a Delta table (a rehearsal dataset?), not a folder "
            "of logs; read it with TransitionStore.open, or point at the files themselves"
        )
    found = sorted(
        p
        for p in path.rglob("*")
        if p.is_file()
        and p.suffix.lower() in SUFFIXES
        # Like pyarrow.dataset: "_SUCCESS", "_temporary/", ".hidden" are not data.
        and not any(part.startswith(("_", ".")) for part in p.relative_to(path).parts)
    )
    if not found:
        raise InputError(f"source folder {str(path)!r} holds no .parquet or .csv files")
    return found


def read_files(path: Path, options: IngestOptions | None = None) -> FileData:
    """Read a file or folder into one block of transitions.

    Args:
        path: a .parquet/.csv file or a folder of them.
        options: the file options (``mapping``, ``constants``, ``done_means``,
            ``max_episode_steps``, ``next_obs``, ``keep_info``); default: none.

    Raises:
        InputError: naming the file and column for anything that does not fit.
    """
    options = options or IngestOptions()
    mapping.check_options(options)
    files = find_files(path)
    blocks: list[Transitions] = []
    notes: list[str] = []
    integer_actions = True
    offset, dropped = 0, 0
    records = []
    per_file: dict[str, dict[str, Any]] = {}
    for file in files:
        table = _read_table(file)
        records.append(_export_record(table, file))
        read = _to_block(table, file, options)
        block = read.block
        block.episode_id = block.episode_id + offset
        offset += block.n_episodes
        integer_actions = integer_actions and read.integer_action
        blocks.append(block)
        per_file[str(file)] = read.fields
        dropped += read.dropped
        ignored = read.ignored
        if records[-1] is not None:  # an export's "source" column: the new version tags anew
            ignored = [c for c in ignored if c != "source"]
        if ignored:
            notes.append(f"{file.name}: ignored columns {', '.join(ignored)}")
        notes.extend(f"{file.name}: {note}" for note in read.notes)
    first = records[0] if records else None
    recorded = (
        first
        if first is not None and all(r is not None and _same_spaces(r, first) for r in records)
        else None
    )
    described = list(per_file.values())
    fields = described[0] if all(d == described[0] for d in described) else {"per_file": per_file}
    return FileData(
        Transitions.concat(blocks), integer_actions, files, notes, recorded, fields, dropped
    )


def _export_record(table: pa.Table, file: Path) -> dict[str, Any] | None:
    """The dataset record an exported Parquet file carries in its metadata, or None."""
    raw = (table.schema.metadata or {}).get(PARQUET_META_KEY)
    if raw is None:
        return None
    try:
        record = json.loads(raw)
        space_from_dict(record["observation_space"]), space_from_dict(record["action_space"])
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(
            f"source file {str(file)!r}: its {PARQUET_META_KEY.decode()!r} metadata is not a "
            f"rehearsal export's record ({type(exc).__name__}: {exc})"
        ) from None
    return record


def _same_spaces(a: dict[str, Any], b: dict[str, Any]) -> bool:
    keys = ("observation_space", "action_space", "env_id")
    return all(a.get(k) == b.get(k) for k in keys)


def ingest(
    path: str, dataset: Path, options: IngestOptions, advance: Advance = no_progress
) -> IngestResult:
    """Append a file or folder of transitions to ``dataset`` as one version.

    The spaces come, in this order, from ``--env`` or a ``--spaces`` file (either checked
    against an existing dataset's; not both), from the existing dataset (the data must fit them), from the record a
    ``rehearsal datasets export`` file carries (its dataset's spaces and env id, inferred
    or not as they were), or are inferred from the data and recorded as inferred (see
    :func:`~rehearsal_data.data.sources.base.infer_spaces`).

    Raises:
        InputError: the files cannot be read or mapped, or the data does not fit the spaces.
    """
    from rehearsal_data.data.env_spec import make_env
    from rehearsal_data.data.store import TransitionStore

    if options.env_id is not None and options.spaces_file is not None:
        raise InputError("--env and --spaces both give the spaces; give one of them, not both")
    declared = read_spaces_file(options.spaces_file) if options.spaces_file else None
    data = read_files(Path(path), options)
    advance(len(data.block))
    env_id, inferred = options.env_id, False
    if options.env_id is not None:
        env = make_env(options.env_id, flag="--env ")
        obs_space, act_space = env.observation_space, env.action_space
        env.close()
        spaces_from = "env"
    elif declared is not None:
        obs_space, act_space = declared
        spaces_from = "file"
    elif TransitionStore.exists(dataset):
        store = TransitionStore.open(dataset)
        obs_space, act_space, env_id = store.observation_space, store.action_space, store.env_id
        spaces_from = "dataset"
    elif data.recorded is not None:  # an export: the spaces it was made with, as they were
        obs_space = space_from_dict(data.recorded["observation_space"])
        act_space = space_from_dict(data.recorded["action_space"])
        env_id = data.recorded.get("env_id")
        inferred = bool(data.recorded.get("spaces_inferred", False))
        spaces_from = "export"
    else:
        obs_space, act_space = infer_spaces(data.block, data.integer_actions)
        inferred = True
        spaces_from = "inferred"
    source = {
        "kind": "file",
        "path": str(path),
        "files": [str(f) for f in data.files],
        **source_record(options, data),
        "spaces": spaces_from,
    }
    if options.env_id is not None:
        source["env_id"] = options.env_id
    if options.spaces_file is not None:
        source["spaces_file"] = str(options.spaces_file)
    return commit_block(
        dataset,
        data.block,
        obs_space,
        act_space,
        env_id,
        source,
        spaces_inferred=inferred,
        notes=tuple(data.notes),
    )


def source_record(options: IngestOptions, data: FileData) -> dict[str, Any]:
    """What a file version records of how its rows were made (exact: every mapping item,
    constant, derived field and the done rule).

    Returns:
        ``mapping``: the ``--map`` items as given, ``[[spec, field], ...]``;
        ``constants``: ``{flag: bool}``; ``done``: ``{"means", "max_episode_steps"}`` or
        None; ``next_obs``: the rule (``"column"``, ``"next-row"``, ``"next-row-final"``);
        ``fields``: per store field, what it was taken from (:class:`mapping.Resolved`);
        ``dropped_rows``: rows that are not transitions.
    """
    uses_done = options.done_means is not None or any(f == "done" for _, f in options.mapping)
    return {
        "mapping": [[spec, fld] for spec, fld in options.mapping],
        "constants": dict(options.constants),
        "done": (
            {"means": options.done_means, "max_episode_steps": options.max_episode_steps}
            if uses_done
            else None
        ),
        "next_obs": options.next_obs,
        "fields": data.fields,
        "dropped_rows": data.dropped_rows,
    }


def _read_table(file: Path) -> pa.Table:
    try:
        table = pq.read_table(file) if file.suffix.lower() == ".parquet" else pacsv.read_csv(file)
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputError(
            f"source file {str(file)!r} cannot be read: {' '.join(str(exc).split())}"
        ) from None
    if table.num_rows == 0:
        raise InputError(f"source file {str(file)!r} holds no rows (an empty source)")
    return table


@dataclass
class _Read:
    """One file read: the block and what the file source reports about it."""

    block: Transitions
    integer_action: bool
    ignored: list[str]
    fields: dict[str, Any]
    notes: list[str]
    dropped: int


def _to_block(table: pa.Table, file: Path, options: IngestOptions) -> _Read:
    """Pull each field out of ``table`` by the resolved mapping and the per-tick rules."""
    where = f"source file {str(file)!r}"
    got = mapping.resolve(table.column_names, options, where)
    cols = got.columns
    episode_raw = columns.scalar(table, cols["episode_id"], where, "episode_id")
    episode = np.asarray(pd.factorize(episode_raw, sort=False)[0], dtype=np.int64)
    step = columns.integers(table, cols["step"], where, "step")
    final: np.ndarray | None = None
    if options.next_obs == "next-row-final":
        # A final-state row is not a step: its action and reward may be empty (or NaN).
        by_step = np.lexsort((step, episode))
        final = by_step[ticks.episode_last_rows(episode[by_step])]
        table = _blank_final_rows(table, [*cols["action"], *cols["reward"]], final)
    vectors: dict[str, np.ndarray] = {}
    for fld in ("obs", "action", "next_obs"):
        if fld in cols:
            vectors[fld] = columns.vector(table, cols[fld], where, fld)
    integer_action = len(cols["action"]) == 1 and columns.is_integer_type(
        table.column(cols["action"][0]).type
    )
    if "next_obs" in vectors and vectors["obs"].shape[1] != vectors["next_obs"].shape[1]:
        raise InputError(
            f"{where}: obs has {vectors['obs'].shape[1]} values per row but next_obs has {vectors['next_obs'].shape[1]}"
        )
    reward = columns.floats(table, cols["reward"], where, "reward")
    if final is not None:
        vectors["action"][final], reward[final] = 0.0, 0.0
    n = len(step)
    flags: dict[str, np.ndarray] = {}
    for fld in (*mapping.FLAG_FIELDS, "done"):
        if fld in cols:
            flags[fld] = columns.flags(table, cols[fld], where, fld)
        elif "constant" in got.record.get(fld, {}):
            flags[fld] = np.full(n, bool(got.record[fld]["constant"]))
    info = None
    if options.keep_info:
        col = table.column(cols["info"][0])
        if not pa.types.is_string(col.type) and not pa.types.is_large_string(col.type):
            raise InputError(
                f"{where}: column {cols['info'][0]!r} for 'info' must hold JSON strings, got {col.type}"
            )
        info = np.asarray(col.to_pylist(), dtype=object)

    # Before sorting, so the message names the file's own row and episode id; infer_spaces
    # needs finite values, and this is the better message than the store's.
    columns.check_finite(vectors, reward, step, episode_raw, where)
    sort = np.lexsort((step, episode))  # stable: by episode, then step
    # Already in order (the usual case): a slice, so no copies of the data.
    order: np.ndarray | slice = slice(None) if (np.diff(sort) == 1).all() else sort
    episode, step = episode[order], step[order]
    columns.check_steps(episode, step, episode_raw[order], where)
    rows = {
        "obs": vectors["obs"][order],
        "action": vectors["action"][order],
        "reward": reward[order],
        **{f: v[order] for f, v in flags.items()},
    }
    if "next_obs" in vectors:
        rows["next_obs"] = vectors["next_obs"][order]
    if info is not None:
        rows["info"] = info[order]
    notes: list[str] = []
    dropped = 0
    if options.next_obs == "next-row" and "done" in flags and options.max_episode_steps:
        ticks.check_limit(step, options.max_episode_steps, where)  # the dropped rows are steps
    if options.next_obs != "column":
        flagged = np.zeros(n, dtype=bool)
        for f in flags:
            flagged |= rows[f]
        derived = ticks.next_obs_from_rows(episode, rows["obs"], flagged, options.next_obs)
        keep, take = derived.keep, derived.flags_from
        moved = {f: rows[f][take] for f in flags}
        rows = {k: v[keep] for k, v in rows.items()}
        rows.update(moved)
        rows["next_obs"] = derived.next_obs
        # Renumber: an episode of one row is gone, and ids must stay 0..E-1 for the offset.
        episode = np.unique(episode[keep], return_inverse=True)[1].astype(np.int64)
        step = step[keep]
        dropped = derived.dropped
        notes.append(_next_obs_note(options.next_obs, derived))
    if "done" in flags:
        means = str(options.done_means)
        rows["terminated"], rows["truncated"] = ticks.resolve_done(
            rows.pop("done"), step, means, options.max_episode_steps, where
        )
        notes.append(
            f"done column {cols['done'][0]!r} as {means}: {int(rows['terminated'].sum())} "
            f"terminated, {int(rows['truncated'].sum())} truncated"
        )
    block = Transitions(
        episode_id=episode,
        step=step,
        obs=rows["obs"],
        action=rows["action"],
        reward=rows["reward"],
        next_obs=rows["next_obs"],
        terminated=rows["terminated"],
        truncated=rows["truncated"],
        info=rows.get("info"),
    )
    used = {c for cs in cols.values() for c in cs}
    ignored = [c for c in table.column_names if c not in used]
    return _Read(block, integer_action, ignored, got.record, notes, dropped)


def _blank_final_rows(table: pa.Table, names: list[str], rows: np.ndarray) -> pa.Table:
    """``table`` with nulls in scalar columns ``names`` at ``rows`` set to 0 (unused values)."""
    mask = np.zeros(table.num_rows, dtype=bool)
    mask[rows] = True
    for name in dict.fromkeys(names):
        col = table.column(name)
        if not col.null_count or not (
            pa.types.is_integer(col.type) or pa.types.is_floating(col.type)
        ):
            continue
        filled = pc.if_else(pa.array(mask), pa.scalar(0, col.type), col.combine_chunks())
        table = table.set_column(table.column_names.index(name), name, filled)
    return table


def _next_obs_note(rule: str, derived: ticks.NextObs) -> str:
    if rule == "next-row":
        text = (
            f"next_obs taken from the next row; the last row of each episode has none and "
            f"was dropped ({derived.dropped} rows"
        )
        if derived.dropped_flagged:
            text += f", {derived.dropped_flagged} of them with an end flag, now lost"
        text += ")"
    else:
        text = (
            f"next_obs taken from the next row; the last row of each episode is its final "
            f"state ({derived.dropped} rows: the next_obs and flags of the step before)"
        )
    if derived.episodes_lost:
        text += f"; {derived.episodes_lost} episodes of a single row left no transition"
    return text
