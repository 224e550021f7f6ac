"""The real states a training run visited, read back from the dataset it recorded them in.

Every real transition the trainer takes reaches the run's dataset, in versions whose rows
carry the source tag ``train:RUN_ID:PHASE`` (:meth:`.trainer.Trainer._source`). So the
states a run visited on the real system are those rows' ``obs``: nothing else needs to be
kept in the run folder, and a state recorded by a run later killed is there too. This is
what ``rehearsal inspect --map MAP.png --run RUN_DIR`` draws over the simulator's cells.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rehearsal_data.data.policy import find_run_folder
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from rehearsal_data.train.run import RunFolder

__all__ = ["RunStates", "run_states"]


@dataclass(frozen=True)
class RunStates:
    """A run's recorded real observations.

    Attributes:
        obs: (m, obs_dim) float64 the ``obs`` of every real transition the run recorded,
            in dataset order.
        run: the run folder.
        run_id: the run's id (its rows' tags start ``train:RUN_ID:``).
        dataset: the dataset they were read from.
        version: the dataset version read (the latest).
    """

    obs: np.ndarray
    run: Path
    run_id: str
    dataset: Path
    version: int

    def describe(self) -> dict[str, object]:
        """JSON-ready: where the states came from (``inspect --json``'s ``visited``)."""
        return {
            "run": str(self.run),
            "run_id": self.run_id,
            "dataset": str(self.dataset),
            "version": self.version,
            "label": f"real states of run {self.run.name}",
        }


def run_states(path: str | Path) -> RunStates:
    """The real states the run at ``path`` (a run folder, a checkpoint in it, or a model
    file in one) recorded in its dataset, as of the dataset's latest version.

    Raises:
        InputError: not a run folder, no checkpoint yet, its dataset is gone, or it has
            recorded no real transition.
    """
    found = find_run_folder(path)
    where = f"run {str(path)!r}"
    if found is None:
        raise InputError(f"{where}: not a rehearsal train run folder (no checkpoints/ folder)")
    folder = RunFolder(found)
    last = folder.last_checkpoint()
    if last is None:
        raise InputError(f"{where}: the run has no complete checkpoint yet (no state.json)")
    state, _ = last
    dataset = _dataset_of(folder, state.dataset)
    if dataset is None:
        raise InputError(
            f"{where}: its dataset {state.dataset!r} is not there (nor {str(folder.default_dataset)!r})"
        )
    store = TransitionStore.open(dataset)
    data = store.read_numpy(columns=["obs", "source"])
    mine = np.char.startswith(data["source"].astype(str), f"train:{state.run_id}:")
    if not mine.any():
        raise InputError(
            f"{where}: its dataset {str(dataset)!r} holds no real transition of this run "
            f"(rows tagged train:{state.run_id}:…)"
        )
    return RunStates(data["obs"][mine], found, state.run_id, dataset, store.version)


def _dataset_of(folder: RunFolder, recorded: str | None) -> Path | None:
    """The run's dataset: as recorded (as it was given to ``train``: absolute, or relative
    to the folder ``train`` ran in), else the run's own ``real-data/``."""
    candidates = [Path(recorded)] if recorded else []
    candidates.append(folder.default_dataset)
    return next((c for c in candidates if TransitionStore.exists(c)), None)
