"""The progress display of ``rehearsal train``: real steps and simulated steps, both moving.

Two bars on stderr (on a terminal only; ``--json`` stays clean): the real budget being
spent, and the simulated steps made (simulated phases' and off-policy rollouts') with
the recent simulated return, so a run rehearsing in the simulator is seen moving too.
The trainer feeds it through its callbacks, ``on_real_steps(n)`` and
``on_sim_steps(n, recent_return)``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from rich.progress import (
    Progress,
    TaskID,
)

from cli._common import progress_bar, stderr

__all__ = ["TrainProgress", "train_progress"]


class TrainProgress:
    """The counts the display shows, and the display when there is one.

    Args:
        real_budget: the run's real budget (the real bar's total).
        bar: the rich display, None when stderr is not a terminal.

    Attributes:
        real: real transitions seen.
        sim: simulated transitions seen.
        sim_return: the last recent simulated return reported (None before one).
    """

    def __init__(self, real_budget: int, bar: Progress | None = None) -> None:
        self.real = 0
        self.sim = 0
        self.sim_return: float | None = None
        self.bar = bar
        self._real_task: TaskID | None = None
        self._sim_task: TaskID | None = None
        if bar is not None:
            self._real_task = bar.add_task("real steps", total=real_budget)
            self._sim_task = bar.add_task(self._sim_label(), total=None)

    def _sim_label(self) -> str:
        if self.sim_return is None:
            return "simulated steps"
        return f"simulated steps (return {self.sim_return:.1f})"

    def real_steps(self, n: int) -> None:
        """``on_real_steps``: ``n`` new real transitions."""
        self.real += n
        if self.bar is not None and self._real_task is not None:
            self.bar.advance(self._real_task, n)

    def sim_steps(self, n: int, recent_return: float | None) -> None:
        """``on_sim_steps``: ``n`` new simulated transitions, the recent simulated return."""
        self.sim += n
        if recent_return is not None:
            self.sim_return = recent_return
        if self.bar is not None and self._sim_task is not None:
            self.bar.update(self._sim_task, advance=n, description=self._sim_label())


@contextmanager
def train_progress(real_budget: int, enabled: bool = True) -> Iterator[TrainProgress]:
    """The display for one run, live on stderr while the block runs (if a terminal)."""
    if not enabled or not stderr.is_terminal:
        yield TrainProgress(real_budget)
        return
    bar = progress_bar()
    with bar:
        yield TrainProgress(real_budget, bar)
