"""SB3 callbacks that make a phase exact and measure what happened in it.

:class:`PhaseBudget` stops ``model.learn`` after exactly the phase's number of env steps.
SB3's own loop stops only at a rollout's end, so a phase of 300 steps with
``n_steps=512`` would run 512. The callback returns False at the phase's last step
*unless* that step completes the rollout anyway — then SB3 trains on the full rollout and
stops by itself, since ``num_timesteps`` has reached the target. A rollout cut short is
not trained on (SB3 discards it), but its real transitions are recorded and reach the
next simulator. :class:`PhaseStats` gathers episode returns and, in the simulator, the
share of steps in well-covered cells and the mean action distance.

Neither overrides an SB3 method body: they are plain :class:`BaseCallback` hooks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import TrainFrequencyUnit

__all__ = ["PhaseBudget", "PhaseStats", "RealProgress"]


class RealProgress:
    """The run's spending of the real budget, read by the learning-rate and clip schedules.

    SB3 recomputes ``progress_remaining`` from each ``learn`` call's own total, so a
    schedule that decays over the run must read this object instead.

    Args:
        budget: the run's real budget.
        real_steps: real steps already spent.
    """

    def __init__(self, budget: int, real_steps: int = 0) -> None:
        self.budget = budget
        self.real_steps = real_steps

    @property
    def remaining(self) -> float:
        """1 at the start of the run, 0 when the budget is spent."""
        return max(0.0, 1.0 - self.real_steps / self.budget)


class PhaseBudget(BaseCallback):
    """Stop ``learn`` after exactly ``steps`` env steps (counted in transitions).

    Args:
        steps: transitions to run; a multiple of the env's ``num_envs``.
        on_steps: called with the number of transitions after every vector step (progress
            bars, the real-budget counter).
    """

    def __init__(self, steps: int, on_steps: Callable[[int], None] | None = None) -> None:
        super().__init__()
        self.steps = steps
        self.on_steps = on_steps
        self.start = 0
        self.done = 0

    def _on_training_start(self) -> None:
        self.start = self.model.num_timesteps
        self.done = 0

    def _on_step(self) -> bool:
        self.done = self.model.num_timesteps - self.start
        if self.on_steps is not None:
            self.on_steps(self.training_env.num_envs)
        if self.done < self.steps:
            return True
        # At the phase's end: let SB3 finish by itself if this step completes its rollout
        # (so that rollout is trained on), otherwise stop collecting now.
        return self._rollout_completes_now()

    def _rollout_completes_now(self) -> bool:
        loc = self.locals
        if "n_rollout_steps" in loc:  # on-policy collect_rollouts (PPO, A2C)
            return int(loc["n_steps"]) + 1 >= int(loc["n_rollout_steps"])
        train_freq = loc.get("train_freq")  # off-policy collect_rollouts (SAC)
        if train_freq is not None and train_freq.unit == TrainFrequencyUnit.STEP:
            return int(loc["num_collected_steps"]) >= int(train_freq.frequency)
        return False


class PhaseStats(BaseCallback):
    """Episode returns (from VecMonitor's ``info["episode"]``) and simulator coverage.

    Args:
        covered: for the simulator, ``(n_cells,)`` bool, whether each cell is well
            covered; None on the real env.
        cell_key: the info key holding the cell id.
        distance_key: the info key holding the distance to the nearest stored action.
        uncertainty_key: the info key holding the simulator's uncertainty u(s, a).
        velocity_key: an info key averaged when present (Hopper's ``x_velocity``).
    """

    def __init__(
        self,
        covered: np.ndarray | None = None,
        cell_key: str = "cell",
        distance_key: str = "action_distance",
        uncertainty_key: str = "uncertainty",
        velocity_key: str = "x_velocity",
    ) -> None:
        super().__init__()
        self.covered = covered
        self.cell_key = cell_key
        self.distance_key = distance_key
        self.uncertainty_key = uncertainty_key
        self.velocity_key = velocity_key
        self.returns: list[float] = []
        self.lengths: list[int] = []
        self.steps = 0
        self.covered_steps = 0
        self.cell_steps = 0
        self.distance_sum = 0.0
        self.distance_steps = 0
        self.uncertainty_sum = 0.0
        self.uncertainty_steps = 0
        self.halts = 0
        self.visited: set[int] = set()

    def _on_step(self) -> bool:
        infos: list[dict[str, Any]] = self.locals.get("infos", [])
        for info in infos:
            self.steps += 1
            episode = info.get("episode")
            if episode is not None:
                self.returns.append(float(episode["r"]))
                self.lengths.append(int(episode["l"]))
            if info.get("end_reason") == "halted":
                self.halts += 1
            cell = info.get(self.cell_key)
            if cell is not None and self.covered is not None:
                c = int(cell)
                self.visited.add(c)
                self.cell_steps += 1
                if 0 <= c < len(self.covered) and self.covered[c]:
                    self.covered_steps += 1
            distance = info.get(self.distance_key)
            if distance is not None and np.isfinite(distance):
                self.distance_sum += float(distance)
                self.distance_steps += 1
            u = info.get(self.uncertainty_key)
            if u is not None and np.isfinite(u):
                self.uncertainty_sum += float(u)
                self.uncertainty_steps += 1
        return True

    @property
    def mean_return(self) -> float | None:
        """Mean return of the episodes that finished in the phase."""
        return float(np.mean(self.returns)) if self.returns else None

    @property
    def recent_return(self) -> float | None:
        """Mean return of the last (up to 10) episodes that finished (a progress display's)."""
        return float(np.mean(self.returns[-10:])) if self.returns else None

    @property
    def well_covered_share(self) -> float | None:
        """Share of simulated steps that started in a well-covered cell."""
        return self.covered_steps / self.cell_steps if self.cell_steps else None

    @property
    def visited_covered_share(self) -> float | None:
        """Share of the distinct cells visited that are well covered."""
        if not self.visited or self.covered is None:
            return None
        cells = np.fromiter(self.visited, dtype=np.int64)
        cells = cells[(cells >= 0) & (cells < len(self.covered))]
        return float(self.covered[cells].mean()) if len(cells) else None

    @property
    def mean_action_distance(self) -> float | None:
        """Mean scaled distance between proposed and stored actions."""
        return self.distance_sum / self.distance_steps if self.distance_steps else None

    @property
    def mean_uncertainty(self) -> float | None:
        """Mean uncertainty u(s, a) of the simulated steps."""
        return self.uncertainty_sum / self.uncertainty_steps if self.uncertainty_steps else None

    def summary(self) -> dict[str, Any]:
        """The phase's figures as plain JSON types."""
        return {
            "episodes": len(self.returns),
            "mean_return": self.mean_return,
            "well_covered_share": self.well_covered_share,
            "visited_covered_share": self.visited_covered_share,
            "mean_action_distance": self.mean_action_distance,
            "mean_uncertainty": self.mean_uncertainty,
            "visited_cells": len(self.visited),
            "halts": self.halts,
        }
