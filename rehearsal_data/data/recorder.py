"""Record every transition of a real env into a dataset, durably, an episode at a time.

:class:`Recorder` is a plain ``gymnasium.Wrapper``: wrap the real env, use it as usual.
When an episode ends (terminated or truncated), its transitions are handed to an
:class:`~rehearsal_data.data.journal.EpisodeWriter` before ``step`` returns, so they are
durable before anyone can ``reset``. An episode abandoned by a ``reset`` in the middle
(a trainer switching to the simulator, a collection budget running out), or still in
progress when the writer closes, is recorded up to where it stopped, its last transition marked ``truncated``: the real data is kept, and
the cut is honest.

Box actions are clipped to the action space before they reach the env, and the clipped
action is what is recorded, so the stored action is exactly the one the env applied.
(Stable-Baselines3 clips the same way before stepping.)
"""

from __future__ import annotations

import json
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rehearsal_data.data.journal import EpisodeWriter

__all__ = ["Recorder"]

#: The ufunc behind ``np.clip`` (one C call, ~0.3 us; ``np.clip`` ~1.5 us, the two
#: ufuncs ``np.minimum(np.maximum(...))`` ~0.9 us), where this numpy has it.
_umath_clip = getattr(getattr(np, "_core", None), "umath", None)
_umath_clip = getattr(_umath_clip, "clip", None)


def _clip(a: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(a, low), high)


if isinstance(_umath_clip, np.ufunc):
    _clip = _umath_clip


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float | int | str | bool) or value is None:
        return value
    return repr(value)


class Recorder(gym.Wrapper[Any, Any, Any, Any]):
    """Hands every finished real episode to a writer.

    Args:
        env: the real env (Box observations; Box or Discrete actions).
        writer: where episodes go; its dataset's spaces must match the env's.
        keep_info: also store each step's ``info`` dict (as JSON).

    Attributes:
        recorded_steps: transitions this wrapper has made durable.
        recorded_episodes: episodes (or pieces of episodes) made durable.
    """

    def __init__(
        self, env: gym.Env[Any, Any], writer: EpisodeWriter, *, keep_info: bool = False
    ) -> None:
        super().__init__(env)
        writer.store.check_spaces(
            env.observation_space, env.action_space, what=str(env.spec.id if env.spec else env)
        )
        self.writer = writer
        writer.on_close(self.flush_partial)
        self.keep_info = keep_info
        self.recorded_steps = 0
        self.recorded_episodes = 0
        space = env.action_space
        # Cached: reading the space's attributes every step shows in the recording overhead.
        self._box = (space.low, space.high, space.dtype) if isinstance(space, spaces.Box) else None
        self._obs_shape = env.observation_space.shape
        # What step() records for an action: the Box's shape, or one number for Discrete.
        self._action_shape = space.shape if self._box is not None else ()
        self._obs: np.ndarray | None = None
        self._t = 0  # steps since the env's last reset
        self._clear()

    def _clear(self) -> None:
        # Per step: the action, the next observation, and (step, terminated, truncated,
        # reward) — the head of the journal's packed row. The first observation of the
        # piece is ``_first``; each later one is the previous step's next_obs.
        self._first: np.ndarray | None = None
        self._actions: list[np.ndarray] = []
        self._next: list[np.ndarray] = []
        self._head: list[tuple[int, bool, bool, float]] = []
        self._info: list[str] = []
        self._odd = False  # an array of another shape than the space's in this piece

    @property
    def observation(self) -> np.ndarray | None:
        """The env's current observation (None before a reset and after an episode's end)."""
        return self._obs

    @property
    def steps_in_progress(self) -> int:
        """Transitions of the current episode, not yet durable."""
        return len(self._head)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        self.flush_partial()
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = np.asarray(obs, dtype=np.float64)
        if self._obs.shape != self._obs_shape:
            self._odd = True
        self._t = 0
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._box is not None:
            # The cached bounds: each ``self.action_space`` read walks the whole wrapper
            # chain, and np.clip's Python dispatch costs more than the clip ufunc itself.
            low, high, dtype = self._box
            # A new array (never the caller's), so it is kept as is until the episode is written.
            action = _clip(np.asarray(action, dtype=dtype), low, high)
            kept = action
        else:
            kept = np.array(action, dtype=np.float64)  # a copy, never the caller's array
        obs, reward, terminated, truncated, info = self.env.step(action)
        # Packed into the journal's row layout per episode in _write(): per step, every
        # numpy call counts.
        next_obs = np.asarray(obs, dtype=np.float64)
        if next_obs.shape != self._obs_shape or kept.shape != self._action_shape:
            self._odd = True  # written through the column checks, which name the problem
        if self._first is None:
            self._first = self._obs
        self._actions.append(kept)
        self._next.append(next_obs)
        terminated, truncated = bool(terminated), bool(truncated)
        self._head.append((self._t, terminated, truncated, float(reward)))
        if self.keep_info:
            self._info.append(json.dumps(_jsonable(info)))
        self._obs = next_obs
        self._t += 1
        if terminated or truncated:
            self._write()
            self._obs = None
        return obs, reward, terminated, truncated, info

    def flush_partial(self) -> int:
        """Record the episode in progress, cut here (its last step marked truncated).

        Returns:
            The number of transitions written (0 if none were pending).
        """
        if not self._head:
            return 0
        t, terminated, _, reward = self._head[-1]
        self._head[-1] = (t, terminated, True, reward)
        return self._write()

    def _write(self) -> int:
        n = len(self._head)
        layout = self.writer.layout
        packed = not self._odd
        if packed:
            d, a = layout.obs_width, layout.action_width
            rows = np.empty((n, layout.width))
            # Steps count from the env's reset, so a piece cut by flush_partial() and the
            # piece after it keep their true place in the episode.
            rows[:, :4] = self._head
            # concatenate, not stack (which indexes each array in Python): every array
            # was checked in step() to have the space's shape.
            observations = np.concatenate([self._first, *self._next], axis=None)
            observations = observations.reshape(n + 1, d)
            rows[:, layout.obs] = observations[:-1]
            rows[:, layout.action] = np.concatenate(self._actions, axis=None).reshape(n, a)
            rows[:, layout.next_obs] = observations[1:]
        try:
            if packed:
                self.writer.add_packed(rows, self._info if self.keep_info else None)
            else:
                self.writer.add_episode(self._columns())
        finally:
            # A refused episode (the env returned NaN, say) is not offered again.
            self._clear()
        self.recorded_steps += n
        self.recorded_episodes += 1
        return n

    def _columns(self) -> dict[str, Any]:
        """The piece in progress as plain columns (for the writer's column-by-column checks)."""
        head = list(zip(*self._head, strict=True))
        columns: dict[str, Any] = {
            "step": np.asarray(head[0], dtype=np.int64),
            "obs": [self._first, *self._next[:-1]],
            "action": self._actions,
            "reward": np.asarray(head[3]),
            "next_obs": self._next,
            "terminated": np.asarray(head[1]),
            "truncated": np.asarray(head[2]),
        }
        if self.keep_info:
            columns["info"] = self._info
        return columns

    def close(self) -> None:
        self.flush_partial()
        super().close()
