"""Which columns of a log fill each store field: the ``--map`` items, their checks, and the
exact record of what was taken from where.

``--map SPEC=FIELD`` takes FIELD from columns: SPEC is one column (``r=reward``), a comma
list stacked in order (``x,y,theta=obs``), or a pattern with ``*`` for a number
(``s*=obs``). Two more forms:

- ``--map COLUMN=done``: one done flag (Gymnasium's ``terminated or truncated``), split
  by ``done_means`` (:mod:`~rehearsal_data.data.sources.ticks`); it then fills both
  flags, so neither may be mapped besides;
- ``--map FLAG=true|false``: a constant flag (``--map truncated=false`` for a log of a
  system that has no time limit); only ``terminated`` and ``truncated`` take constants.

Every field is resolved before anything is read, and **all** that is missing is said in
one message. Each column fills one field: a column mapped to two (``done=terminated``
with ``done=truncated``) is refused, with the done form as the fix.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rehearsal_data.data.schema import REQUIRED_COLUMNS, VECTOR_COLUMNS
from rehearsal_data.data.sources import columns
from rehearsal_data.data.sources.base import IngestOptions
from rehearsal_data.data.sources.ticks import DONE_MEANINGS, NEXT_OBS_RULES
from rehearsal_data.errors import InputError

__all__ = ["FIELDS", "FLAG_FIELDS", "Resolved", "check_options", "parse_mapping", "resolve"]

#: The store fields a file column can fill (``done`` fills both flags).
FIELDS = (*REQUIRED_COLUMNS, "done", "info")
FLAG_FIELDS = ("terminated", "truncated")
_CONSTANTS = {"true": True, "false": False}
_DONE_FIX = "map a single done column as --map COLUMN=done with --done-means " + "|".join(
    DONE_MEANINGS
)


def parse_mapping(
    items: list[str] | tuple[str, ...],
) -> tuple[tuple[tuple[str, str], ...], tuple[tuple[str, bool], ...]]:
    """Parse ``--map`` items into ``(spec, field)`` pairs and ``(flag, value)`` constants.

    Raises:
        InputError: a malformed item, an unknown field, a field given twice, a column
            given to two fields, a constant for a field that is not a flag, or done with
            a flag besides.
    """
    pairs: list[tuple[str, str]] = []
    consts: list[tuple[str, bool]] = []
    given: dict[str, str] = {}  # field -> the item that gave it
    for item in items:
        spec, sep, fld = item.rpartition("=")
        spec, fld = spec.strip(), fld.strip()
        if not sep or not spec or not fld:
            raise InputError(f"--map expects COLUMN=FIELD or FLAG=true|false, got {item!r}")
        if fld.lower() in _CONSTANTS:
            if spec not in FLAG_FIELDS:
                raise InputError(
                    f"--map {item!r}: a constant is for a flag ({' or '.join(FLAG_FIELDS)}), "
                    f"not {spec!r}"
                )
            fld, const = spec, _CONSTANTS[fld.lower()]
        elif fld not in FIELDS:
            raise InputError(
                f"--map {item!r}: unknown field {fld!r}; expected one of {', '.join(FIELDS)}, "
                "or FLAG=true|false"
            )
        else:
            const = None
        if fld in given:
            raise InputError(
                f"--map: field {fld!r} is mapped more than once ({given[fld]!r} and {item!r})"
            )
        given[fld] = item
        if const is None:
            other = next((f for s, f in pairs if s == spec), None)
            if other is not None:
                fix = f"; {_DONE_FIX}" if {other, fld} == set(FLAG_FIELDS) else ""
                raise InputError(
                    f"--map: column {spec!r} is mapped to both {other!r} and {fld!r}; each "
                    f"column fills one field{fix}"
                )
            pairs.append((spec, fld))
        else:
            consts.append((fld, const))
    flags = [f for f in FLAG_FIELDS if f in given]
    if "done" in given and flags:
        raise InputError(
            f"--map {given['done']!r} fills both terminated and truncated; do not also give "
            f"{' and '.join(repr(given[f]) for f in flags)}"
        )
    return tuple(pairs), tuple(consts)


def check_options(options: IngestOptions) -> None:
    """Refuse file options that contradict each other, before any file is read."""
    if options.done_means is not None and options.done_means not in DONE_MEANINGS:
        raise InputError(
            f"--done-means {options.done_means!r}: expected one of {', '.join(DONE_MEANINGS)}"
        )
    if options.next_obs not in NEXT_OBS_RULES:
        raise InputError(
            f"--next-obs {options.next_obs!r}: expected one of {', '.join(NEXT_OBS_RULES)}"
        )
    steps = options.max_episode_steps
    if steps is not None and steps < 1:
        raise InputError(f"--max-episode-steps must be at least 1, got {steps}")
    if steps is not None and options.done_means != "auto":
        raise InputError(
            "--max-episode-steps applies only with --done-means auto (it tells a truncation "
            "from a termination)"
        )
    if options.done_means == "auto" and steps is None:
        raise InputError(
            "--done-means auto needs --max-episode-steps N: a done at step N-1 (counting "
            "from 0) is truncated, an earlier one terminated"
        )
    mapped = {f for _, f in options.mapping}
    if options.next_obs != "column" and "next_obs" in mapped:
        raise InputError(
            f"--next-obs {options.next_obs} derives next_obs from the next row; it cannot "
            "also be mapped to a column (give one of them)"
        )
    uses_done = options.done_means is not None or "done" in mapped
    if uses_done and mapped & set(FLAG_FIELDS):
        raise InputError(
            "a done column fills both flags; terminated/truncated cannot also be mapped "
            "(give one of them)"
        )
    if uses_done and options.constants:
        raise InputError(
            "a done column fills both flags; a constant "
            f"--map {options.constants[0][0]}=... cannot be given besides"
        )


@dataclass
class Resolved:
    """The columns each field comes from in one file.

    Attributes:
        columns: field -> the file's columns it is read from (in order).
        record: field -> what the version records for it: ``{"columns": [...]}`` (plus
            ``"map"``: the spec given), ``{"constant": bool}``, or ``{"derived": ...}``.
        done: the done column's field key (``"done"``) when flags come from one.
    """

    columns: dict[str, list[str]] = field(default_factory=dict)
    record: dict[str, dict[str, Any]] = field(default_factory=dict)
    done: bool = False


def resolve(names: list[str], options: IngestOptions, where: str) -> Resolved:
    """Resolve every field of a file with columns ``names``.

    Raises:
        InputError: one message listing every field without a column, every mapped column
            that is not there, and every other contradiction; then the file's columns.
    """
    by_field = {f: s for s, f in options.mapping}
    constants = dict(options.constants)
    out = Resolved()
    problems: list[str] = []
    missing: list[str] = []

    def find(fld: str) -> list[str] | None:
        """The columns for ``fld``; [] when it has none; None after a problem."""
        spec = by_field.get(fld)
        if spec is not None:
            if "*" in spec:
                found = columns.numbered(names, spec, where, None)
                if not found:
                    problems.append(f"--map {spec}={fld} matches no column")
                    return None
                return found
            cols = [c.strip() for c in spec.split(",")]
            absent = [c for c in cols if c not in names]
            if absent:
                problems.append(f"--map {spec}={fld} names missing column(s) {absent}")
                return None
            return cols
        if fld in names:
            return [fld]
        if fld in VECTOR_COLUMNS:
            return columns.numbered(names, f"{fld}_*", where, None)
        return []

    def take(fld: str) -> None:
        cols = find(fld)
        if cols == []:
            missing.append(fld)
        elif cols is not None:
            out.columns[fld] = cols
            rec: dict[str, Any] = {"columns": cols}
            if fld in by_field:
                rec["map"] = by_field[fld]
            out.record[fld] = rec

    for fld in ("episode_id", "step", "obs", "action", "reward"):
        take(fld)
    if options.next_obs == "column":
        take("next_obs")
    else:
        present = find("next_obs")
        if present:
            problems.append(
                f"--next-obs {options.next_obs}: the file has next_obs column(s) {present}; "
                "use them (drop --next-obs) or remove them"
            )
        out.record["next_obs"] = {"derived": options.next_obs}
    done_cols = find("done") if ("done" in by_field or options.done_means is not None) else []
    if "done" in by_field or options.done_means is not None:
        out.done = True
        if done_cols == []:
            problems.append(
                f"--done-means {options.done_means} needs a done column (a column 'done', "
                "or --map COLUMN=done)"
            )
        elif done_cols is not None:
            if options.done_means is None:
                problems.append(
                    f"column {done_cols[0]!r} for 'done': say what a done is with "
                    f"--done-means {'|'.join(DONE_MEANINGS)} (auto: truncated at "
                    "--max-episode-steps, else terminated)"
                )
            out.columns["done"] = done_cols
            present = [f for f in FLAG_FIELDS if f in names]
            if present:
                problems.append(
                    f"a done column is used, but the file also has {present}: use those "
                    "(drop the done mapping) or map done alone from a file without them"
                )
            rule: dict[str, Any] = {
                "derived": "done",
                "columns": done_cols,
                "done_means": options.done_means,
            }
            if options.max_episode_steps is not None:
                rule["max_episode_steps"] = options.max_episode_steps
            for f in FLAG_FIELDS:
                out.record[f] = dict(rule)
    else:
        for f in FLAG_FIELDS:
            if f in constants:
                out.record[f] = {"constant": constants[f]}
            else:
                take(f)
    if options.keep_info:
        take("info")
    if missing or problems:
        said = "; ".join([*problems, *_missing(missing, names)])
        raise InputError(f"{where}: {said}; the file has {names}")
    _one_field_per_column(out.columns, where)
    return out


def _missing(missing: list[str], names: list[str]) -> list[str]:
    if not missing:
        return []
    hints = []
    if "next_obs" in missing:
        hints.append("per-tick logs: --next-obs next-row takes next_obs from the next row")
    if set(missing) & set(FLAG_FIELDS):
        if "done" in names:
            hints.append(f"the file has a 'done' column: --done-means {'|'.join(DONE_MEANINGS)}")
        hints.append("a flag that never happens: --map truncated=false")
    hint = f" ({'; '.join(hints)})" if hints else ""
    if len(missing) == 1:
        fld = missing[0]
        vec = f", flat columns {fld}_0..{fld}_k" if fld in VECTOR_COLUMNS else ""
        return [
            f"no column for field '{fld}' (expected a column '{fld}'{vec}, or --map "
            f"COLUMN={fld}){hint}"
        ]
    listed = ", ".join(repr(f) for f in missing)
    return [
        f"no column for fields {listed} (expected columns of those names, flat columns "
        f"FIELD_0..FIELD_k for vectors, or --map COLUMN=FIELD){hint}"
    ]


def _one_field_per_column(taken: dict[str, list[str]], where: str) -> None:
    owner: dict[str, str] = {}
    for fld, cols in taken.items():
        for c in cols:
            if c in owner and owner[c] != fld:
                fix = f"; {_DONE_FIX}" if {owner[c], fld} == set(FLAG_FIELDS) else ""
                raise InputError(
                    f"{where}: column {c!r} is taken for both {owner[c]!r} and {fld!r}; each "
                    f"column fills one field{fix}"
                )
            owner[c] = fld
