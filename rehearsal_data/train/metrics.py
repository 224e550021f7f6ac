"""The run's figures: one ``metrics.csv`` row per phase and per evaluation, mirrored to TensorBoard.

TensorBoard gets the run's own figures under ``tb/rehearsal`` with the real steps on the
x axis (the budget that matters); SB3's own logs go to ``tb/sb3`` against all steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rehearsal_data.train.callbacks import PhaseStats
from rehearsal_data.train.evaluate import EvalResult
from rehearsal_data.train.rollouts import RolloutStats
from rehearsal_data.train.run import RunFolder, RunState
from rehearsal_data.train.schedules import Phase

__all__ = ["RunMetrics"]


class RunMetrics:
    """Writes the rows of ``metrics.csv`` and the TensorBoard scalars.

    Args:
        folder: the run folder.
    """

    def __init__(self, folder: RunFolder) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.folder = folder
        self.tb = SummaryWriter(str(folder.tensorboard / "rehearsal"))

    def evaluation(
        self, state: RunState, real: EvalResult | None, sim: EvalResult | None, wall: float
    ) -> None:
        """Record an evaluation: on the real env (None: not evaluated for real) and in the
        simulator (None: not there); the gap when both ran."""
        self._write({
            "phase": state.phases_done, "kind": "eval", "real_steps": state.real_steps,
            "sim_steps": state.sim_steps, "eval_steps": state.eval_steps,
            "sim_eval_steps": state.sim_eval_steps, "artifact_id": state.artifact_id,
            "dataset_version": state.dataset_version,
            "eval_return": real.mean_return if real else None,
            "eval_std": real.std_return if real else None,
            "eval_velocity": real.mean_velocity if real else None,
            "sim_eval_return": sim.mean_return if sim else None,
            "sim_real_gap": sim.mean_return - real.mean_return if sim and real else None,
            "wall_seconds": round(wall, 1),
        })  # fmt: skip

    def phase(
        self,
        state: RunState,
        phase: Phase,
        stats: PhaseStats,
        reason: str | None,
        rollouts: RolloutStats | None = None,
        guard: tuple[str | None, float] | None = None,
        conservative_gap: float | None = None,
    ) -> None:
        """Record a finished phase (``state`` already counts it).

        ``rollouts``: what off-policy rehearsal's branched rollouts made in the phase.
        ``guard``: the rehearsal guard's verdict on the phase (``kept``, ``rolled back``
        or None when it judged nothing) and the next rehearsal's scale.
        ``sim_sampled_share`` is the share of simulated transitions in the gradient
        batches so far. ``conservative_gap``: the conservative critic term's mean gap
        (``mean Q(s, π(s))`` at simulated states − ``mean Q(s, a)`` of real pairs, per
        head) over the phase's critic updates (None: no term, or no update added it).
        """
        sampled = state.real_sampled + state.sim_sampled
        self._write(
            {
                "phase": state.phases_done - 1,
                "kind": phase.kind,
                "phase_steps": phase.steps,
                "real_steps": state.real_steps,
                "sim_steps": state.sim_steps,
                "eval_steps": state.eval_steps,
                "sim_eval_steps": state.sim_eval_steps,
                "artifact_id": state.artifact_id,
                "dataset_version": state.dataset_version,
                "train_return": stats.mean_return,
                "well_covered_share": stats.well_covered_share,
                "visited_covered_share": stats.visited_covered_share,
                "mean_action_distance": stats.mean_action_distance,
                "mean_uncertainty": stats.mean_uncertainty,
                "halts": stats.halts if phase.kind == "sim" else None,
                "schedule_reason": reason,
                "wall_seconds": round(state.wall_seconds, 1),
                "gradient_steps": state.gradient_steps,
                "sim_sampled_share": state.sim_sampled / sampled if sampled else None,
                "rollout_transitions": rollouts.transitions if rollouts else None,
                "rollout_reward": rollouts.mean_reward if rollouts else None,
                "rollout_uncertainty": rollouts.mean_uncertainty if rollouts else None,
                "rollout_distance": rollouts.mean_distance if rollouts else None,
                "rollout_seconds": round(rollouts.seconds, 2) if rollouts else None,
                "guard": guard[0] if guard else None,
                "guard_scale": guard[1] if guard else None,
                "conservative_gap": conservative_gap,
            },
            # Real and simulated training returns are different quantities: two curves.
            rename={"train_return": f"{phase.kind}_train_return"},
        )

    def _write(self, row: dict[str, Any], rename: dict[str, str] | None = None) -> None:
        self.folder.append_metrics(row)
        step = int(row["real_steps"])
        for key, value in row.items():
            if (
                key in ("phase", "real_steps")
                or isinstance(value, bool)
                or not isinstance(value, int | float)
            ):
                continue
            if np.isfinite(value):
                self.tb.add_scalar(f"rehearsal/{(rename or {}).get(key, key)}", value, step)
        self.tb.flush()

    def close(self) -> None:
        """Flush and close the TensorBoard writer."""
        self.tb.close()
