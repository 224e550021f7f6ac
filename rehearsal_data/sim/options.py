"""The simulated env's options: one frozen dataclass, recorded by the trainer.

The defaults are the paper's simulator (section 3.1): episodes start at real episode
starts, the lookup is the nearest stored action (L2, scaled) in the current cell, no
horizon beyond the source env's time limit, no pessimism. Everything else is an option
from the model-based RL defences (MBPO's branched rollouts, MOPO's reward penalty,
MOReL's HALT state) or a lookup variant for noisy systems. :data:`SIM_PRESETS` names the
paper's (``"paper"``) and the trainer's (``"default"``).

Each option is one field declared with :func:`rehearsal_data.options.option`: its type,
default, help and (where its outside form is not its value) parser. The flags of
``rehearsal train`` and ``eval-sim`` (``--sim-NAME``), the keys of a bench grid
(``sim_NAME``) and a run's ``config.json`` come from the fields, so a new option is a new
field here plus what it does (in :mod:`.dynamics`).

Example::

    cfg = SimEnvConfig(start="recent", recent_n=20_000, horizon=50,
                       pessimism="penalty", penalty_coef=0.5)
    env = gym.make("rehearsal/Sim-v0", artifact="runs/sim", config=cfg)
    # or, equivalently, the same fields as keyword arguments:
    env = gym.make("rehearsal/Sim-v0", artifact="runs/sim", start="recent", horizon=50)
    # the trainer's options, one changed:
    cfg = dataclasses.replace(SIM_PRESETS["default"], horizon=20)
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rehearsal_data.errors import InputError
from rehearsal_data.options import OptionError, check_choices, option

__all__ = [
    "COMBINES",
    "HALT_REWARDS",
    "LINEAR_BOUNDS",
    "LOOKUPS",
    "MODEL_OPTIONS",
    "NEXT_OBS",
    "PESSIMISMS",
    "SIM_PRESETS",
    "STARTS",
    "TERMINATES",
    "SimEnvConfig",
    "config_from_options",
]

Lookup = Literal["action", "joint"]
Combine = Literal["draw", "weighted", "linear"]
LinearBound = Literal["neighbours", "none"]
Terminate = Literal["stored", "tree"]
NextObs = Literal["stored", "delta"]
Start = Literal["episode_starts", "any", "recent", "states"]
Pessimism = Literal["none", "penalty", "halt"]
LOOKUPS: tuple[str, ...] = typing.get_args(Lookup)
COMBINES: tuple[str, ...] = typing.get_args(Combine)
LINEAR_BOUNDS: tuple[str, ...] = typing.get_args(LinearBound)
TERMINATES: tuple[str, ...] = typing.get_args(Terminate)
NEXT_OBS: tuple[str, ...] = typing.get_args(NextObs)
STARTS: tuple[str, ...] = typing.get_args(Start)
PESSIMISMS: tuple[str, ...] = typing.get_args(Pessimism)
#: The named HALT rewards (``SimEnvConfig.halt_reward``), besides a number.
HALT_REWARDS = ("worst", "min")


# ---------------------------------------------------------------- values from outside
# A flag's text, a grid's TOML value or a config.json value → the field's value. Each
# raises ValueError("expected ..."); the caller adds the field's name and what came.
#: The options that make the simulator's model, what a step answers (the rest say where
#: episodes start, when they stop, and how doubt is paid for).
MODEL_OPTIONS = (
    "lookup",
    "next_obs",
    "k",
    "combine",
    "linear_ridge",
    "linear_bound",
    "terminate",
    "joint_obs_weight",
    "uncertainty_weights",
)


def _whole(value: Any, expected: str) -> int:
    if isinstance(value, bool):
        raise ValueError(expected)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, str):
        try:
            return int(value.strip())
        except ValueError:
            pass
    raise ValueError(expected)


def _is_none(value: Any) -> bool:
    return value is None or (isinstance(value, str) and value.strip().lower() == "none")


def _parse_horizon(value: Any) -> int | None:
    if _is_none(value):
        return None
    steps = _whole(value, "expected an integer >= 1, or 0 or 'none' for no horizon")
    return None if steps == 0 else steps


def _parse_time_limit(value: Any) -> int | str | None:
    if _is_none(value):
        return None
    if value == "artifact":
        return "artifact"
    return _whole(value, "expected 'artifact', 'none' or a number of steps")


def _parse_halt_reward(value: Any) -> float | np.number | str | None:
    if value is None or value in HALT_REWARDS:
        return value
    if isinstance(value, int | float | np.number) and not isinstance(value, bool):
        return value
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError("expected 'worst', 'min' or a number") from None


def _parse_weights(value: Any) -> tuple[Any, ...]:
    if isinstance(value, str):
        try:
            return tuple(float(w) for w in value.split(","))
        except ValueError:
            pass
    elif isinstance(value, list | tuple | np.ndarray):
        return tuple(value)
    raise ValueError(
        "expected 3 or 4 comma-separated numbers (action distance, cell radius, few "
        "actions[, stitch distance])"
    )


@dataclass(frozen=True, eq=False)
class SimEnvConfig:
    """Options of :class:`~rehearsal_data.sim.env.RehearsalEnv` (and its vector env).

    Each field is declared once, with its help (``rehearsal train --sim-NAME``, ``eval-sim
    --sim-NAME``, the grid key ``sim_NAME``: :mod:`rehearsal_data.options`). Named presets:
    :data:`SIM_PRESETS`.

    Attributes:
        lookup: ``"action"`` (the paper's): among the current cell's transitions, the one
            whose scaled action is nearest (L2) to the proposed one. ``"joint"``: nearest
            in joint (scaled observation, scaled action) space within the cell, so the
            stored transition that started closest to the current observation wins ties
            between similar actions.
        next_obs: what the step leads to. ``"stored"`` (the paper's): the stored
            transition's next observation, and its cell. ``"delta"``: the current
            observation plus the stored transition's change, ``o + (o'_i - o_i)``
            (clipped to the observation space's bounds), in the cell that observation
            falls in: a nearest-neighbour model of the change rather than of the state,
            so a stored transition that started elsewhere in the cell (the stitch) no
            longer teleports the episode to where that transition ended.
        k: how many of the lookup's nearest stored transitions a step considers; what it
            makes of them is ``combine``. Box actions only; a Discrete action always draws
            among the cell's transitions with that action.
        combine: what a step makes of the ``k`` nearest (Box actions;
            :mod:`rehearsal_data.sim.interpolate`). ``"draw"`` (default): one of them,
            drawn uniformly (env RNG): the nearest when ``k = 1``, a noisy system's spread
            when ``k > 1``. ``"weighted"``: their inverse-distance weighted (``1/d²``)
            reward and change. ``"linear"``: a local linear fit of reward and change in
            (observation, action) over them (weighted ridge regression, ``linear_ridge``),
            evaluated at the current observation and proposed action, so the outcome moves
            with the action; the weighted mean where the fit is ill-conditioned. Both
            predict a change, so they need ``next_obs="delta"``, and ``k >= 2``; both end
            the episode when the terminating neighbours hold more than half the weight.
        linear_ridge: ``λ`` of ``combine="linear"``, against the weighted variance of the
            neighbours' scaled offsets (~0.1–1 a dimension in a cell); larger shrinks the
            fit towards the weighted mean.
        linear_bound: what keeps ``combine="linear"``'s answer near the data.
            ``"neighbours"`` (default): each predicted quantity (the reward, each
            dimension of the change) is clipped to the range its ``k`` neighbours
            answered, so the fit interpolates between what was seen and never
            extrapolates past it; the action still moves the answer within that range.
            ``"none"``: the fit's value as it is, however far outside (on Hopper-v5 a
            1000-step simulated episode then compounded to returns of ~1e16).
        terminate: when a step ends the episode as terminated
            (:mod:`rehearsal_data.sim.termination`). ``"stored"`` (default): when the
            stored transition it takes did (``k > 1`` combines: the neighbours' weighted
            vote). ``"tree"``: when a decision tree fitted on the stored next observations
            and their flags says the simulated next observation ends it (a learned
            termination rule, as MBPO's hand-written ones).
        joint_obs_weight: weight of the observation part in the ``"joint"`` distance:
            ``d² = w·|obs - obs_i|² + |a - a_i|²`` (scaled units).
        start: where episodes start. ``"episode_starts"`` (the paper's): the first
            observation of a stored episode (its first stored step). ``"any"``: any stored
            observation (uniform over transitions). ``"recent"``: one of the ``recent_n``
            most recent stored observations (highest episode id, then step).
            ``"states"``: one of the observations in ``start_states`` (e.g. the states the
            policy visited in the last real phase), each starting in its own cell with
            that real observation.
        recent_n: how many of the most recent stored observations ``"recent"`` draws from.
        start_states: ``(n, obs_dim)`` observations for ``start="states"``, required by
            the env (:func:`config_from_options` checks it when an env is built, so that
            a config may name ``start="states"`` before the states exist: the trainer
            fills in the last real phase's). Not an option of a flag or grid.
        horizon: truncate simulated episodes after this many steps (MBPO's short
            branched rollouts); ``info["end_reason"] == "horizon"``. None: no horizon
            (from outside, also 0 or ``"none"``).
        time_limit: the episode length limit. ``"artifact"`` (default): the source env's
            ``max_episode_steps`` recorded in the artifact (none if unknown); an int: that
            many steps; None: no limit. Truncates with ``end_reason == "time_limit"``.
        pessimism: ``"none"``; ``"penalty"`` (MOPO): reward ``r - penalty_coef·u``;
            ``"halt"`` (MOReL): when ``u > halt_threshold`` the episode ends in an
            absorbing unknown state, ``terminated=True`` with reward ``halt_reward``.
            ``u`` is :mod:`rehearsal_data.sim.uncertainty`'s signal.
        penalty_coef: λ of the reward penalty.
        halt_threshold: the uncertainty above which HALT ends the episode.
        halt_reward: the reward of the HALT step. ``"worst"`` (default): what staying at
            the lowest stored reward would earn for the rest of the episode,
            ``min(r_min, 0) × remaining steps`` (to the horizon or the time limit; 1000
            without either), so that ending in the unknown state is never better than
            any continuation — also where every reward is negative and a plain
            termination would be an escape. ``"min"`` (or None): the lowest stored reward
            ``r_min`` itself (an escape on envs with negative rewards). A number: that
            reward.
        uncertainty_weights: weights of the parts of ``u``: (action distance, cell radius,
            few distinct actions) and optionally a fourth, the stitch distance (default 0),
            see :class:`~rehearsal_data.sim.uncertainty.Uncertainty`.
    """

    lookup: Lookup = option(
        "action",
        help="The stored transition a step takes: action (the paper's: the nearest action "
        "in the cell) or joint (nearest in observation and action).",
    )
    next_obs: NextObs = option(
        "stored",
        help="Where a step leads: stored (the paper's: the stored next observation) or "
        "delta (this observation plus the stored change).",
    )
    k: int = option(1, help="The k nearest stored transitions a step considers (see combine).")
    combine: Combine = option(
        "draw",
        help="What a step makes of the k nearest (Box actions): draw (one of them; k=1: the "
        "nearest), weighted (their inverse-distance weighted reward and change) or linear "
        "(a local linear fit in observation and action); weighted and linear need "
        "next_obs=delta and k >= 2.",
    )
    linear_ridge: float = option(
        0.01, help="Ridge of combine=linear's fit (larger: nearer the weighted mean)."
    )
    linear_bound: LinearBound = option(
        "neighbours",
        help="What bounds combine=linear's answer: neighbours (clipped to the range the k "
        "neighbours answered) or none (the fit as it is, extrapolating).",
    )
    terminate: Terminate = option(
        "stored",
        help="When a step ends the episode: stored (the stored transition's flag; k > 1 "
        "combines: the neighbours' vote) or tree (a decision tree fitted on the stored "
        "next observations, asked at the simulated one).",
    )
    joint_obs_weight: float = option(
        1.0, help="Weight of the observation part in the joint lookup's distance."
    )
    start: Start = option(
        "episode_starts",
        help="Where episodes start: episode_starts (the paper's), any, recent (the "
        "recent_n latest stored states), states (the last real phase's, in training).",
    )
    recent_n: int = option(20_000, help="How many of the latest stored states 'recent' draws from.")
    start_states: np.ndarray | None = option(
        None, help="(n, obs_dim) observations for start='states'.", exposed=False
    )
    horizon: int | None = option(
        None,
        help="Truncate simulated episodes after H steps (0 or none: no horizon).",
        parse=_parse_horizon,
        metavar="H|none",
    )
    time_limit: int | Literal["artifact"] | None = option(
        "artifact",
        help="Episode limit: artifact (the source env's), none, or N steps.",
        parse=_parse_time_limit,
        metavar="artifact|none|N",
    )
    pessimism: Pessimism = option(
        "none",
        help="Where the data is thin: none, penalty (MOPO: r - λu), halt (MOReL: end in "
        "an absorbing unknown state).",
    )
    penalty_coef: float = option(1.0, help="λ of the reward penalty.")
    halt_threshold: float = option(1.0, help="HALT above this uncertainty u.")
    halt_reward: float | Literal["worst", "min"] | None = option(
        "worst",
        help="Reward of the HALT step: worst (the lowest stored reward, if negative, for "
        "the rest of the episode), min (the lowest stored reward), or a number.",
        parse=_parse_halt_reward,
        metavar="worst|min|R",
    )
    uncertainty_weights: tuple[float, ...] = option(
        (1.0, 1.0, 1.0),
        help="Weights of u's parts: action distance, cell radius, few actions, and "
        "optionally stitch distance (else 0).",
        parse=_parse_weights,
        metavar="WA,WR,WN[,WS]",
    )

    def __post_init__(self) -> None:
        check_choices(self)
        _positive_int("k", self.k)
        _positive_int("recent_n", self.recent_n)
        if self.horizon is not None:
            _positive_int("horizon", self.horizon)
        if self.time_limit is not None and self.time_limit != "artifact":
            _positive_int("time_limit", self.time_limit)
        _finite("joint_obs_weight", self.joint_obs_weight, minimum=0.0)
        _finite("linear_ridge", self.linear_ridge, minimum=0.0)
        if self.combine != "draw":
            if self.next_obs != "delta":
                raise OptionError(
                    "combine",
                    f"{self.combine!r} predicts a change of the observation, so it needs "
                    f'next_obs="delta", got next_obs={self.next_obs!r}',
                )
            if self.k < 2:
                raise OptionError(
                    "combine",
                    f"{self.combine!r} combines the k nearest stored transitions: expected "
                    f"k >= 2, got k={self.k}",
                )
        _finite("penalty_coef", self.penalty_coef, minimum=0.0)
        _finite("halt_threshold", self.halt_threshold)
        if self.halt_reward is None:
            object.__setattr__(self, "halt_reward", "min")
        elif isinstance(self.halt_reward, str):
            if self.halt_reward not in HALT_REWARDS:
                raise OptionError(
                    "halt_reward",
                    f"expected {' or '.join(map(repr, HALT_REWARDS))} or a number, "
                    f"got {self.halt_reward!r}",
                )
        else:
            _finite("halt_reward", self.halt_reward)
        weights = tuple(float(w) for w in self.uncertainty_weights)
        if (
            len(weights) not in (3, 4)
            or not all(math.isfinite(w) and w >= 0 for w in weights)
            or not sum(weights) > 0
        ):
            raise OptionError(
                "uncertainty_weights",
                "expected 3 or 4 finite weights >= 0 with a positive sum (action distance, "
                "cell radius, few actions[, stitch distance]), got "
                f"{self.uncertainty_weights!r}",
            )
        object.__setattr__(self, "uncertainty_weights", weights)
        if self.start_states is not None:
            if self.start != "states":
                raise OptionError(
                    "start_states", f'only used with start="states", got start={self.start!r}'
                )
            states = np.asarray(self.start_states, dtype=np.float64)
            if states.ndim != 2 or states.shape[0] == 0:
                raise OptionError(
                    "start_states",
                    f"expected an (n, obs_dim) array with n >= 1, got shape {states.shape}",
                )
            if not np.isfinite(states).all():
                raise OptionError("start_states", "expected finite values, got NaN or inf")
            states = states.copy()
            states.setflags(write=False)
            object.__setattr__(self, "start_states", states)

    def with_model_of(self, other: SimEnvConfig) -> SimEnvConfig:
        """This config with ``other``'s answer to a step (its :data:`MODEL_OPTIONS`), and
        its own starts, horizon, limit and pessimism: e.g. the trainer evaluating in
        ``SIM_PRESETS["default"]``'s model a policy that rehearsed in another
        (``--sim-eval-lookup``)."""
        return dataclasses.replace(self, **{f: getattr(other, f) for f in MODEL_OPTIONS})

    def with_start_states(self, states: np.ndarray | None) -> SimEnvConfig:
        """These options with ``start="states"`` resolved: from ``states``, or, with none
        (before a run's first real phase, or measuring a run's policy outside it), from
        the ``recent_n`` most recent stored states. Other starts are returned as they are.

        Args:
            states: ``(n, obs_dim)`` observations (the last real phase's), or None.
        """
        if self.start != "states":
            return self
        if states is None:
            return dataclasses.replace(self, start="recent")
        return dataclasses.replace(self, start_states=states)

    def model(self) -> SimEnvConfig:
        """These options' model (:data:`MODEL_OPTIONS`), every other option at its default
        and no time limit: what a fidelity measurement steps, away from starts, limits
        and pessimism."""
        return SimEnvConfig(
            **{name: getattr(self, name) for name in MODEL_OPTIONS},
            time_limit=None,
        )

    def __eq__(self, other: object) -> bool:
        # By value (start_states by content), so that a run's config read back from
        # config.json equals the one written.
        if type(other) is not type(self):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """The config as plain JSON types (``start_states`` summarized by count and sha256)."""
        out: dict[str, Any] = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "start_states" and value is not None:
                value = {
                    "count": int(value.shape[0]),
                    "sha256": hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest(),
                }
            elif isinstance(value, tuple):
                value = list(value)
            out[field.name] = value
        return out


def config_from_options(config: SimEnvConfig | None = None, **options: Any) -> SimEnvConfig:
    """Build a :class:`SimEnvConfig` for an env from a config and/or keyword options
    (options win), and check that it can serve one (``start="states"`` has its states).

    Raises:
        InputError: an unknown option (the message lists the valid ones) or a bad value.
    """
    names = {f.name for f in dataclasses.fields(SimEnvConfig)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise InputError(f"unknown simulator option(s) {unknown}; valid options: {sorted(names)}")
    if config is None:
        config = SimEnvConfig(**options)
    elif not isinstance(config, SimEnvConfig):
        raise InputError(f"option config: expected a SimEnvConfig, got {type(config).__name__}")
    elif options:
        config = dataclasses.replace(config, **options)
    if config.start == "states" and config.start_states is None:
        raise OptionError("start_states", 'required with start="states", got None')
    return config


def _positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise OptionError(name, f"expected an integer >= 1, got {value!r}")


def _finite(name: str, value: Any, minimum: float | None = None) -> None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise OptionError(name, f"expected a number, got {value!r}") from None
    if not math.isfinite(number) or (minimum is not None and number < minimum):
        bound = f" >= {minimum}" if minimum is not None else ""
        raise OptionError(name, f"expected a finite number{bound}, got {value!r}")


#: Named sets of options. ``"paper"``: the sim env's own defaults, the paper's simulator
#: (section 3.1). ``"default"``: ``rehearsal train``'s, MBPO-style short branched
#: rollouts (50 steps from the most recent 20k real states) with the joint lookup and
#: ``next_obs="delta"``, no pessimism; chosen on Hopper-v5 (5 seeds a config), Pendulum-v1
#: and InvertedPendulum-v5 (5 seeds), docs/benchmarks.md, "Defaults": the paper's full
#: episodes from real episode starts collapse on Hopper, and HALT at a fixed threshold
#: broke InvertedPendulum. ``"offpolicy"``: the trainer's for SAC and TD3, whose
#: critic learns from the simulated action's effect: ``"default"`` with a step answered
#: by the bounded local linear fit of the 32 nearest stored transitions, which responds to
#: the action where the nearest one does not, and episodes ended by a learned tree, where
#: a 32-neighbour vote almost never ends one (docs/benchmarks.md, "The lever, measured").
_TRAINER = SimEnvConfig(
    start="recent",
    recent_n=20_000,
    horizon=50,
    lookup="joint",
    next_obs="delta",
    halt_reward="worst",
)
SIM_PRESETS: Mapping[str, SimEnvConfig] = types.MappingProxyType(
    {
        "paper": SimEnvConfig(),
        "default": _TRAINER,
        "offpolicy": dataclasses.replace(_TRAINER, combine="linear", k=32, terminate="tree"),
    }
)
