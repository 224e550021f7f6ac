"""Do no harm: judge each rehearsal by the real episodes that follow it (``--guard-*``).

The real episodes after a rehearsal are paid for anyway (they are training steps), so
they can tell whether the rehearsal made the policy worse. :class:`RehearsalGuard` keeps
the returns of the real episodes of the last policy it accepted (the *reference*) and,
after each real phase that follows a rehearsal, compares that phase's returns with it:

- **worse** — the mean return fell below the reference's by more than ``margin``
  standard errors of the difference (Welch's, from the two phases' episode returns):
  the trainer **rolls the policy back** to its snapshot from before the rehearsal (the
  real transitions stay recorded, and an off-policy learner keeps them in its replay)
  and **rehearses less**: the next rehearsal is ``shrink`` times as long (PPO/A2C: the
  simulated phase's steps; SAC/TD3: the simulated share of each batch). Below
  ``min_scale`` rehearsing pauses for ``pause`` real phases, then is tried again at
  ``min_scale``.
- **no gain** — neither worse nor better by that margin: the rehearsal is kept (its
  phase's returns become the reference) but the next one is ``shrink`` times as long,
  down to ``min_scale`` (never paused for this): a rehearsal that does not pay for
  itself in real return is a cost, since on-policy real-only training might have gained
  there (on CartPole-v1 it does: rehearsing stalls the real return where real-only PPO
  climbs).
- **gain** — the mean return rose by more than ``margin`` standard errors: kept, and the
  next rehearsal is ``1 / shrink`` times as long, up to the schedule's own length.

What counts as a rehearsal: for PPO and A2C the simulated phases between two real
phases (judged by the real phase after them); for SAC and TD3, which rehearse inside
their real phases, the branched rollouts of one real phase (judged by that phase's own
episodes against the phase before it). Phases with fewer than ``min_episodes`` finished
episodes on either side are not judged (kept). With the guard on, a run ends with its
last real phase: a rehearsal after it could not be judged. A rollback undoes the learning of the
judged stretch, including the gradient steps taken on real data in it: that is the
price of the guarantee, and why the margin asks for evidence before rolling back.

With ``mode = "counterfactual"`` the guard also measures what the run would have gained
without rehearsing, which the rule above cannot see (on CartPole-v1 the real return
rose after most rehearsals, yet real-only PPO rose faster). Every ``probe``-th cycle is
run without its rehearsal (PPO/A2C: the simulated phase is skipped; SAC/TD3: the real
phase's batches are all real), and each cycle's *gain* is the change of the mean real
return from the real phase before it. A rehearsal judged worse is still rolled back,
but the length of the next one follows the comparison of the last ``window`` gains of
rehearsed cycles with those of unrehearsed ones (probes, and phases a pause left
unrehearsed), by the same Welch test: rehearsed cycles that gained less rehearse
``shrink`` times as long (pausing below ``min_scale``), ones that gained more
``1 / shrink`` times, and a tie, or fewer than two gains of either kind, leaves the
length as it is.

The guard's state is a JSON dict (:meth:`RehearsalGuard.state_dict`), saved in every
checkpoint; the snapshot it rolls back to lives in the run folder (``guard/``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rehearsal_data.options import OptionError, check_choices, option

__all__ = [
    "GuardConfig",
    "RehearsalGuard",
    "Verdict",
    "compare",
    "lengthened",
    "shortened",
    "worse",
]


@dataclass(frozen=True)
class GuardConfig:
    """Whether and how rehearsals are judged (``rehearsal train --guard-NAME``, grid key
    ``guard_NAME``; each field declared once, :mod:`rehearsal_data.options`).

    Attributes:
        mode: ``off``; ``rollback`` (judge each rehearsal; roll back and rehearse less
            when it made the real return worse); ``counterfactual`` (also run every
            ``probe``-th cycle without rehearsing, and set the rehearsals' length by
            whether rehearsed cycles gain more real return than unrehearsed ones); or
            ``twin`` (SAC/TD3 rehearsing through rollouts: a real-only twin learns from
            the same replay and acts every ``probe``-th real phase; the learner behind
            takes the other's weights, :mod:`.twin`).
        margin: standard errors of the difference by which the real return after a
            rehearsal must fall below (rise above) the reference to count as worse (a gain).
        min_episodes: finished real episodes needed on each side to judge.
        shrink: factor on the rehearsal's length after a rollback or no gain (its
            inverse after a gain, up to the schedule's length), in (0, 1).
        min_scale: the shortest rehearsal, as a share of the schedule's; below it,
            rehearsing pauses.
        pause: real phases without rehearsing after the shortest one was rolled back.
        probe: counterfactual: one cycle in ``probe`` runs without its rehearsal; twin:
            the twin acts in one real phase in ``probe``.
        window: counterfactual: the latest gains of each kind that are compared.
    """

    mode: Literal["off", "rollback", "counterfactual", "twin"] = option(
        "off",
        help="off; rollback: judge each rehearsal by the real episodes after it, roll back "
        "and rehearse less when the real return got worse; counterfactual: also run every "
        "--guard-probe-th cycle unrehearsed and rehearse less when rehearsed cycles gain less; "
        "twin (SAC/TD3 rehearsing): a real-only twin learns from the same replay, acts every "
        "--guard-probe-th real phase, and the learner behind takes the other's weights.",
    )
    margin: float = option(
        1.0,
        help="Standard errors of the difference by which the real return must fall (rise) "
        "against the reference to count as worse (a gain).",
    )
    min_episodes: int = option(2, help="Finished real episodes needed on each side to judge.")
    shrink: float = option(
        0.5,
        help="Factor on the rehearsal's length after a rollback or no gain (1/factor after a gain).",
    )
    min_scale: float = option(
        0.25, help="Shortest rehearsal, as a share of the schedule's; below it rehearsing pauses."
    )
    pause: int = option(
        2, help="Real phases without rehearsing once the shortest one was rolled back."
    )
    probe: int = option(
        3,
        help="counterfactual: one cycle in N runs without its rehearsal; twin: the twin acts "
        "in one real phase in N.",
    )
    window: int = option(
        4, help="counterfactual: how many of the latest gains of each kind are compared."
    )

    def __post_init__(self) -> None:
        check_choices(self)
        if not (_number(self.margin) and float(self.margin) >= 0):
            raise OptionError("margin", f"expected a number >= 0, got {self.margin!r}", GuardConfig)
        if not (_number(self.shrink) and 0.0 < float(self.shrink) < 1.0):
            raise OptionError(
                "shrink", f"expected a factor in (0, 1), got {self.shrink!r}", GuardConfig
            )
        if not (_number(self.min_scale) and 0.0 < float(self.min_scale) <= 1.0):
            raise OptionError(
                "min_scale", f"expected a share in (0, 1], got {self.min_scale!r}", GuardConfig
            )
        for name, low in (("min_episodes", 1), ("pause", 0), ("probe", 2), ("window", 2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise OptionError(name, f"expected an integer >= {low}, got {value!r}", GuardConfig)

    @property
    def on(self) -> bool:
        """Whether rehearsals are judged."""
        return self.mode != "off"

    @property
    def twin(self) -> bool:
        """Whether a real-only twin learns beside the rehearsing learner (:mod:`.twin`)."""
        return self.mode == "twin"

    @property
    def counterfactual(self) -> bool:
        """Whether unrehearsed cycles are run and compared (``mode = "counterfactual"``)."""
        return self.mode == "counterfactual"


def _number(value: Any) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def compare(after: list[float], before: list[float], margin: float) -> int:
    """-1 when ``after``'s mean is below ``before``'s by more than ``margin`` standard
    errors, +1 when above by more, 0 otherwise.

    The standard error is Welch's, ``sqrt(var_a / n_a + var_b / n_b)`` with sample
    variances (a single episode adds none); with no spread at all, any difference counts.
    """
    a, b = np.asarray(after, dtype=float), np.asarray(before, dtype=float)
    se = math.sqrt(sum(x.var(ddof=1) / len(x) for x in (a, b) if len(x) > 1))
    diff = float(a.mean() - b.mean())
    if diff < -margin * se or (se == 0 and diff < 0):
        return -1
    if diff > margin * se or (se == 0 and diff > 0):
        return 1
    return 0


def shortened(scale: float, config: GuardConfig) -> tuple[float, int]:
    """``(scale, pause)`` after a rehearsal judged to cost: ``shrink`` times the scale;
    below ``min_scale``, 0 and ``pause`` real phases to wait (with ``pause`` 0:
    ``min_scale`` and no wait)."""
    scale *= config.shrink
    if scale < config.min_scale - 1e-12:
        return (0.0, config.pause) if config.pause else (config.min_scale, 0)
    return scale, 0


def lengthened(scale: float, config: GuardConfig) -> float:
    """The scale after a rehearsal judged to pay: ``1 / shrink`` times, at most 1."""
    return min(1.0, scale / config.shrink)


def worse(after: list[float], before: list[float], margin: float) -> bool:
    """Whether ``after``'s mean is below ``before``'s by more than ``margin`` standard errors."""
    return compare(after, before, margin) < 0


@dataclass(frozen=True)
class Verdict:
    """The guard's judgement of one rehearsal.

    Attributes:
        kept: False when the rehearsal is rolled back.
        outcome: ``gain``, ``no gain``, ``rolled back``, ``not judged``, or ``probe`` (an
            unrehearsed cycle of the counterfactual mode, measured but not judged).
        reason: one line saying why.
        before: the reference's mean real return (None: none yet).
        after: the judged phase's mean real return (None: no episode finished).
        scale: the next rehearsal's length, as a share of the schedule's (0: paused).
    """

    kept: bool
    outcome: str
    reason: str
    before: float | None
    after: float | None
    scale: float

    @property
    def label(self) -> str:
        """The metrics' ``guard`` column: the outcome."""
        return self.outcome


class RehearsalGuard:
    """The rule of the module docstring, as a small state machine the trainer drives.

    The trainer calls :meth:`begin` before a rehearsal (and snapshots the policy), then
    :meth:`judge` with the returns of each real phase's finished episodes; a verdict
    that is not ``kept`` tells it to restore the snapshot.
    """

    def __init__(self, config: GuardConfig) -> None:
        self.config = config
        self.scale = 1.0
        self.reference: list[float] = []
        self.pending = False
        self.paused = 0
        self.kept = 0
        self.rolled_back = 0
        #: counterfactual: rehearsed cycles since the last probe, and the cycles' gains.
        self.since_probe = 0
        self.probes = 0
        self.rehearsed_gains: list[float] = []
        self.unrehearsed_gains: list[float] = []

    @property
    def probing(self) -> bool:
        """Whether the coming cycle is a counterfactual probe (run without rehearsing)."""
        cfg = self.config
        return cfg.counterfactual and self.scale > 0 and self.since_probe >= cfg.probe - 1

    def rehearses(self) -> bool:
        """Whether the coming cycle rehearses (not paused, not a probe)."""
        return self.scale > 0 and not self.probing

    def sim_steps(self, planned: int) -> int:
        """A simulated phase's steps at the current scale (0: skip it)."""
        return max(1, round(planned * self.scale)) if self.rehearses() else 0

    def begin(self) -> None:
        """A rehearsal starts from the policy as it is now (the trainer snapshots it)."""
        self.pending = True

    def judge(self, returns: list[float]) -> Verdict | None:
        """Judge the pending rehearsal by a real phase's episode returns.

        Returns None when no rehearsal was pending (the phase only refreshes the
        reference, and counts down a pause), except for a counterfactual probe, whose
        verdict (``probe``) is always kept.
        """
        cfg = self.config
        enough = len(returns) >= cfg.min_episodes
        if not self.pending:
            probe = self.probing
            before = float(np.mean(self.reference)) if self.reference else None
            measured = cfg.counterfactual and enough and len(self.reference) >= cfg.min_episodes
            gain = self._add_gain(False, returns) if measured else None
            if enough:
                self.reference = list(returns)
            if self.scale == 0:
                self.paused -= 1
                if self.paused <= 0:
                    self.scale = cfg.min_scale
            if not probe:  # a paused phase's gain counts, but the pause decides the scale
                return None
            self.since_probe = 0
            self.probes += 1
            self._follow_gains()
            return Verdict(
                True,
                "probe",
                "unrehearsed cycle: "
                + ("too few episodes to measure" if gain is None else f"gained {gain:.4g}")
                + self._gains_text(),
                before,
                float(np.mean(returns)) if returns else None,
                self.scale,
            )
        self.pending = False
        self.since_probe += 1
        before = float(np.mean(self.reference)) if self.reference else None
        after = float(np.mean(returns)) if returns else None
        if not enough or len(self.reference) < cfg.min_episodes:
            if enough:
                self.reference = list(returns)
            self.kept += 1
            return Verdict(
                True,
                "not judged",
                f"not judged: {len(returns)} episodes after the rehearsal, "
                f"{len(self.reference)} before (need {cfg.min_episodes})",
                before,
                after,
                self.scale,
            )
        outcome = compare(returns, self.reference, cfg.margin)
        if outcome < 0:
            if cfg.counterfactual:  # what rehearsing did, though the rollback undoes it
                self._add_gain(True, returns)
            self.rolled_back += 1
            self._shorten()
            return Verdict(
                False,
                "rolled back",
                f"real return {after:.4g} after the rehearsal against {before:.4g} before "
                f"(n={len(returns)}, {len(self.reference)})",
                before,
                after,
                self.scale,
            )
        self.kept += 1
        if cfg.counterfactual:
            self._add_gain(True, returns)
            self._follow_gains()
        elif outcome > 0:
            self._lengthen()
        else:
            self.scale = max(cfg.min_scale, self.scale * cfg.shrink)
        self.reference = list(returns)
        return Verdict(
            True,
            "gain" if outcome > 0 else "no gain",
            f"real return {after:.4g} after the rehearsal, {before:.4g} before"
            + ("" if outcome > 0 else ": no gain")
            + (self._gains_text() if cfg.counterfactual else ""),
            before,
            after,
            self.scale,
        )

    def _add_gain(self, rehearsed: bool, returns: list[float]) -> float:
        """Record a cycle's gain, the change of the mean real return from the reference."""
        gain = float(np.mean(returns) - np.mean(self.reference))
        gains = self.rehearsed_gains if rehearsed else self.unrehearsed_gains
        gains.append(gain)
        del gains[: -self.config.window]
        return gain

    def _follow_gains(self) -> None:
        """Counterfactual: lengthen or shorten the rehearsals by how their cycles' gains
        compare with the unrehearsed cycles' (two of each at least)."""
        cfg = self.config
        if self.scale == 0 or min(len(self.rehearsed_gains), len(self.unrehearsed_gains)) < 2:
            return
        verdict = compare(self.rehearsed_gains, self.unrehearsed_gains, cfg.margin)
        if verdict > 0:
            self._lengthen()
        elif verdict < 0:
            self._shorten()

    def _lengthen(self) -> None:
        """The next rehearsals ``1 / shrink`` times as long, at most the schedule's."""
        self.scale = lengthened(self.scale, self.config)

    def _shorten(self) -> None:
        """The next rehearsals ``shrink`` times as long; below ``min_scale``, pause for
        ``pause`` real phases (none: rehearse at ``min_scale``)."""
        self.scale, paused = shortened(self.scale, self.config)
        if paused:
            self.paused = paused

    def _gains_text(self) -> str:
        def mean(gains: list[float]) -> str:
            return f"{np.mean(gains):.4g} (n={len(gains)})" if gains else "none yet"

        return (
            f"; mean gain rehearsed {mean(self.rehearsed_gains)}, "
            f"unrehearsed {mean(self.unrehearsed_gains)}"
        )

    def state_dict(self) -> dict[str, Any]:
        """JSON state for a checkpoint."""
        return {
            "scale": self.scale,
            "reference": self.reference,
            "pending": self.pending,
            "paused": self.paused,
            "kept": self.kept,
            "rolled_back": self.rolled_back,
            "since_probe": self.since_probe,
            "probes": self.probes,
            "rehearsed_gains": list(self.rehearsed_gains),
            "unrehearsed_gains": list(self.unrehearsed_gains),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output."""
        self.scale = float(state["scale"])
        self.reference = [float(r) for r in state["reference"]]
        self.pending = bool(state["pending"])
        self.paused = int(state["paused"])
        self.kept = int(state["kept"])
        self.rolled_back = int(state["rolled_back"])
        # Checkpoints written before the counterfactual mode have none of these.
        self.since_probe = int(state.get("since_probe", 0))
        self.probes = int(state.get("probes", 0))
        self.rehearsed_gains = [float(g) for g in state.get("rehearsed_gains", [])]
        self.unrehearsed_gains = [float(g) for g in state.get("unrehearsed_gains", [])]
