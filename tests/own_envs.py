"""A user's own env, in every form ``--env`` takes, and the mistakes it should refuse.

``tests.own_envs:Drift`` (a class), ``tests.own_envs:make_drift`` (a factory) and
``tests.own_envs:Drift-v0`` (Gymnasium's ``module:EnvId``, registered on import) all name
the same small env; the other names are each one way to get a spec wrong.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: Steps in an episode of :class:`Drift` (it truncates itself: no ``TimeLimit`` needed).
EPISODE = 25


class Drift(gym.Env[np.ndarray, np.ndarray]):
    """A point on a line pushed by the action; reward ``-|x|``; truncates after ``EPISODE``."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    #: Instances built in this process (a test counts connections to its "hardware").
    made = 0

    def __init__(self) -> None:
        Drift.made += 1
        self.observation_space = spaces.Box(-10.0, 10.0, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.x = np.zeros(1, np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-2, 2, (1,)).astype(np.float32)
        self.t = 0
        return self.x.copy(), {}

    def step(self, action: np.ndarray):
        push = 0.5 * float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1, 1))
        self.x = np.clip(self.x + push, -10, 10).astype(np.float32)
        self.t += 1
        return self.x.copy(), -float(abs(self.x[0])), False, self.t >= EPISODE, {}


def make_drift() -> Drift:
    """A factory: what ``module:factory`` names."""
    return Drift()


class NeedsPort(Drift):
    """An env class whose constructor needs an argument (a serial port, say)."""

    def __init__(self, port: str) -> None:
        super().__init__()
        self.port = port


class Busy(Drift):
    """An env whose constructor fails, as a rig that is switched off does."""

    def __init__(self) -> None:
        raise OSError("the serial port is busy")


class Flaky(Drift):
    """An env whose link drops at its 30th step (in the second episode)."""

    def __init__(self) -> None:
        super().__init__()
        self.total = 0

    def step(self, action: np.ndarray):
        self.total += 1
        if self.total == 30:
            raise OSError("the link dropped")
        return super().step(action)


class NotAnEnv:
    """A class, but not a ``gymnasium.Env``."""


class DictObs(Drift):
    """An env whose observations rehearsal cannot model (a Dict space)."""

    def __init__(self) -> None:
        super().__init__()
        self.observation_space = spaces.Dict({"x": spaces.Box(-10.0, 10.0, (1,), np.float32)})


def make_nothing() -> str:
    """A factory that returns something else than an env."""
    return "not an env"


#: Neither a class nor a callable.
SETTINGS = {"port": "/dev/ttyUSB0"}
#: An env built at import: refused (rehearsal opens the env when it needs it).
INSTANCE = Drift()

if "Drift-v0" not in gym.registry:
    gym.register("Drift-v0", entry_point=Drift, max_episode_steps=EPISODE)
