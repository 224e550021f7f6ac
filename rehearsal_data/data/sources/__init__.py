"""Sources: everything ``rehearsal ingest`` can read, behind one call.

A source is named by a string, as on the command line:

======================  =====================================================================
``gym:ENV_ID``          collect on a real Gymnasium env (random policy or a saved SB3 model)
``minari:DATASET_ID``   a local Minari dataset (``MINARI_DATASETS_PATH``), never downloaded
``PATH``                a ``.parquet``/``.csv`` file, or a folder of them
======================  =====================================================================

Example:
    >>> from rehearsal_data.data.sources import IngestOptions, ingest
    >>> ingest("gym:Pendulum-v1", "data/pendulum", IngestOptions(steps=1000, seed=0))
    IngestResult(dataset='data/pendulum', version=1, added_transitions=1000, ...)

Each kind is registered in :data:`SOURCES` with the options that apply to it; an option
given to a kind it does not apply to is refused rather than ignored.
"""

from __future__ import annotations

import importlib
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

from rehearsal_data.data.sources.base import Advance, IngestOptions, IngestResult, no_progress
from rehearsal_data.errors import InputError

__all__ = ["FORMS", "SOURCES", "IngestOptions", "IngestResult", "SourceKind", "ingest", "resolve"]

IngestFn = Callable[[str, Path, IngestOptions, Advance], IngestResult]


@dataclass(frozen=True)
class SourceKind:
    """One kind of source.

    Attributes:
        name: ``"gym"``, ``"minari"`` or ``"file"``.
        form: how it is written, e.g. ``"gym:ENV_ID"``.
        entry: ``"module:function"`` of its ingest function (imported only when used).
        options: the :class:`IngestOptions` fields that apply to it.
    """

    name: str
    form: str
    entry: str
    options: frozenset[str]

    def load(self) -> IngestFn:
        """Import the kind's ingest function."""
        module, _, attr = self.entry.partition(":")
        fn: IngestFn = getattr(importlib.import_module(module), attr)
        return fn


_PKG = "rehearsal_data.data.sources"
SOURCES: dict[str, SourceKind] = {
    "gym": SourceKind(
        "gym",
        "gym:ENV_ID",
        f"{_PKG}.gym:collect",
        frozenset(
            {"steps", "episodes", "policy", "algo", "deterministic", "vecnormalize", "seed"}
            | {"keep_info"}
        ),
    ),
    "minari": SourceKind(
        "minari", "minari:DATASET_ID", f"{_PKG}.minari:ingest", frozenset({"keep_info"})
    ),
    "file": SourceKind(
        "file",
        "a .parquet/.csv file or folder",
        f"{_PKG}.files:ingest",
        frozenset(
            {"env_id", "mapping", "constants", "done_means", "max_episode_steps", "next_obs"}
            | {"spaces_file", "keep_info"}
        ),
    ),
}
#: The valid forms of a source, for error messages.
FORMS = ", ".join(k.form for k in list(SOURCES.values())[:-1]) + ", or " + SOURCES["file"].form

#: CLI flag of each option, for messages.
_FLAGS = {
    "steps": "--steps",
    "episodes": "--episodes",
    "policy": "--policy",
    "algo": "--algo",
    "deterministic": "--deterministic",
    "vecnormalize": "--vecnormalize",
    "seed": "--seed",
    "env_id": "--env",
    "mapping": "--map",
    "constants": "--map",
    "done_means": "--done-means",
    "max_episode_steps": "--max-episode-steps",
    "next_obs": "--next-obs",
    "spaces_file": "--spaces",
    "keep_info": "--keep-info",
}
# A scheme is two or more letters, so a Windows drive ("C:\\logs") still reads as a path.
_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9_.+-]+):(.*)$")


def resolve(source: str) -> tuple[SourceKind, str]:
    """Which kind of source ``source`` names, and its target (env id, dataset id or path).

    Raises:
        InputError: for an unknown scheme, naming the valid forms.
    """
    match = _SCHEME.match(source)
    if match and not os.path.exists(source):
        scheme, target = match.group(1).lower(), match.group(2)
        if scheme in SOURCES and scheme != "file":
            return SOURCES[scheme], target
        raise InputError(f"SOURCE {source!r}: unknown scheme '{scheme}:'; expected {FORMS}")
    return SOURCES["file"], source


def ingest(
    source: str,
    dataset: str | os.PathLike[str],
    options: IngestOptions | None = None,
    advance: Advance = no_progress,
) -> IngestResult:
    """Ingest one source into the dataset at ``dataset`` (created on first ingest).

    This is the library call behind ``rehearsal ingest``: the whole ingest is one new
    version, or nothing when the input is refused.

    Args:
        source: ``gym:ENV_ID``, ``minari:DATASET_ID``, or a file/folder path.
        dataset: the dataset folder.
        options: how to ingest (defaults: 1000 random steps for gym, no infos).
        advance: progress callback.

    Raises:
        InputError: bad input of any kind (nothing is committed).
    """
    options = options or IngestOptions()
    if re.search(r"@\d+$", os.fspath(dataset)):
        head = os.fspath(dataset).rpartition("@")[0]
        raise InputError(
            f"--dataset {os.fspath(dataset)!r}: an ingest appends a new version; "
            f"give the dataset folder without '@VERSION' ({head!r})"
        )
    kind, target = resolve(source)
    defaults = IngestOptions()
    for f in fields(IngestOptions):
        if f.name not in kind.options and getattr(options, f.name) != getattr(defaults, f.name):
            takers = [k.form for k in SOURCES.values() if f.name in k.options]
            raise InputError(
                f"{_FLAGS[f.name]} applies only to {' and '.join(takers)} sources, not to {source!r}"
            )
    return kind.load()(target, Path(dataset), options, advance)
