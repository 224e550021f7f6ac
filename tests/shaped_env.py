"""A tiny env whose observations are a (2, 3) Box, registered as ``Shaped2D-v0`` on import.

Gymnasium makes it from ``"tests.shaped_env:Shaped2D-v0"`` (it imports the module first),
as a user's own env would be made: the id is not known to Gymnasium until then.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ENV_ID = "tests.shaped_env:Shaped2D-v0"
MAX_STEPS = 40


class Shaped2D(gym.Env[np.ndarray, np.ndarray]):
    """Observations (2, 3) in [-5, 5], float32; actions (2,) in [-1, 1] move each row."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-5.0, 5.0, (2, 3), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.state = np.zeros((2, 3), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-1, 1, (2, 3)).astype(np.float32)
        return self.state.copy(), {}

    def step(self, action: np.ndarray):
        move = 0.1 * np.asarray(action, np.float32)[:, None]
        self.state = np.clip(self.state + move, -5, 5).astype(np.float32)
        return self.state.copy(), -float(np.abs(self.state).sum()), False, False, {}


if "Shaped2D-v0" not in gym.registry:
    gym.register("Shaped2D-v0", entry_point=Shaped2D, max_episode_steps=MAX_STEPS)
