"""What both exports share: the result object, the version to export, its record."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from rehearsal_data.data.spaces import space_to_dict
from rehearsal_data.data.store import FORMAT, TransitionStore, parse_ref
from rehearsal_data.errors import InputError

__all__ = ["ExportResult", "dataset_record", "has_info", "open_version"]


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote; ``to_json`` gives the public ``datasets export --json`` object.

    Attributes:
        dataset: the dataset's path.
        version: the version exported.
        transitions: transitions written.
        episodes: the dataset's episodes written.
        out: the Parquet file written, or None.
        minari_id: the Minari dataset id written, or None.
        minari_episodes: Minari episodes written (more than ``episodes`` when some were
            split where their observations do not follow on), or None.
        notes: remarks for the user.
    """

    dataset: str
    version: int
    transitions: int
    episodes: int
    out: str | None = None
    minari_id: str | None = None
    minari_episodes: int | None = None
    notes: tuple[str, ...] = field(default=())

    def to_json(self) -> dict[str, Any]:
        """The ``rehearsal datasets export --json`` fields (public: add, never rename)."""
        obj: dict[str, Any] = {
            "dataset": self.dataset,
            "version": self.version,
            "transitions": self.transitions,
            "episodes": self.episodes,
        }
        if self.out is not None:
            obj["out"] = self.out
        if self.minari_id is not None:
            obj["minari_id"] = self.minari_id
            obj["minari_episodes"] = self.minari_episodes
        return obj


def open_version(ref: str | os.PathLike[str]) -> tuple[TransitionStore, int, int, int]:
    """The store, the resolved version and its (transitions, episodes); refuses an empty one."""
    path, requested = parse_ref(ref)
    store = TransitionStore.open(path)
    version = store.resolve(requested)
    transitions, episodes = store.count(version)
    if transitions == 0:
        raise InputError(
            f"{path}@{version}: the version holds no transitions; nothing to export "
            f"(versions are 0..{store.version}, version 0 is the empty table)"
        )
    return store, version, transitions, episodes


def dataset_record(store: TransitionStore, version: int) -> dict[str, Any]:
    """What the dataset says about itself, for the export's metadata."""
    return {
        "format": FORMAT,
        "dataset": str(store.path),
        "version": version,
        "fingerprint": store.fingerprint(version),
        "env_id": store.env_id,
        "observation_space": space_to_dict(store.observation_space),
        "action_space": space_to_dict(store.action_space),
        "spaces_inferred": store.spaces_inferred,
    }


def has_info(store: TransitionStore, version: int) -> bool:
    """Whether any row of ``version`` kept its info (the column is all null otherwise)."""
    return any(
        batch.column(0).null_count < batch.num_rows
        for batch in store.scan(version, columns=["info"])
    )
