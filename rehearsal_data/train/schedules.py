"""When to act for real and when to rehearse: the trainer's schedules.

A schedule hands out :class:`Phase` objects (``real`` or ``sim``, and a number of steps)
until the trainer has spent the real budget; after each phase the trainer reports back a
:class:`PhaseFeedback`, which the adaptive rule uses. Schedules are small state machines
whose state is a JSON dict, so a checkpoint can resume them exactly.

Spec strings (``--schedule``):

- ``real:2048,sim:8192`` (the default) — a fixed cycle, repeated in the order given;
  any number of ``real:N`` / ``sim:N`` items, e.g. ``sim:8192,real:2048`` rehearses first.
- ``real-only`` or ``real-only:N`` — baselines: real phases of N steps (default 2048),
  which set how often the run checkpoints and evaluates.
- ``adaptive`` or ``adaptive:real=2048,chunk=2048,max-sim=32768,patience=1,min-improve=0.01,min-covered=0,max-distance=inf,max-u=inf``
  — rehearse in chunks of ``chunk`` simulated steps while the mean return of the
  simulated episodes keeps improving (by at least ``min-improve`` relative to the best so
  far); go back to the real env for ``real`` steps after ``patience`` chunks without
  improvement, after ``max-sim`` simulated steps, or as soon as the policy drives into
  thin data: the share of visited cells that are well covered falls below
  ``min-covered``, the mean action distance in the simulator exceeds ``max-distance``, or
  the mean uncertainty u(s, a) of its steps (``docs/simulator.md``) exceeds ``max-u``.
  It starts by rehearsing (the artifact already holds data).

Example:
    >>> s = parse_schedule("real:100,sim:300")
    >>> [s.next_phase(None).kind for _ in range(3)]
    ['real', 'sim', 'real']
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from rehearsal_data.errors import InputError

__all__ = [
    "AdaptiveSchedule",
    "FixedSchedule",
    "Phase",
    "PhaseFeedback",
    "RealOnlySchedule",
    "Schedule",
    "is_real_only",
    "parse_schedule",
]

PhaseKind = Literal["real", "sim"]


@dataclass(frozen=True)
class Phase:
    """One stretch of training on one env: ``steps`` transitions of kind ``kind``."""

    kind: PhaseKind
    steps: int


@dataclass(frozen=True)
class PhaseFeedback:
    """What the trainer measured during the phase that just ended.

    Attributes:
        phase: the phase as run (its ``steps`` may be shorter than planned at the budget's end).
        episode_return: mean undiscounted return of the episodes finished in the phase
            (None when none finished).
        well_covered_share: share of simulated steps taken from well-covered cells (sim only).
        mean_action_distance: mean distance to the nearest stored action (sim only).
        mean_uncertainty: mean uncertainty u(s, a) of the simulated steps (sim only).
    """

    phase: Phase
    episode_return: float | None = None
    well_covered_share: float | None = None
    mean_action_distance: float | None = None
    mean_uncertainty: float | None = None


class Schedule(Protocol):
    """What the trainer needs from a schedule."""

    spec: str

    @property
    def uses_sim(self) -> bool:
        """Whether any phase rehearses in the simulator."""
        ...

    def real_phase_lengths(self) -> list[int]:
        """The lengths real phases can have (checked against ``n_envs``)."""
        ...

    def next_phase(self, feedback: PhaseFeedback | None) -> Phase:
        """The next phase, given what the last one measured (None at the start)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """JSON state for a checkpoint."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output."""
        ...


class FixedSchedule:
    """A fixed cycle of phases, e.g. 2048 real then 8192 simulated steps."""

    def __init__(self, phases: list[Phase], spec: str) -> None:
        self.phases = phases
        self.spec = spec
        self.index = 0

    @property
    def uses_sim(self) -> bool:
        return any(p.kind == "sim" for p in self.phases)

    def real_phase_lengths(self) -> list[int]:
        return [p.steps for p in self.phases if p.kind == "real"]

    def next_phase(self, feedback: PhaseFeedback | None) -> Phase:
        phase = self.phases[self.index % len(self.phases)]
        self.index += 1
        return phase

    def state_dict(self) -> dict[str, Any]:
        return {"index": self.index}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.index = int(state["index"])


class RealOnlySchedule(FixedSchedule):
    """Real phases only: the baseline without a simulator."""

    def __init__(self, steps: int, spec: str) -> None:
        super().__init__([Phase("real", steps)], spec)


class AdaptiveSchedule:
    """Rehearse while the simulated return improves; act for real on plateau or thin data."""

    def __init__(
        self,
        spec: str,
        real: int = 2048,
        chunk: int = 2048,
        max_sim: int = 32768,
        patience: int = 1,
        min_improve: float = 0.01,
        min_covered: float = 0.0,
        max_distance: float = math.inf,
        max_u: float = math.inf,
    ) -> None:
        self.spec = spec
        self.real = real
        self.chunk = chunk
        self.max_sim = max_sim
        self.patience = patience
        self.min_improve = min_improve
        self.min_covered = min_covered
        self.max_distance = max_distance
        self.max_u = max_u
        self.best: float | None = None
        self.stale = 0
        self.sim_in_stretch = 0
        self.reason = "start"

    @property
    def uses_sim(self) -> bool:
        return True

    def real_phase_lengths(self) -> list[int]:
        return [self.real]

    def next_phase(self, feedback: PhaseFeedback | None) -> Phase:
        if feedback is None or feedback.phase.kind == "real":
            self._new_stretch("start" if feedback is None else "after real phase")
            return Phase("sim", self.chunk)
        self.sim_in_stretch += feedback.phase.steps
        go_real = self._go_real(feedback)
        if go_real is not None:
            self.reason = go_real
            return Phase("real", self.real)
        return Phase("sim", min(self.chunk, self.max_sim - self.sim_in_stretch))

    def _new_stretch(self, reason: str) -> None:
        self.best, self.stale, self.sim_in_stretch, self.reason = None, 0, 0, reason

    def _go_real(self, fb: PhaseFeedback) -> str | None:
        """The reason to go back to the real env now, or None to keep rehearsing."""
        if fb.well_covered_share is not None and fb.well_covered_share < self.min_covered:
            return f"thin data: {fb.well_covered_share:.2f} of steps in well-covered cells"
        if fb.mean_action_distance is not None and fb.mean_action_distance > self.max_distance:
            return f"thin data: mean action distance {fb.mean_action_distance:.3g}"
        if fb.mean_uncertainty is not None and fb.mean_uncertainty > self.max_u:
            return f"thin data: mean uncertainty {fb.mean_uncertainty:.3g}"
        if fb.episode_return is not None:
            if self.best is None or fb.episode_return > self.best + self.min_improve * abs(
                self.best
            ):
                self.best, self.stale = fb.episode_return, 0
            else:
                self.stale += 1
                if self.stale >= self.patience:
                    return (
                        f"plateau: simulated return {fb.episode_return:.4g} vs best {self.best:.4g}"
                    )
        if self.sim_in_stretch >= self.max_sim:
            return f"max-sim: {self.sim_in_stretch} simulated steps"
        return None

    def state_dict(self) -> dict[str, Any]:
        return {
            "best": self.best,
            "stale": self.stale,
            "sim_in_stretch": self.sim_in_stretch,
            "reason": self.reason,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best = state["best"]
        self.stale = int(state["stale"])
        self.sim_in_stretch = int(state["sim_in_stretch"])
        self.reason = str(state["reason"])


_ADAPTIVE_KEYS = {
    "real": int,
    "chunk": int,
    "max-sim": int,
    "patience": int,
    "min-improve": float,
    "min-covered": float,
    "max-distance": float,
    "max-u": float,
}


def is_real_only(spec: object) -> bool:
    """Whether a ``--schedule`` value is ``real-only`` or ``real-only:N`` (None: the
    trainer's default, which rehearses)."""
    return spec is not None and str(spec).strip().partition(":")[0] == "real-only"


def parse_schedule(spec: str) -> Schedule:
    """Parse a ``--schedule`` string (see the module docstring).

    Raises:
        InputError: naming ``--schedule``, the expected forms and what came.
    """
    text = spec.strip()
    head, _, rest = text.partition(":")
    if head == "real-only":
        steps = _count(rest, spec) if rest else 2048
        return RealOnlySchedule(steps, spec)
    if head == "adaptive":
        return AdaptiveSchedule(spec, **_adaptive_args(rest, spec))
    phases = []
    for item in text.split(","):
        kind, sep, count = item.strip().partition(":")
        if not sep or kind not in ("real", "sim"):
            raise _bad(spec, f"item {item.strip()!r} is not real:N or sim:N")
        phases.append(Phase(kind, _count(count, spec)))  # type: ignore[arg-type]
    if not any(p.kind == "real" for p in phases):
        raise _bad(spec, "a fixed schedule needs at least one real:N item to spend the budget")
    return FixedSchedule(phases, spec)


def _adaptive_args(rest: str, spec: str) -> dict[str, Any]:
    args: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in _ADAPTIVE_KEYS:
            raise _bad(
                spec,
                f"adaptive option {item!r} unknown; valid: {sorted(_ADAPTIVE_KEYS)} as key=value",
            )
        if _ADAPTIVE_KEYS[key] is int:
            args[key.replace("-", "_")] = _count(value, spec)
        else:
            try:
                number = float(value)
            except ValueError:
                raise _bad(spec, f"adaptive option {key} expects a number, got {value!r}") from None
            if math.isnan(number) or number < 0:
                raise _bad(spec, f"adaptive option {key} expects a number >= 0, got {value!r}")
            args[key.replace("-", "_")] = number
    return args


def _count(text: str, spec: str) -> int:
    try:
        value = int(text.strip())
    except ValueError:
        raise _bad(spec, f"{text.strip()!r} is not a whole number of steps") from None
    if value < 1:
        raise _bad(spec, f"step counts must be >= 1, got {value}")
    return value


def _bad(spec: str, why: str) -> InputError:
    return InputError(
        f"--schedule {spec!r}: {why}; expected e.g. 'real:2048,sim:8192', 'real-only[:N]' or "
        "'adaptive[:real=2048,chunk=2048,...]'"
    )
