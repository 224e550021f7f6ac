"""Gymnasium spaces as plain JSON, and the checks every wing runs on them.

A dataset, an artifact and a run all record the spaces they were made for, so that data
from one env is never mixed with another's. Spaces are written as JSON (never pickled):
``{"type": "Box", "shape": [11], "dtype": "float64", "low": [...], "high": [...]}`` or
``{"type": "Discrete", "n": 3, "start": 0}``. Infinite bounds are the strings ``"inf"``
and ``"-inf"`` so the JSON stays standard.

Example:
    >>> import gymnasium as gym
    >>> d = space_to_dict(gym.spaces.Discrete(3))
    >>> space_from_dict(d) == gym.spaces.Discrete(3)
    True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.errors import InputError

__all__ = [
    "action_dim",
    "box_shape",
    "check_same_spaces",
    "check_supported",
    "describe_space",
    "obs_dim",
    "space_from_dict",
    "space_to_dict",
    "spaces_match",
]


def _bound_to_json(x: float) -> float | str:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


def _bound_from_json(x: float | str) -> float:
    return float(x)  # float("inf") and float("-inf") parse the strings back


def space_to_dict(space: spaces.Space[Any]) -> dict[str, Any]:
    """Encode a ``Box`` or ``Discrete`` space as JSON-ready dict.

    Raises:
        InputError: for any other kind of space.
    """
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": [_bound_to_json(v) for v in space.low.reshape(-1).tolist()],
            "high": [_bound_to_json(v) for v in space.high.reshape(-1).tolist()],
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    raise InputError(f"rehearsal supports Box and Discrete spaces, got {space!r}")


def space_from_dict(data: dict[str, Any]) -> spaces.Space[Any]:
    """Decode what :func:`space_to_dict` wrote.

    Raises:
        InputError: when the dict is not a recognised space.
    """
    kind = data.get("type")
    try:
        if kind == "Box":
            shape = tuple(int(s) for s in data["shape"])
            dtype = np.dtype(data["dtype"])
            low = np.array([_bound_from_json(v) for v in data["low"]], dtype=dtype).reshape(shape)
            high = np.array([_bound_from_json(v) for v in data["high"]], dtype=dtype).reshape(shape)
            return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
        if kind == "Discrete":
            return spaces.Discrete(int(data["n"]), start=int(data.get("start", 0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"malformed {kind} space record {data!r}: {exc}") from None
    raise InputError(f"unknown space type {kind!r}; expected 'Box' or 'Discrete'")


def check_supported(observation_space: spaces.Space[Any], action_space: spaces.Space[Any]) -> None:
    """Refuse spaces rehearsal cannot model: observations must be ``Box``, actions ``Box`` or ``Discrete``."""
    if not isinstance(observation_space, spaces.Box):
        raise InputError(
            f"rehearsal needs a Box observation space, got {type(observation_space).__name__}"
        )
    if not isinstance(action_space, spaces.Box | spaces.Discrete):
        raise InputError(
            f"rehearsal needs a Box or Discrete action space, got {type(action_space).__name__}"
        )


def obs_dim(space: spaces.Space[Any]) -> int:
    """Width of a flattened observation vector."""
    return int(np.prod(box_shape(space)))


def box_shape(space: spaces.Space[Any]) -> tuple[int, ...]:
    """The shape of observations from a Box space (the only kind rehearsal models)."""
    if not isinstance(space, spaces.Box):
        raise InputError(f"observations must come from a Box space, got {type(space).__name__}")
    return space.shape


def action_dim(space: spaces.Space[Any]) -> int:
    """Width of a stored action vector: the flattened Box, or 1 for a Discrete index."""
    if isinstance(space, spaces.Discrete):
        return 1
    if isinstance(space, spaces.Box):
        return int(np.prod(space.shape))
    raise InputError(f"actions must come from a Box or Discrete space, got {type(space).__name__}")


def spaces_match(a: spaces.Space[Any], b: spaces.Space[Any]) -> bool:
    """Whether two spaces describe the same data (type, shape, bounds; dtype is not compared).

    Bounds are compared with a float32 tolerance, since a space may have been rebuilt from
    a float32 env or from JSON.
    """
    if isinstance(a, spaces.Discrete) and isinstance(b, spaces.Discrete):
        return int(a.n) == int(b.n) and int(a.start) == int(b.start)
    if isinstance(a, spaces.Box) and isinstance(b, spaces.Box):
        if a.shape != b.shape:
            return False
        return bool(
            np.allclose(a.low, b.low, rtol=1e-6, atol=1e-6, equal_nan=True)
            and np.allclose(a.high, b.high, rtol=1e-6, atol=1e-6, equal_nan=True)
        )
    return False


def check_same_spaces(
    expected: tuple[spaces.Space[Any], spaces.Space[Any]],
    given: tuple[spaces.Space[Any], spaces.Space[Any]],
    refuse: Callable[[str, str, str], str],
) -> None:
    """Refuse ``given`` spaces that are not ``expected``'s: the one space check of the package.

    The spaces are compared with :func:`spaces_match`; the message is the caller's, who
    knows what the two are (a dataset and an env, an artifact and a policy, ...).

    Args:
        expected: ``(observation_space, action_space)`` the data must fit.
        given: ``(observation_space, action_space)`` that came.
        refuse: ``(name, expected, given) -> message`` for the first pair that differs:
            ``name`` is ``"observation"`` or ``"action"``, the spaces as
            :func:`describe_space` words them.

    Raises:
        InputError: with ``refuse``'s message.

    Example:
        >>> box, other = spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (4,))
        >>> check_same_spaces((box, box), (other, box), lambda n, e, g: f"{n}: {g} is not {e}")
        Traceback (most recent call last):
        rehearsal_data.errors.InputError: observation: Box(4,) float32 [-1, 1] is not Box(3,) float32 [-1, 1]
    """
    for name, mine, theirs in zip(("observation", "action"), expected, given, strict=True):
        if not spaces_match(mine, theirs):
            raise InputError(refuse(name, describe_space(mine), describe_space(theirs)))


def describe_space(space: spaces.Space[Any]) -> str:
    """A short human description, e.g. ``Box(11,) float64 [-inf, inf]`` or ``Discrete(3)``."""
    if isinstance(space, spaces.Box):
        lo, hi = float(np.min(space.low)), float(np.max(space.high))
        return f"Box{space.shape} {space.dtype} [{lo:g}, {hi:g}]"
    if isinstance(space, spaces.Discrete):
        start = f", start={space.start}" if int(space.start) else ""
        return f"Discrete({space.n}{start})"
    return repr(space)
