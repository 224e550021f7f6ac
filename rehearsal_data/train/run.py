"""The run folder: config, checkpoints, metrics, TensorBoard logs, the learning curve.

Layout of ``RUN_DIR``::

    config.json              the resolved TrainConfig
    state.json               pointer to the last checkpoint (written atomically, last)
    checkpoints/phase-0007/  model.zip (SB3's format), normalizer.json, state.json
    best/                    the best evaluated policy so far (``--keep-best``): model.zip,
                             normalizer.json, best.json (what picked it, when)
    artifacts/0003/          the simulators compiled during the run (parent chain)
    metrics.csv              one row per phase (evaluation columns filled after a cycle)
    tb/                      TensorBoard logs through SB3's logger
    learning_curve.png       evaluation return against real steps
    real-data/               the dataset receiving real transitions, when none was given

A checkpoint directory is complete before ``state.json`` points at it, so a kill at any
moment leaves the previous checkpoint usable. Only the last two are kept. The names a
policy is found by (pointer, checkpoints, model, normalizer) are
:mod:`rehearsal_data.data.policy`'s, which loads a run's policy for ``ingest --policy``.
"""

from __future__ import annotations

import contextlib
import csv
import json
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rehearsal_data.data.policy import (
    CHECKPOINTS_DIR,
    MODEL_FILE,
    NORMALIZER_FILE,
    RUN_POINTER_FILE,
    find_run_folder,
    last_checkpoint,
)
from rehearsal_data.errors import InputError
from rehearsal_data.killpoints import kill_point
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.train.config import TrainConfig

__all__ = [
    "BEST_FILE",
    "METRIC_COLUMNS",
    "RunFolder",
    "RunState",
    "judged_sim_options",
    "run_summary",
    "trained_sim_options",
    "undo_new_run",
]

#: The kept policy's record in ``best/``.
BEST_FILE = "best.json"

METRIC_COLUMNS = (
    "phase",
    "kind",
    "phase_steps",
    "real_steps",
    "sim_steps",
    "eval_steps",
    "artifact_id",
    "dataset_version",
    "train_return",
    "eval_return",
    "eval_std",
    "eval_velocity",
    "sim_eval_return",
    "sim_real_gap",
    "well_covered_share",
    "visited_covered_share",
    "mean_action_distance",
    "mean_uncertainty",
    "halts",
    "schedule_reason",
    "wall_seconds",
    "gradient_steps",
    "sim_sampled_share",
    "rollout_transitions",
    "rollout_reward",
    "rollout_uncertainty",
    "rollout_distance",
    "rollout_seconds",
    "guard",
    "guard_scale",
    "sim_eval_steps",
    "conservative_gap",
)


@dataclass
class RunState:
    """The counters and pointers a checkpoint holds (JSON).

    Attributes:
        run_id: the run's id, written into the source of every version it records.
        phases_done: phases completed (the next phase's index).
        real_steps: real transitions recorded by this run (committed to the dataset).
        sim_steps: simulated steps trained on.
        eval_steps: real steps spent evaluating (not in ``real_steps``; bounded by the
            config's ``eval_budget``).
        sim_eval_steps: simulated steps spent evaluating.
        last_real_eval_cost: real steps the last real evaluation took (an evaluation
            before the end runs only while the budget left pays for two like it).
        initial_artifact_id: the artifact the run started from (None: real-only).
        artifact_id: the artifact in use (the last one compiled).
        artifact_path: where that artifact lives.
        artifacts_compiled: how many artifacts the run compiled.
        dataset: the dataset receiving real transitions.
        dataset_version: its version after the last real phase.
        schedule_state: the schedule's :meth:`state_dict`.
        last_feedback: the last phase's feedback (for the adaptive schedule).
        last_eval_real_steps: real steps at the last evaluation.
        last_eval: the last real evaluation's figures.
        last_eval_phase: ``phases_done`` at the last evaluation (equal to this state's
            when no phase ran since: the final checkpoint's policy is evaluated).
        last_sim_eval: the last simulated evaluation's figures.
        last_real_tag: the source tag of the last real phase's rows (simulated starts
            from the states it visited use it).
        best: the kept policy's record (``best.json``), None before the first.
        wall_seconds: training time so far, across resumes.
        gradient_steps: gradient steps taken (SB3's ``_n_updates``).
        real_sampled: real transitions drawn into gradient batches (off-policy).
        sim_sampled: simulated transitions drawn into gradient batches (off-policy
            rehearsal; ``sim_steps`` counts the simulated transitions made).
        seconds: wall time by part: ``rollouts``, ``compile``, ``eval`` (the rest is
            acting on the real env and training).
        guard_state: the rehearsal guard's :meth:`~.guard.RehearsalGuard.state_dict`
            (empty without ``--guard-mode``).
    """

    run_id: str
    phases_done: int = 0
    real_steps: int = 0
    sim_steps: int = 0
    eval_steps: int = 0
    sim_eval_steps: int = 0
    last_real_eval_cost: int = 0
    initial_artifact_id: str | None = None
    artifact_id: str | None = None
    artifact_path: str | None = None
    artifacts_compiled: int = 0
    dataset: str | None = None
    dataset_version: int | None = None
    schedule_state: dict[str, Any] = field(default_factory=dict)
    last_feedback: dict[str, Any] | None = None
    last_eval_real_steps: int | None = None
    last_eval: dict[str, Any] | None = None
    last_eval_phase: int | None = None
    last_sim_eval: dict[str, Any] | None = None
    last_real_tag: str | None = None
    best: dict[str, Any] | None = None
    wall_seconds: float = 0.0
    gradient_steps: int = 0
    real_sampled: int = 0
    sim_sampled: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    guard_state: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunState:
        return cls(**data)


@contextmanager
def undo_new_run(folder: RunFolder, dataset: Path) -> Iterator[None]:
    """Take back a new run that fails before its first checkpoint.

    The run folder goes if this run made it (emptied again if it was an empty folder
    given as ``--out``), and so does the dataset if the run created it elsewhere; no real
    step has been taken yet, so nothing real is lost. A refused run (``--hp
    n_steps=-5``) then leaves no ``config.json`` that would block rerunning it.
    """
    from rehearsal_data.data.sources.base import undo_new_dataset
    from rehearsal_data.data.store import TransitionStore

    inside = dataset.resolve().is_relative_to(folder.path.resolve())
    outside = (
        undo_new_dataset(dataset, keep=lambda: False)
        if not inside and not TransitionStore.exists(dataset)
        else contextlib.nullcontext()
    )
    with undo_new_dataset(folder.path, keep=lambda: False), outside:
        yield


class RunFolder:
    """Paths and durable writes of one run folder.

    Args:
        path: ``RUN_DIR``.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    config_path = property(lambda self: self.path / "config.json")
    state_path = property(lambda self: self.path / RUN_POINTER_FILE)
    checkpoints = property(lambda self: self.path / CHECKPOINTS_DIR)
    artifacts = property(lambda self: self.path / "artifacts")
    metrics_path = property(lambda self: self.path / "metrics.csv")
    tensorboard = property(lambda self: self.path / "tb")
    curve_path = property(lambda self: self.path / "learning_curve.png")
    best_path = property(lambda self: self.path / "best")
    default_dataset = property(lambda self: self.path / "real-data")
    guard_path = property(lambda self: self.path / "guard")

    def is_run(self) -> bool:
        """Whether the folder already holds a run."""
        return self.config_path.exists()

    def create(self) -> None:
        """Make the folder for a new run.

        Raises:
            InputError: the folder already holds a run (resume it or choose another).
        """
        if self.is_run():
            raise InputError(
                f"--out {self.path}: already holds a run; pass --resume to continue it or choose a new --out"
            )
        if self.path.exists() and any(self.path.iterdir()):
            raise InputError(f"--out {self.path}: exists and is not empty; choose a new folder")
        for d in (self.path, self.checkpoints, self.artifacts):
            d.mkdir(parents=True, exist_ok=True)

    def artifact_dir(self, number: int) -> Path:
        """Where the run's ``number``-th compiled artifact goes."""
        return self.artifacts / f"{number:04d}"

    # -- checkpoints ------------------------------------------------------------------------

    def write_checkpoint(self, state: RunState, save_model: Any, save_normalizer: Any) -> Path:
        """Write a complete checkpoint, then point ``state.json`` at it.

        Args:
            state: the counters after the phase.
            save_model: ``callable(path)`` writing the model zip.
            save_normalizer: ``callable(path)`` writing the normalizer JSON.
        """
        directory = self.checkpoints / f"phase-{state.phases_done:04d}"
        _write_policy_folder(
            directory, save_model, save_normalizer, "state.json", asdict(state), "checkpoint"
        )
        kill_point("checkpoint-pointer")
        pointer = {"checkpoint": directory.name, **asdict(state)}
        tmp_pointer = self.state_path.with_suffix(".tmp")
        tmp_pointer.write_text(json.dumps(pointer, indent=2) + "\n")
        tmp_pointer.replace(self.state_path)
        self._prune(keep=2)
        return directory

    def _prune(self, keep: int) -> None:
        # Complete checkpoints only: not a NAME.tmp being written nor a NAME.old replaced.
        done = sorted(p for p in self.checkpoints.glob("phase-*") if p.name[6:].isdigit())
        for old in done[:-keep]:
            shutil.rmtree(old, ignore_errors=True)

    def write_best(self, record: dict[str, Any], save_model: Any, save_normalizer: Any) -> Path:
        """Replace ``best/`` with a policy and its record, complete before it is swapped in.

        ``best.json`` is written last, so a ``best.tmp`` holding it is complete; a kill
        between moving the old ``best/`` aside and renaming leaves that, and
        :meth:`read_best` finishes the swap.
        """
        _write_policy_folder(self.best_path, save_model, save_normalizer, BEST_FILE, record, "best")
        return self.best_path

    def read_best(self) -> dict[str, Any] | None:
        """The kept policy's record, or None if the run has kept none."""
        best, tmp = self.best_path, _tmp_of(self.best_path)
        if not best.exists() and (tmp / BEST_FILE).is_file():
            tmp.rename(best)  # a swap cut short by a kill
        shutil.rmtree(best.with_name(best.name + ".old"), ignore_errors=True)
        if not (best / BEST_FILE).is_file():
            return None
        return json.loads((best / BEST_FILE).read_text())

    def last_checkpoint(self) -> tuple[RunState, Path] | None:
        """The last complete checkpoint's state and directory, or None before the first.

        Raises:
            InputError: a pointer that is unreadable or points at no complete checkpoint.
        """
        self._finish_swaps()
        last = last_checkpoint(self.path)
        if last is None:
            return None
        directory, pointer = last
        return RunState.from_dict(pointer), directory

    def _finish_swaps(self) -> None:
        """Rename complete ``phase-N.tmp`` folders whose ``phase-N`` is missing.

        A kill between moving ``phase-N`` aside and renaming its rewrite into place leaves
        the pointer at a missing folder. A folder is rewritten under its own name only
        when no phase ran in between (the final checkpoint after the last phase's), so the
        rewrite holds the same model and normalizer and the pointer's counters still fit it.
        """
        for tmp in self.checkpoints.glob("phase-*.tmp"):
            done = tmp.with_name(tmp.name.removesuffix(".tmp"))
            if not done.exists() and (tmp / "state.json").is_file():
                tmp.rename(done)
        for old in self.checkpoints.glob("phase-*.old"):  # replaced, its removal cut short
            shutil.rmtree(old, ignore_errors=True)

    # -- metrics ----------------------------------------------------------------------------

    def append_metrics(self, row: dict[str, Any]) -> None:
        """Add one row to ``metrics.csv`` (header on first write)."""
        new = not self.metrics_path.exists()
        with self.metrics_path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=METRIC_COLUMNS, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in METRIC_COLUMNS})

    def truncate_metrics(self, phases_done: int, keep_last_eval: bool = False) -> None:
        """Drop rows of phases after the checkpoint (a resumed run writes them again).

        With ``keep_last_eval``, the evaluation at ``phases_done`` stays: the checkpoint
        counts it (:attr:`RunState.last_eval_phase`).

        The kept rows are written anew with this version's columns (missing values
        empty), so a run resumed from an older version's folder keeps one consistent table.
        """
        if not self.metrics_path.exists():
            return
        with self.metrics_path.open(newline="") as fh:
            rows = [
                r
                for r in csv.DictReader(fh)
                if int(r["phase"]) < phases_done
                or (keep_last_eval and r["kind"] == "eval" and int(r["phase"]) == phases_done)
            ]
        # Written aside and renamed over: a kill here leaves the old table or the new one.
        tmp = self.metrics_path.with_suffix(".tmp")
        with tmp.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=METRIC_COLUMNS, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(
                {k: ("" if r.get(k) is None else r[k]) for k in METRIC_COLUMNS} for r in rows
            )
        tmp.replace(self.metrics_path)

    def read_metrics(self) -> list[dict[str, str]]:
        """The rows of ``metrics.csv`` (strings, as written)."""
        if not self.metrics_path.exists():
            return []
        with self.metrics_path.open(newline="") as fh:
            return list(csv.DictReader(fh))

    def plot_learning_curve(self, title: str) -> Path | None:
        """Draw evaluation returns against real steps: the real env's and the simulator's
        (the same policy); None without evaluations."""
        rows = [r for r in self.read_metrics() if r.get("eval_return") or r.get("sim_eval_return")]
        if not rows:
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4))
        real_rows = [r for r in rows if r.get("eval_return")]
        if real_rows:
            real = [int(r["real_steps"]) for r in real_rows]
            ret = [float(r["eval_return"]) for r in real_rows]
            std = [float(r["eval_std"] or 0.0) for r in real_rows]
            ax.plot(real, ret, marker="o", label="real env (deterministic eval)")
            ax.fill_between(
                real,
                [m - s for m, s in zip(ret, std, strict=True)],
                [m + s for m, s in zip(ret, std, strict=True)],
                alpha=0.2,
            )
        sim = [
            (int(r["real_steps"]), float(r["sim_eval_return"]))
            for r in rows
            if r.get("sim_eval_return")
        ]
        if sim:
            ax.plot(
                *zip(*sim, strict=True), marker="x", linestyle="--", label="simulator (same policy)"
            )
        ax.set_xlabel("real steps")
        ax.set_ylabel("episode return")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(self.curve_path, dpi=100)
        plt.close(fig)
        return self.curve_path


def _tmp_of(directory: Path) -> Path:
    return directory.with_name(directory.name + ".tmp")


def _write_policy_folder(
    directory: Path,
    save_model: Any,
    save_normalizer: Any,
    record_file: str,
    record: Any,
    kill_points: str | None = None,
) -> None:
    """Write a model, its normalizer and a JSON record (last) into ``NAME.tmp``, then
    swap it in for ``directory``: a folder without ``.tmp`` is always complete.

    The folder it replaces is renamed ``NAME.old`` first (one atomic step) and removed
    after the swap, so a kill never leaves ``NAME`` half deleted; between the two renames
    only a complete ``NAME.tmp`` exists, which :meth:`RunFolder.read_best` and
    :meth:`RunFolder.last_checkpoint` rename into place.

    ``kill_points``: the prefix of this write's :mod:`~rehearsal_data.killpoints`."""
    tmp, old = _tmp_of(directory), directory.with_name(directory.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_model(tmp / MODEL_FILE)
    if kill_points:
        kill_point(f"{kill_points}-model")
    save_normalizer(tmp / NORMALIZER_FILE)
    (tmp / record_file).write_text(json.dumps(record, indent=2) + "\n")
    if directory.exists():
        directory.rename(old)
    if kill_points:
        kill_point(f"{kill_points}-swap")
    tmp.rename(directory)
    shutil.rmtree(old, ignore_errors=True)


def run_summary(
    folder: RunFolder,
    state: RunState,
    last_eval: Any,
    bc_report: dict[str, Any] | None,
    config: TrainConfig | None = None,
) -> dict[str, Any]:
    """The ``rehearsal train --json`` object (fields are added, never renamed).

    ``real_steps``, ``eval_steps``, ``sim_steps`` and ``sim_eval_steps`` are the counts
    they always were; ``real_cost`` and ``sim_cost`` say them apart in one place: real
    training and evaluation steps with their budgets, simulated training and evaluation
    steps.

    Args:
        folder: the run folder.
        state: the run's counters at the end.
        last_eval: the final real :class:`~.evaluate.EvalResult`, or None without one.
        bc_report: what ``--bc-init`` did, or None.
        config: the run's config (for the budgets in ``real_cost``).
    """
    if last_eval is not None:
        ev = last_eval.to_dict()
    else:
        ev = state.last_eval or {"mean_return": None, "std_return": None, "episodes": 0}
    return {
        "run_dir": str(folder.path),
        "run_id": state.run_id,
        "real_steps": state.real_steps,
        "sim_steps": state.sim_steps,
        "eval_steps": state.eval_steps,
        "sim_eval_steps": state.sim_eval_steps,
        "real_cost": {
            "train_steps": state.real_steps,
            "eval_steps": state.eval_steps,
            "total_steps": state.real_steps + state.eval_steps,
            "train_budget": config.real_budget if config else None,
            "eval_budget": config.eval_budget if config else None,
        },
        "sim_cost": {"train_steps": state.sim_steps, "eval_steps": state.sim_eval_steps},
        "initial_artifact_id": state.initial_artifact_id,
        "artifact_id": state.artifact_id,
        "artifact_path": state.artifact_path,
        "artifacts_compiled": state.artifacts_compiled,
        "dataset": state.dataset,
        "dataset_version": state.dataset_version,
        "phases": state.phases_done,
        "eval": ev,
        "sim_eval": state.last_sim_eval,
        "best": {**state.best, "path": str(folder.best_path)} if state.best else None,
        "bc_init": bc_report,
        "wall_seconds": round(state.wall_seconds, 1),
        "gradient_steps": state.gradient_steps,
        "real_sampled": state.real_sampled,
        "sim_sampled": state.sim_sampled,
        "seconds": {k: round(v, 1) for k, v in state.seconds.items()},
        "guard": _guard_summary(state.guard_state),
        "learning_curve": str(folder.curve_path) if folder.curve_path.exists() else None,
        "metrics": str(folder.metrics_path),
    }


def _guard_summary(guard_state: dict[str, Any]) -> dict[str, Any] | None:
    """The summary's ``guard``: what the rehearsal guard, or the twin's judge, decided."""
    if not guard_state:
        return None
    if guard_state.get("mode") == "twin":
        keys: tuple[str, ...] = (
            "probes",
            "twin_ahead",
            "rehearsal_ahead",
            "ties",
            "not_judged",
            "scale",
        )
        return {"mode": "twin", **{k: guard_state.get(k, 0) for k in keys}}
    return {k: guard_state.get(k, 0) for k in ("kept", "rolled_back", "scale", "probes")}


def _run_config(path: str | Path) -> TrainConfig | None:
    """The ``config.json`` of the run folder ``path`` names
    (:func:`~rehearsal_data.data.policy.find_run_folder`: the folder, a checkpoint in it,
    or a model file in one); None if it names no run."""
    found = find_run_folder(path)
    if found is None:
        return None
    run = RunFolder(found)
    if not run.is_run():
        return None
    return TrainConfig.load(run.config_path)


def trained_sim_options(path: str | Path) -> SimEnvConfig | None:
    """The simulator a ``rehearsal train`` run trained in: the options its ``config.json``
    records, for the run folder ``path`` names (the folder, a checkpoint in it, or a model
    file in one); None if it names no run.

    ``start="states"`` is returned as recorded; :meth:`SimEnvConfig.with_start_states`
    resolves it, as the trainer does (:meth:`.simulator.Simulator.sim_config`).
    """
    config = _run_config(path)
    return None if config is None else config.sim_options


def judged_sim_options(path: str | Path) -> SimEnvConfig | None:
    """The simulator a ``rehearsal train`` run judged its policies in (its simulated
    evaluation, which ``--keep-best sim`` picks by): :func:`trained_sim_options`, with the
    model of the run's ``sim_eval_lookup`` preset when that is not ``"same"``
    (:meth:`SimEnvConfig.with_model_of`); None if ``path`` names no run."""
    config = _run_config(path)
    if config is None:
        return None
    if config.sim_eval_lookup == "same":
        return config.sim_options
    return config.sim_options.with_model_of(SIM_PRESETS[config.sim_eval_lookup])
