"""Named points where a test kills the process: the hook behind the resume guarantee.

``rehearsal train --resume`` must finish a run killed at any moment with the exact real
budget, no transition recorded twice or lost. The kill suite (``tests/train/test_kills.py``)
makes that testable deterministically: the trainer, the run folder, the rollouts and the
journal call :func:`kill_point` at the moments that matter (:data:`POINTS`), and a test
arms one of them.

- **The real thing**: ``REHEARSAL_TEST_KILL_AT=<point>[:<n>]`` in the environment (read at
  import) sends the process ``SIGKILL`` the ``n``-th time (default 1) it reaches
  ``point``: no ``finally``, no ``__exit__``, no flush runs, exactly as ``kill -9``.
- **In-process** (the fast suite): :func:`arm` ``(point, n)`` makes the point raise
  :class:`SimulatedKill`, a ``BaseException`` no ``except Exception`` catches, so the
  test's process survives. Context managers still run on the way out (an episode writer
  commits its journal), so it is a softer kill than ``SIGKILL``; the suite runs the
  ``SIGKILL`` variant in subprocesses for the points where that differs.

Disarmed (production), :func:`kill_point` costs one ``None`` check.
"""

from __future__ import annotations

import os
import signal

__all__ = ["ENV_VAR", "POINTS", "SimulatedKill", "arm", "disarm", "kill_point"]

#: The environment variable that arms a point for ``SIGKILL``.
ENV_VAR = "REHEARSAL_TEST_KILL_AT"

#: Every point, and where it is.
POINTS = {
    "setup": "a new run's folder and config exist, its first checkpoint does not",
    "real-step": "after each vector step of a real phase (the episode in progress unrecorded)",
    "sim-step": "after each vector step of a simulated phase",
    "rollout": "inside an off-policy rollout round (simulated replay filled, not counted)",
    "recompile": "after a real phase's dataset commit, before the recompile",
    "recompiled": "after the recompile, before the phase's checkpoint",
    "eval-real": "at an evaluation's start, before its real episodes",
    "eval-sim": "after an evaluation's real episodes, before its simulated ones",
    "eval-end": "after an evaluation's metrics row and best/ are written, before the checkpoint",
    "checkpoint-model": "a checkpoint's model written into its .tmp folder, no state.json yet",
    "checkpoint-swap": "an older checkpoint of the same name removed, the new one not renamed",
    "checkpoint-pointer": "a checkpoint complete, state.json not yet pointing at it",
    "best-model": "a kept policy's model written into best.tmp, no best.json yet",
    "best-swap": "the old best/ moved aside, best.tmp not yet renamed",
    "journal-commit": "a journal's version committed, its file not yet removed",
}


class SimulatedKill(BaseException):
    """What an :func:`arm`-ed point raises: a kill the test's own process survives."""


class _Plan:
    def __init__(self, point: str, n: int, sigkill: bool) -> None:
        if point not in POINTS:
            raise ValueError(f"{ENV_VAR}: unknown kill point {point!r}; points: {sorted(POINTS)}")
        if n < 1:
            raise ValueError(f"{ENV_VAR}: the count must be >= 1, got {n}")
        self.point, self.n, self.sigkill, self.reached = point, n, sigkill, 0

    def reach(self, point: str) -> None:
        if point != self.point:
            return
        self.reached += 1
        if self.reached < self.n:
            return
        if self.sigkill:
            os.kill(os.getpid(), signal.SIGKILL)
        global _plan
        _plan = None  # one kill per arming: the handlers on the way out may pass it again
        raise SimulatedKill(f"killed at {point}:{self.n}")


def _from_env() -> _Plan | None:
    spec = os.environ.get(ENV_VAR)
    if not spec:
        return None
    point, _, count = spec.partition(":")
    return _Plan(point, int(count) if count else 1, sigkill=True)


_plan: _Plan | None = _from_env()


def kill_point(point: str) -> None:
    """Die here if a test armed ``point`` and this is its ``n``-th passage."""
    if _plan is not None:
        _plan.reach(point)


def arm(point: str, n: int = 1) -> None:
    """Make the ``n``-th passage of ``point`` raise :class:`SimulatedKill` (in-process tests)."""
    global _plan
    _plan = _Plan(point, n, sigkill=False)


def disarm() -> None:
    """Disarm whatever point is armed."""
    global _plan
    _plan = None
