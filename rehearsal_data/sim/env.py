"""``rehearsal/Sim-v0``: the data-driven simulator as a plain :class:`gymnasium.Env`.

State = the cell of the current observation; the observation handed out is a real
stored one (a start observation, or the ``next_obs`` of the transition taken, never a
centroid), unless ``next_obs="delta"``: then it is the current observation moved by the
stored transition's change. ``step(a)`` answers with the stored transition of the
current cell whose scaled action is nearest to ``a`` (see
:mod:`rehearsal_data.sim.dynamics` for the lookup variants), handing out its reward,
``next_obs`` and ``terminated``.

Episodes end:

- ``terminated``: the stored transition terminated (``info["end_reason"] == "terminated"``),
  or pessimism with HALT judged the step unknown (``"halted"``, ``info["halted"]``);
- ``truncated``: the transition leads into a cell with no outgoing transition
  (``"dead_end"``, ``info["dead_end"]``), the horizon H (``"horizon"``), or the episode
  limit (``"time_limit"``: the source env's ``max_episode_steps`` recorded in the
  artifact). The env applies that limit itself because ``gym.make`` only knows the limit
  registered with the id, while this one comes with the artifact; ``gym.make(...,
  max_episode_steps=N)`` still adds Gymnasium's ``TimeLimit`` on top as usual.

Example::

    import gymnasium as gym
    import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)

    env = gym.make("rehearsal/Sim-v0", artifact="runs/sim", start="recent", horizon=50)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["cell"], info["row"], info["action_distance"], info["end_reason"]
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import error as gym_error
from gymnasium import spaces

from rehearsal_data.errors import InputError
from rehearsal_data.sim.dynamics import END_REASONS, SimDynamics, StepBatch
from rehearsal_data.sim.options import SimEnvConfig, config_from_options
from rehearsal_data.sim.tables import SimTables, load_tables

__all__ = ["RehearsalEnv", "check_actions"]


class RehearsalEnv(gym.Env[np.ndarray, Any]):
    """The simulator over one artifact.

    Args:
        artifact: a loaded :class:`~rehearsal_data.sim.artifact.SimArtifact`, the path of
            one, or :class:`~rehearsal_data.sim.tables.SimTables`.
        config: a :class:`~rehearsal_data.sim.options.SimEnvConfig`.
        render_mode: must be None (nothing to render: the simulator has no picture).
        **options: :class:`SimEnvConfig` fields, overriding ``config``'s.

    Attributes:
        observation_space, action_space: the artifact's.
        config: the resolved options.
        tables: the artifact's arrays. dynamics: the transition rule.
        halt_count: HALT terminations since the env was made.

    Raises:
        InputError: an unknown option or bad value, an artifact that cannot serve them.
    """

    # Gymnasium declares metadata as an instance attribute of this type; a class value
    # like its own.
    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        artifact: Any = None,
        config: SimEnvConfig | None = None,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        if render_mode is not None:
            raise InputError(
                f"option render_mode: rehearsal/Sim-v0 renders nothing, got {render_mode!r}"
            )
        self.config = config_from_options(config, **options)
        self.tables, self.artifact = load_tables(artifact)
        self.dynamics = SimDynamics(self.tables, self.config)
        self.observation_space = self.tables.observation_space
        self.action_space = self.tables.action_space
        self.render_mode = None
        self.halt_count = 0
        self._cell = np.zeros(1, dtype=np.int64)
        self._obs = np.zeros((1, self.tables.obs_dim))
        self._steps = np.zeros(1, dtype=np.int64)
        self._needs_reset = True

    @property
    def artifact_id(self) -> str:
        """The id of the artifact this env simulates."""
        return self.tables.artifact_id

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at a real observation drawn from the start distribution.

        Returns:
            The observation (the observation space's shape and dtype) and
            ``{"cell", "row"}`` (row -1 for a start from ``start_states``).
        """
        super().reset(seed=seed)
        rows, obs, cells = self.dynamics.start(self.np_random.random(1))
        self._cell, self._obs = cells, obs
        self._steps = np.zeros(1, dtype=np.int64)
        self._needs_reset = False
        return self._observation(obs[0]), {"cell": int(cells[0]), "row": int(rows[0])}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Take the stored transition nearest to ``action`` in the current cell.

        Returns:
            ``(obs, reward, terminated, truncated, info)``; ``info`` carries ``cell`` (the
            cell the step was taken in), ``next_cell``, ``row``, ``episode_id`` and
            ``step`` (the stored transition's provenance), ``action_distance`` (scaled
            L2), ``stitch_distance`` (scaled L2 from the current observation to the stored
            transition's), ``uncertainty``, ``penalty``, ``dead_end``, ``halted``, ``halt_count``,
            ``action_fallback`` (a Discrete action the cell never saw: the nearest stored
            action value was used) and ``end_reason`` ("" while the episode goes on).

        Raises:
            gymnasium.error.ResetNeeded: stepping an episode that has ended.
            InputError: an action of the wrong shape, non-finite, or not in a Discrete space.
        """
        if self._needs_reset:
            raise gym_error.ResetNeeded(
                "rehearsal/Sim-v0: the episode has ended; call reset() before step()"
            )
        actions = check_actions(self.tables, action, batch=1)
        uniforms = self.np_random.random(1) if self.dynamics.random_steps else np.zeros(1)
        b = self.dynamics.step(self._cell, self._obs, self._steps, actions, uniforms)
        self._cell, self._obs, self._steps = b.next_cells, b.next_obs, b.steps
        terminated, truncated = bool(b.terminated[0]), bool(b.truncated[0])
        self._needs_reset = terminated or truncated
        info = step_info(self.tables, b, 0)
        if info["halted"]:
            self.halt_count += 1
        info["halt_count"] = self.halt_count
        return self._observation(b.next_obs[0]), float(b.reward[0]), terminated, truncated, info

    def _observation(self, obs: np.ndarray) -> np.ndarray:
        space = self.observation_space
        return np.asarray(obs, dtype=space.dtype).reshape(space.shape)


def step_info(tables: SimTables, b: StepBatch, i: int) -> dict[str, Any]:
    """The info dict of element ``i`` of a step batch (see :meth:`RehearsalEnv.step`)."""
    row = int(b.rows[i])
    reason = END_REASONS[int(b.end_reason[i])]
    return {
        "cell": int(tables.cell[row]),
        "next_cell": int(b.next_cells[i]),
        "row": row,
        "episode_id": int(tables.episode_id[row]),
        "step": int(tables.step[row]),
        "action_distance": float(b.action_distance[i]),
        "stitch_distance": float(b.stitch_distance[i]),
        "uncertainty": float(b.uncertainty[i]),
        "penalty": float(b.penalty[i]),
        "dead_end": reason == "dead_end",
        "halted": reason == "halted",
        "action_fallback": bool(b.fallback[i]),
        "end_reason": reason,
    }


def check_actions(tables: SimTables, action: Any, batch: int) -> np.ndarray:
    """Validate a batch of actions for the lookup.

    Args:
        tables: the artifact's tables (for the action space).
        action: one action (``batch=1``) or ``(batch, *action_shape)`` actions.
        batch: the number of episodes.

    Returns:
        (batch, act_dim) float64 for Box, (batch,) int64 for Discrete.

    Raises:
        InputError: wrong shape, NaN/inf, or a Discrete action outside the space.
    """
    space = tables.action_space
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"action: expected numbers for {space}, got {action!r}") from None
    if isinstance(space, spaces.Discrete):
        if arr.size != batch:
            raise InputError(f"action: expected {batch} Discrete action(s), got shape {arr.shape}")
        arr = arr.reshape(batch)
        lo, hi = int(space.start), int(space.start) + int(space.n)
        if (
            not np.all(np.isfinite(arr))
            or np.any(arr != np.round(arr))
            or np.any((arr < lo) | (arr >= hi))
        ):
            raise InputError(
                f"action: expected integers in [{lo}, {hi}) for {space}, got {arr.tolist()}"
            )
        return arr.astype(np.int64)
    if arr.size != batch * tables.act_dim:
        shape = space.shape or ()
        expected = shape if batch == 1 else (batch, *shape)
        raise InputError(f"action: expected shape {expected} for {space}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError("action: expected finite values, got NaN or inf")
    return arr.reshape(batch, tables.act_dim)
