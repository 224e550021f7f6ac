"""The simulated env's options: one frozen dataclass, recorded by the trainer.

The defaults are the paper's simulator (section 3.1): episodes start at real episode
starts, the lookup is the nearest stored action (L2, scaled) in the current cell, no
horizon beyond the source env's time limit, no pessimism. Everything else is an option
from the model-based RL defences (MBPO's branched rollouts, MOPO's reward penalty,
MOReL's HALT state) or a lookup variant for noisy systems.

Example::

    cfg = SimEnvConfig(start="recent", recent_n=20_000, horizon=50,
                       pessimism="penalty", penalty_coef=0.5)
    env = gym.make("rehearsal/Sim-v0", artifact="runs/sim", config=cfg)
    # or, equivalently, the same fields as keyword arguments:
    env = gym.make("rehearsal/Sim-v0", artifact="runs/sim", start="recent", horizon=50)
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rehearsal_data.errors import InputError

__all__ = [
    "LOOKUPS",
    "NEXT_OBS",
    "PESSIMISMS",
    "STARTS",
    "SimEnvConfig",
    "config_from_options",
]

LOOKUPS = ("action", "joint")
STARTS = ("episode_starts", "any", "recent", "states")
PESSIMISMS = ("none", "penalty", "halt")
NEXT_OBS = ("stored", "delta")
#: The named HALT rewards (``SimEnvConfig.halt_reward``), besides a number.
HALT_REWARDS = ("worst", "min")


@dataclass(frozen=True, eq=False)
class SimEnvConfig:
    """Options of :class:`~rehearsal_data.sim.env.RehearsalEnv` (and its vector env).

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
        k: with ``k > 1`` the transition is drawn uniformly (env RNG) among the ``k``
            nearest of the lookup, for noisy systems. Box actions only; a Discrete action
            always draws among the cell's transitions with that action.
        joint_obs_weight: weight of the observation part in the ``"joint"`` distance:
            ``d² = w·|obs - obs_i|² + |a - a_i|²`` (scaled units).
        start: where episodes start. ``"episode_starts"`` (the paper's): the first
            observation of a stored episode (its first stored step). ``"any"``: any stored observation (uniform
            over transitions). ``"recent"``: one of the ``recent_n`` most recent stored
            observations (highest episode id, then step). ``"states"``: one of the
            observations in ``start_states`` (e.g. the states the policy visited in the
            last real phase), each starting in its own cell with that real observation.
        recent_n: how many of the most recent stored observations ``"recent"`` draws from.
        start_states: ``(n, obs_dim)`` observations for ``start="states"``.
        horizon: truncate simulated episodes after this many steps (MBPO's short
            branched rollouts); ``info["end_reason"] == "horizon"``. None: no horizon.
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
            ``r_min`` itself (before 14 Dec 2026 the default; an escape on envs with
            negative rewards). A number: that reward.
        uncertainty_weights: weights of the parts of ``u``: (action distance, cell radius,
            few distinct actions) and optionally a fourth, the stitch distance (default 0),
            see :class:`~rehearsal_data.sim.uncertainty.Uncertainty`.
    """

    lookup: Literal["action", "joint"] = "action"
    next_obs: Literal["stored", "delta"] = "stored"
    k: int = 1
    joint_obs_weight: float = 1.0
    start: Literal["episode_starts", "any", "recent", "states"] = "episode_starts"
    recent_n: int = 20_000
    start_states: np.ndarray | None = None
    horizon: int | None = None
    time_limit: int | Literal["artifact"] | None = "artifact"
    pessimism: Literal["none", "penalty", "halt"] = "none"
    penalty_coef: float = 1.0
    halt_threshold: float = 1.0
    halt_reward: float | Literal["worst", "min"] | None = "worst"
    uncertainty_weights: tuple[float, ...] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        _choice("lookup", self.lookup, LOOKUPS)
        _choice("next_obs", self.next_obs, NEXT_OBS)
        _choice("start", self.start, STARTS)
        _choice("pessimism", self.pessimism, PESSIMISMS)
        _positive_int("k", self.k)
        _positive_int("recent_n", self.recent_n)
        if self.horizon is not None:
            _positive_int("horizon", self.horizon)
        if self.time_limit is not None and self.time_limit != "artifact":
            _positive_int("time_limit", self.time_limit)
        _finite("joint_obs_weight", self.joint_obs_weight, minimum=0.0)
        _finite("penalty_coef", self.penalty_coef, minimum=0.0)
        _finite("halt_threshold", self.halt_threshold)
        if self.halt_reward is None:
            object.__setattr__(self, "halt_reward", "min")
        elif isinstance(self.halt_reward, str):
            if self.halt_reward not in HALT_REWARDS:
                raise InputError(
                    f"option halt_reward: expected {' or '.join(map(repr, HALT_REWARDS))} or a "
                    f"number, got {self.halt_reward!r}"
                )
        else:
            _finite("halt_reward", self.halt_reward)
        weights = tuple(float(w) for w in self.uncertainty_weights)
        if (
            len(weights) not in (3, 4)
            or not all(math.isfinite(w) and w >= 0 for w in weights)
            or not sum(weights) > 0
        ):
            raise InputError(
                "option uncertainty_weights: expected 3 or 4 finite weights >= 0 with a "
                "positive sum (action distance, cell radius, few actions[, stitch "
                f"distance]), got {self.uncertainty_weights!r}"
            )
        object.__setattr__(self, "uncertainty_weights", weights)
        if self.start == "states":
            if self.start_states is None:
                raise InputError('option start_states: required with start="states", got None')
            states = np.asarray(self.start_states, dtype=np.float64)
            if states.ndim != 2 or states.shape[0] == 0:
                raise InputError(
                    f"option start_states: expected an (n, obs_dim) array with n >= 1, got shape {states.shape}"
                )
            if not np.isfinite(states).all():
                raise InputError("option start_states: expected finite values, got NaN or inf")
            states = states.copy()
            states.setflags(write=False)
            object.__setattr__(self, "start_states", states)
        elif self.start_states is not None:
            raise InputError(
                f'option start_states: only used with start="states", got start={self.start!r}'
            )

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
    """Build a :class:`SimEnvConfig` from a config and/or keyword options (options win).

    Raises:
        InputError: an unknown option (the message lists the valid ones) or a bad value.
    """
    names = {f.name for f in dataclasses.fields(SimEnvConfig)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise InputError(f"unknown simulator option(s) {unknown}; valid options: {sorted(names)}")
    if config is None:
        return SimEnvConfig(**options)
    if not isinstance(config, SimEnvConfig):
        raise InputError(f"option config: expected a SimEnvConfig, got {type(config).__name__}")
    return dataclasses.replace(config, **options) if options else config


def _choice(name: str, value: Any, valid: tuple[str, ...]) -> None:
    if value not in valid:
        raise InputError(f"option {name}: expected one of {list(valid)}, got {value!r}")


def _positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InputError(f"option {name}: expected an integer >= 1, got {value!r}")


def _finite(name: str, value: Any, minimum: float | None = None) -> None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"option {name}: expected a number, got {value!r}") from None
    if not math.isfinite(number) or (minimum is not None and number < minimum):
        bound = f" >= {minimum}" if minimum is not None else ""
        raise InputError(f"option {name}: expected a finite number{bound}, got {value!r}")
