"""Parquet and CSV logs: a file, or a folder of them, read into the store's layout.

A file needs no mapping when it has the store's columns — ``episode_id, step, obs,
action, reward, next_obs, terminated, truncated`` — with each vector either one column
of lists (Parquet ``list``/``fixed_size_list``; in CSV a JSON list such as
``"[0.1, 0.2]"``) or flat numbered columns ``obs_0 … obs_k`` (ordered by number, so
``obs_10`` follows ``obs_9``). Other names are mapped with ``--map SPEC=FIELD``, where
SPEC is one column (``done=terminated``), a comma list stacked in order
(``x,y,theta=obs``), or a prefix with ``*`` standing for the number (``s*=obs`` takes
``s0, s1, …``).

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
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from rehearsal_data.data.schema import PARQUET_META_KEY, REQUIRED_COLUMNS, VECTOR_COLUMNS
from rehearsal_data.data.sources import columns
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
from rehearsal_data.errors import InputError

__all__ = ["FIELDS", "SUFFIXES", "FileData", "find_files", "ingest", "parse_mapping", "read_files"]

#: The store fields a file column can fill.
FIELDS = (*REQUIRED_COLUMNS, "info")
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
    """

    block: Transitions
    integer_actions: bool
    files: list[Path]
    notes: list[str]
    recorded: dict[str, Any] | None = None


def parse_mapping(items: list[str] | tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    """Parse ``--map SPEC=FIELD`` options into ``(spec, field)`` pairs.

    Raises:
        InputError: on a malformed item, an unknown field, or a field mapped twice.
    """
    pairs: list[tuple[str, str]] = []
    seen: set[str] = set()
    for item in items:
        spec, sep, fld = item.rpartition("=")
        spec, fld = spec.strip(), fld.strip()
        if not sep or not spec or not fld:
            raise InputError(f"--map expects COLUMN=FIELD, got {item!r}")
        if fld not in FIELDS:
            raise InputError(
                f"--map {item!r}: unknown field {fld!r}; expected one of {', '.join(FIELDS)}"
            )
        if fld in seen:
            raise InputError(f"--map: field {fld!r} is mapped more than once")
        seen.add(fld)
        pairs.append((spec, fld))
    return tuple(pairs)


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


def read_files(
    path: Path, mapping: tuple[tuple[str, str], ...] = (), keep_info: bool = False
) -> FileData:
    """Read a file or folder into one block of transitions.

    Args:
        path: a .parquet/.csv file or a folder of them.
        mapping: ``(spec, field)`` pairs from :func:`parse_mapping`.
        keep_info: keep the ``info`` column (JSON strings); without it the column is ignored.

    Raises:
        InputError: naming the file and column for anything that does not fit.
    """
    files = find_files(path)
    blocks: list[Transitions] = []
    notes: list[str] = []
    integer_actions = True
    offset = 0
    records = []
    for file in files:
        table = _read_table(file)
        records.append(_export_record(table, file))
        block, is_int, ignored = _to_block(table, file, dict((f, s) for s, f in mapping), keep_info)
        block.episode_id = block.episode_id + offset
        offset += block.n_episodes
        integer_actions = integer_actions and is_int
        blocks.append(block)
        if records[-1] is not None:  # an export's "source" column: the new version tags anew
            ignored = [c for c in ignored if c != "source"]
        if ignored:
            notes.append(f"{file.name}: ignored columns {', '.join(ignored)}")
    first = records[0] if records else None
    recorded = (
        first
        if first is not None and all(r is not None and _same_spaces(r, first) for r in records)
        else None
    )
    return FileData(Transitions.concat(blocks), integer_actions, files, notes, recorded)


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

    The spaces come, in this order, from ``--env`` (checked against an existing
    dataset's), from the existing dataset (the data must fit them), from the record a
    ``rehearsal datasets export`` file carries (its dataset's spaces and env id, inferred
    or not as they were), or are inferred from the data and recorded as inferred (see
    :func:`~rehearsal_data.data.sources.base.infer_spaces`).

    Raises:
        InputError: the files cannot be read or mapped, or the data does not fit the spaces.
    """
    from rehearsal_data.data.sources.gym import make_env
    from rehearsal_data.data.store import TransitionStore

    data = read_files(Path(path), options.mapping, options.keep_info)
    advance(len(data.block))
    env_id, inferred = options.env_id, False
    if options.env_id is not None:
        env = make_env(options.env_id, flag="--env ")
        obs_space, act_space = env.observation_space, env.action_space
        env.close()
        spaces_from = "env"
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
        "mapping": {spec: fld for spec, fld in options.mapping},
        "spaces": spaces_from,
    }
    if options.env_id is not None:
        source["env_id"] = options.env_id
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


def _to_block(
    table: pa.Table, file: Path, by_field: dict[str, str], keep_info: bool
) -> tuple[Transitions, bool, list[str]]:
    """Pull each field out of ``table``; returns (block, integer action, ignored columns)."""
    where = f"source file {str(file)!r}"
    used: set[str] = set()

    def columns_for(fld: str) -> list[str]:
        spec = by_field.get(fld)
        names = table.column_names
        if spec is not None:
            if "*" in spec:
                return columns.numbered(names, spec, where, f"--map {spec}={fld}")
            cols = [c.strip() for c in spec.split(",")] if "," in spec else [spec]
            missing = [c for c in cols if c not in names]
            if missing:
                raise InputError(
                    f"{where}: --map {spec}={fld} names missing column(s) {missing}; the file has {names}"
                )
            return cols
        if fld in names:
            return [fld]
        if fld in VECTOR_FIELDS:
            flat = columns.numbered(names, f"{fld}_*", where, None)
            if flat:
                return flat
        return []

    def need(fld: str) -> list[str]:
        cols = columns_for(fld)
        if not cols:
            vec = f", flat columns {fld}_0..{fld}_k" if fld in VECTOR_FIELDS else ""
            raise InputError(
                f"{where}: no column for field '{fld}' (expected a column '{fld}'{vec}, "
                f"or --map COLUMN={fld}); the file has {table.column_names}"
            )
        used.update(cols)
        return cols

    vectors: dict[str, np.ndarray] = {}
    integer_action = False
    for fld in VECTOR_FIELDS:
        cols = need(fld)
        vectors[fld] = columns.vector(table, cols, where, fld)
        if fld == "action":
            integer_action = len(cols) == 1 and columns.is_integer_type(table.column(cols[0]).type)
    if vectors["obs"].shape[1] != vectors["next_obs"].shape[1]:
        raise InputError(
            f"{where}: obs has {vectors['obs'].shape[1]} values per row but next_obs has {vectors['next_obs'].shape[1]}"
        )
    episode_raw = columns.scalar(table, need("episode_id"), where, "episode_id")
    episode = np.asarray(pd.factorize(episode_raw, sort=False)[0], dtype=np.int64)
    step = columns.integers(table, need("step"), where, "step")
    reward = columns.floats(table, need("reward"), where, "reward")
    terminated = columns.flags(table, need("terminated"), where, "terminated")
    truncated = columns.flags(table, need("truncated"), where, "truncated")
    info = None
    if keep_info:
        info_cols = need("info")
        col = table.column(info_cols[0])
        if not pa.types.is_string(col.type) and not pa.types.is_large_string(col.type):
            raise InputError(
                f"{where}: column {info_cols[0]!r} for 'info' must hold JSON strings, got {col.type}"
            )
        info = np.asarray(col.to_pylist(), dtype=object)

    # Before sorting, so the message names the file's own row and episode id; infer_spaces
    # needs finite values, and this is the better message than the store's.
    _check_finite(vectors, reward, step, episode_raw, where)
    sort = np.lexsort((step, episode))  # stable: by episode, then step
    # Already in order (the usual case): a slice, so no copies of the data.
    order: np.ndarray | slice = slice(None) if (np.diff(sort) == 1).all() else sort
    episode, step = episode[order], step[order]
    _check_steps(episode, step, episode_raw[order], where)
    block = Transitions(
        episode_id=episode,
        step=step,
        obs=vectors["obs"][order],
        action=vectors["action"][order],
        reward=reward[order],
        next_obs=vectors["next_obs"][order],
        terminated=terminated[order],
        truncated=truncated[order],
        info=info[order] if info is not None else None,
    )
    ignored = [c for c in table.column_names if c not in used]
    return block, integer_action, ignored


def _check_finite(
    vectors: dict[str, np.ndarray],
    reward: np.ndarray,
    step: np.ndarray,
    episode_raw: np.ndarray,
    where: str,
) -> None:
    """Refuse NaN or infinity, naming the field, the file's row, its episode and step."""
    for name, values in (*vectors.items(), ("reward", reward)):
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            got = values[row].tolist() if values.ndim > 1 else float(values[row])
            raise InputError(
                f"{where}: field '{name}' must be finite, got {got} at row {row} "
                f"(episode {_show(episode_raw[row])}, step {int(step[row])})"
            )


def _show(value: object) -> str:
    """An episode id as the user wrote it (``7``, ``'run-3'``), not numpy's repr."""
    return repr(value.item() if isinstance(value, np.generic) else value)


def _check_steps(episode: np.ndarray, step: np.ndarray, raw_ids: np.ndarray, where: str) -> None:
    """Each episode's steps, sorted, must be exactly k, k+1, …, k+T-1 (k ≥ 0 its first)."""
    starts = np.r_[True, episode[1:] != episode[:-1]]
    first_row = np.maximum.accumulate(np.where(starts, np.arange(len(step)), 0))
    if (step[starts] < 0).any():
        i = int(np.flatnonzero(starts)[np.argmax(step[starts] < 0)])
        raise InputError(
            f"{where}: episode {_show(raw_ids[i])} starts at step {int(step[i])}; steps count from 0"
        )
    expected = step[first_row] + np.arange(len(step)) - first_row
    bad = step != expected
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{where}: episode {_show(raw_ids[i])} must have consecutive steps without gaps "
            f"or repeats, expected step {int(expected[i])}, got {int(step[i])}"
        )
