"""Small hand-made transition data for the data-wing tests."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

OBS_SPACE = spaces.Box(-10.0, 10.0, (2,), np.float64)
ACT_SPACE = spaces.Box(-1.0, 1.0, (1,), np.float32)


def episodes(n_episodes: int, length: int, seed: int = 0, first_id: int = 0) -> dict[str, Any]:
    """Columns of ``n_episodes`` episodes of ``length`` steps on a 2-D point mass."""
    rng = np.random.default_rng(seed)
    n = n_episodes * length
    obs = rng.uniform(-1, 1, (n, 2))
    action = rng.uniform(-1, 1, (n, 1))
    terminated = np.zeros(n, bool)
    terminated[length - 1 :: length] = True
    return {
        "episode_id": np.repeat(np.arange(first_id, first_id + n_episodes), length),
        "step": np.tile(np.arange(length), n_episodes),
        "obs": obs,
        "action": action,
        "reward": -np.square(obs).sum(1),
        "next_obs": obs + 0.1 * action,
        "terminated": terminated,
        "truncated": np.zeros(n, bool),
    }
