"""A noisy system for the benchmarks: Pendulum-v1 whose actuator adds Gaussian noise.

The paper claims that combining several stored transitions (k > 1) pays where the system
is noisy, since one stored outcome is then one draw of the noise. To test it, importing
this module registers ``NoisyPendulum-v1``: Pendulum-v1 (200 steps an episode) whose
applied torque is the commanded one plus N(0, (0.25 × max torque)²), clipped to the
torque range. Gymnasium's ``module:EnvId`` form imports it, so a grid or a command names
the env as ``benchmarks.noisy_envs:NoisyPendulum-v1`` (run from the project's root, or
with it on ``PYTHONPATH``)::

    rehearsal ingest gym:benchmarks.noisy_envs:NoisyPendulum-v1 --dataset data/noisy --steps 2000
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv

__all__ = ["NOISE_STD", "NoisyActions", "make_noisy_pendulum"]

#: The actuator noise's standard deviation, as a share of the action's half range.
NOISE_STD = 0.25


class NoisyActions(gym.ActionWrapper):  # type: ignore[type-arg]
    """Adds N(0, (std × half range)²) to every ``Box`` action, then clips it to the box.

    The noise is drawn from the env's own ``np_random``, so a seeded reset makes it
    reproducible.
    """

    def __init__(self, env: gym.Env[Any, Any], std: float = NOISE_STD) -> None:
        super().__init__(env)
        space = env.action_space
        assert isinstance(space, gym.spaces.Box)
        self.low, self.high = space.low, space.high
        self.scale = std * (space.high - space.low) / 2.0

    def action(self, action: Any) -> Any:
        noise = self.np_random.normal(0.0, 1.0, size=self.scale.shape) * self.scale
        return np.clip(np.asarray(action) + noise, self.low, self.high).astype(self.low.dtype)


def make_noisy_pendulum(**kwargs: Any) -> gym.Env[Any, Any]:
    """Pendulum-v1's dynamics behind a noisy actuator (the registry adds the time limit)."""
    return NoisyActions(PendulumEnv(**kwargs))


if "NoisyPendulum-v1" not in gym.registry:
    gym.register(id="NoisyPendulum-v1", entry_point=make_noisy_pendulum, max_episode_steps=200)
