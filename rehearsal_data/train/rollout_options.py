"""The options of off-policy rehearsal (``rehearsal train --rollout-*``): one frozen dataclass.

What each field does is in :class:`RolloutConfig`; the rollouts themselves are in
:mod:`.rollouts`. Kept apart from them so that reading a run's config needs no torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from rehearsal_data.options import OptionError, check_choices, option

__all__ = ["RolloutConfig", "parse_horizon"]


def parse_horizon(spec: str | int) -> tuple[int, int, int, int]:
    """``"5"`` → (5, 5, 0, 0); ``"1,15,20000,100000"`` → (1, 15, 20000, 100000).

    Raises:
        InputError: naming the field, the forms and what came.
    """
    text = str(spec).strip()
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) == 1:
        values = [values[0], values[0], 0, 0]
    if (
        len(values) != 4
        or min(values[:2]) < 1
        or values[2] < 0
        or values[3] < values[2]
        or (values[0] != values[1] and values[3] == values[2])
    ):
        raise OptionError(
            "horizon",
            "expected H (an integer >= 1) or 'H0,H1,FROM,TO' (H grows from H0 at FROM real "
            f"steps to H1 at TO, FROM < TO), got {spec!r}",
            RolloutConfig,
        )
    return values[0], values[1], values[2], values[3]


def _optional_number(value: Any) -> float | None:
    """``"none"`` or None → None; a number (or its text) → float."""
    if value is None or (isinstance(value, str) and value.strip().lower() == "none"):
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError("expected a number or 'none'") from None


@dataclass(frozen=True)
class RolloutConfig:
    """How an off-policy learner rehearses (``rehearsal train --rollout-NAME``, grid key
    ``rollout_NAME``; each field declared once, :mod:`rehearsal_data.options`).

    Attributes:
        ratio: share of every gradient batch drawn from simulated transitions, in [0, 1).
            0 (the default): learn from real transitions only; the simulator still
            evaluates the policy (no real trial spent) and, without real evaluation, picks
            the kept one. Rehearsing (0.5, say) was level with real-only SAC on Hopper-v5,
            Pendulum-v1, InvertedPendulum-v5 and Swimmer-v5, slower on
            InvertedDoublePendulum-v5 and below it on Reacher-v5 (docs/benchmarks.md,
            "Which learner on Box actions"), so it is opted into.
        every: real steps between rollout rounds.
        count: branched rollouts per round, stepped as one batch.
        horizon: steps per rollout: ``"H"``, or ``"H0,H1,FROM,TO"`` growing linearly
            from H0 at FROM real steps to H1 at TO.
        keep: rounds of rollouts the simulated buffer holds (its size is
            ``keep × count × max H``).
        recent_n: rollouts start at one of the real buffer's ``recent_n`` most recent
            observations (0: any of them).
        max_uncertainty: drop a step, and end its rollout, when its uncertainty u(s, a)
            exceeds this (None: keep all).
        max_distance: drop a step, and end its rollout, when its stitch distance exceeds
            this: how far the rollout's current, model-made state is from the stored
            transition the step is answered from, in units of the stored observations'
            spread (``g / D_o`` of :mod:`rehearsal_data.sim.uncertainty`, whatever u's
            weights). None (the default): keep all. The rollouts then stay near the data;
            on Reacher-v5 0.25 took rehearsing SAC from -23.4 to -6.6 (docs/benchmarks.md).
        noise: TD3's exploration noise for rollouts (std in [-1, 1] action units); SAC
            samples its own stochastic policy.
        conservative: beta of a conservative critic term on simulated states (COMBO's,
            :mod:`.conservative`): each critic update also lowers the mean Q of the
            current policy's actions at the batch's simulated states and raises the mean
            Q of the batch's real (state, action) pairs, by ``beta × (E_sim Q − E_real Q)``
            added to the critic's loss. 0 (the default): SB3's critic loss as it is.
        actor: the states the actor (and SAC's entropy coefficient) learns at: ``"all"``
            (the default, SB3's way) the whole mixed batch; ``"real"`` the batch's real
            rows only, the simulated ones still teaching the critic
            (:mod:`.actor_states`; no lever on Reacher-v5, docs/benchmarks.md).
    """

    ratio: float = option(
        0.0,
        help="Share of each gradient batch drawn from simulated transitions, in [0, 1); "
        "0: real only, the simulator evaluating; 0.5 rehearses as MBPO does.",
    )
    every: int = option(250, help="Real steps between rollout rounds.")
    count: int = option(1000, help="Branched rollouts per round, stepped as one batch.")
    horizon: str = option(
        "5",
        help="Steps per rollout: H, or H0,H1,FROM,TO (H grows from H0 at FROM real steps to H1 at TO).",
        metavar="H|H0,H1,FROM,TO",
    )
    keep: int = option(20, help="Rounds of rollouts the simulated buffer keeps (FIFO).")
    recent_n: int = option(
        0, help="Start rollouts at one of the real buffer's N most recent observations; 0: any."
    )
    max_uncertainty: float | None = option(
        None,
        help="Drop steps (and end their rollout) whose uncertainty u exceeds this; none: keep all.",
        parse=_optional_number,
        metavar="U|none",
    )
    max_distance: float | None = option(
        None,
        help="Drop steps (and end their rollout) whose state is farther than D from the stored "
        "transition answering it, in units of the data's spread; none: keep all.",
        parse=_optional_number,
        metavar="D|none",
    )
    noise: float = option(
        0.1, help="TD3's rollout exploration noise (std in [-1, 1] action units)."
    )
    conservative: float = option(
        0.0,
        help="Beta of a conservative critic term (COMBO's): lower Q of the policy's actions "
        "at simulated states, raise Q of real pairs; 0: off.",
    )
    actor: Literal["all", "real"] = option(
        "all",
        help="States the actor learns at: all (the mixed batch) or real (its real rows only; "
        "simulated rows still teach the critic).",
    )

    def __post_init__(self) -> None:
        check_choices(self)
        if not (_number(self.ratio) and 0.0 <= float(self.ratio) < 1.0):
            raise OptionError(
                "ratio", f"expected a share in [0, 1), got {self.ratio!r}", RolloutConfig
            )
        for name in ("every", "count", "keep"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise OptionError(name, f"expected an integer >= 1, got {value!r}", RolloutConfig)
        if (
            isinstance(self.recent_n, bool)
            or not isinstance(self.recent_n, int)
            or self.recent_n < 0
        ):
            raise OptionError(
                "recent_n", f"expected an integer >= 0, got {self.recent_n!r}", RolloutConfig
            )
        object.__setattr__(self, "horizon", str(self.horizon).replace(" ", ""))
        parse_horizon(self.horizon)
        for name in ("max_uncertainty", "max_distance"):
            value = getattr(self, name)
            if value is not None and not (_number(value) and float(value) >= 0):
                raise OptionError(
                    name, f"expected a number >= 0 or none, got {value!r}", RolloutConfig
                )
        for name in ("noise", "conservative"):
            value = getattr(self, name)
            if not (_number(value) and float(value) >= 0):
                raise OptionError(name, f"expected a number >= 0, got {value!r}", RolloutConfig)

    def horizon_at(self, real_steps: int) -> int:
        """The rollout horizon after ``real_steps`` real steps."""
        h0, h1, lo, hi = parse_horizon(self.horizon)
        if h0 == h1 or real_steps <= lo:
            return h0
        if real_steps >= hi:
            return h1
        return round(h0 + (h1 - h0) * (real_steps - lo) / (hi - lo))

    @property
    def max_horizon(self) -> int:
        """The longest horizon the schedule reaches."""
        h0, h1, _, _ = parse_horizon(self.horizon)
        return max(h0, h1)

    @property
    def sim_size(self) -> int:
        """Transitions the simulated buffer keeps."""
        return self.keep * self.count * self.max_horizon


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
