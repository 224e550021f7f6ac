"""A rig of your own, as a ``gymnasium.Env``: a motor-driven slider on a rail.

This is the example of docs/own-system.md. On a real rig, ``reset`` would home the
slider and ``step`` would send the motor command and read the encoder; here a few lines
of physics stand in for the hardware, so the example runs anywhere. What rehearsal needs
from it is only what any Gymnasium env gives:

- ``observation_space``: a ``Box`` — here (position m, velocity m/s);
- ``action_space``: a ``Box`` or ``Discrete`` — here the motor command in [-1, 1];
- ``reset(seed=...)`` and ``step(action)`` with Gymnasium's five results.

The task: bring the slider to the centre of the rail (position 0) and hold it there,
with little motor effort. Hitting an end stop (|position| >= 1) ends the episode
(``terminated``) with a penalty; after :data:`EPISODE_TICKS` ticks the run is cut
(``truncated``), as a test bench's run time is.

``rehearsal`` makes it from its name: ``--env examples.own_system.rig_env:RigEnv`` (the
class, built with no arguments), ``--env examples.own_system.rig_env:make_rig`` (a
factory, where a real rig would pass its port and settings), or the id the module
registers, ``examples.own_system.rig_env:RigEnv-v0``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["DT", "EPISODE_TICKS", "RigEnv", "make_rig"]

#: Seconds per control tick.
DT = 0.05
#: Ticks in a run before it is cut.
EPISODE_TICKS = 200
#: Position of the end stops (m).
RAIL = 1.0
#: Reward when the slider hits an end stop.
END_STOP_PENALTY = -20.0


class RigEnv(gym.Env[np.ndarray, np.ndarray]):
    """The slider: position and velocity observed, a motor command applied.

    Args:
        friction: viscous friction (1/s).
        motor_gain: acceleration per unit of command (m/s²).
        noise: standard deviation of the disturbance on the acceleration (m/s²).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, friction: float = 1.5, motor_gain: float = 3.0, noise: float = 0.2) -> None:
        self.friction, self.motor_gain, self.noise = friction, motor_gain, noise
        self.observation_space = spaces.Box(
            low=np.array([-RAIL, -3.0], np.float32),
            high=np.array([RAIL, 3.0], np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.state = np.zeros(2, np.float64)
        self.ticks = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        # Homing leaves the slider somewhere along the rail, at rest.
        self.state = np.array([self.np_random.uniform(-0.7, 0.7), 0.0])
        self.ticks = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        command = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1.0, 1.0))
        position, velocity = self.state
        accel = (
            self.motor_gain * command
            - self.friction * velocity
            + self.noise * self.np_random.standard_normal()
        )
        velocity = float(np.clip(velocity + DT * accel, -3.0, 3.0))
        position = position + DT * velocity
        self.ticks += 1
        hit = abs(position) >= RAIL
        position = float(np.clip(position, -RAIL, RAIL))
        self.state = np.array([position, 0.0 if hit else velocity])
        reward = -(position**2) - 0.1 * velocity**2 - 0.01 * command**2
        if hit:
            reward += END_STOP_PENALTY
        return self._obs(), float(reward), hit, self.ticks >= EPISODE_TICKS, {}

    def _obs(self) -> np.ndarray:
        return self.state.astype(np.float32)


def make_rig() -> RigEnv:
    """A factory: where a real rig would open its port with the bench's settings."""
    return RigEnv(friction=1.5, motor_gain=3.0, noise=0.2)


# The run length, declared the Gymnasium way: compile-sim records it for
# ``--env examples.own_system.rig_env:RigEnv`` (the class is this id's entry point), so the
# simulator's full-length episodes stop where the rig's runs do. ``:RigEnv-v0`` names it too.
if "RigEnv-v0" not in gym.registry:
    gym.register("RigEnv-v0", entry_point=RigEnv, max_episode_steps=EPISODE_TICKS)
