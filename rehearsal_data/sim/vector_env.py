"""A truly batched ``rehearsal/Sim-v0``: one lookup for all sub-envs per step.

:class:`RehearsalVectorEnv` keeps the state of ``num_envs`` simulated episodes as arrays
and answers a batch of actions with one call to the batched transition rule (one FAISS
query for the paper's lookup), instead of looping over single envs. Sub-env ``i`` owns
its own random generator, seeded ``seed + i`` as Gymnasium's ``SyncVectorEnv`` seeds
its envs, and draws from it exactly as a single :class:`~rehearsal_data.sim.env.RehearsalEnv`
does, so the vector env matches single envs step for step.

Autoreset follows Gymnasium 1.x (``metadata["autoreset_mode"]``): ``NEXT_STEP`` by
default (the step after an episode ends resets that sub-env, ignoring its action, with
reward 0), ``SAME_STEP`` (the ending step already returns the new episode's first
observation; the last one is in ``info["final_obs"]``, its info in ``info["final_info"]``),
or ``DISABLED`` (reset ended sub-envs with ``reset(options={"reset_mask": mask})``).

Example::

    venv = gym.make_vec("rehearsal/Sim-v0", num_envs=64,
                        vectorization_mode="vector_entry_point", artifact="runs/sim")
    obs, info = venv.reset(seed=0)
    obs, rewards, terminations, truncations, info = venv.step(venv.action_space.sample())
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import error as gym_error
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from rehearsal_data.data.spaces import box_shape
from rehearsal_data.errors import InputError
from rehearsal_data.sim.dynamics import END_REASONS, SimDynamics, StepBatch
from rehearsal_data.sim.env import check_actions
from rehearsal_data.sim.options import SimEnvConfig, config_from_options
from rehearsal_data.sim.tables import load_tables

__all__ = ["RehearsalVectorEnv"]

_REASONS = np.array(END_REASONS, dtype=object)


class RehearsalVectorEnv(VectorEnv):
    """``num_envs`` simulated episodes over one artifact, stepped as one batch.

    Args:
        num_envs: the number of sub-envs.
        artifact: a loaded artifact, its path, or :class:`~rehearsal_data.sim.tables.SimTables`.
        config: a :class:`~rehearsal_data.sim.options.SimEnvConfig`.
        autoreset_mode: ``AutoresetMode`` or its value (default ``NEXT_STEP``).
        max_episode_steps: an extra episode limit on top of the config's ``time_limit``
            (what ``gym.make``'s ``TimeLimit`` adds to a single env), or None.
        render_mode: must be None.
        **options: :class:`SimEnvConfig` fields, overriding ``config``'s.

    Infos hold one array per key with a boolean ``_key`` mask, as Gymnasium batches them;
    the keys are the single env's.
    """

    def __init__(
        self,
        num_envs: int,
        artifact: Any = None,
        config: SimEnvConfig | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise InputError(f"option num_envs: expected an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise InputError(
                f"option render_mode: rehearsal/Sim-v0 renders nothing, got {render_mode!r}"
            )
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            valid = [m.value for m in AutoresetMode]
            raise InputError(
                f"option autoreset_mode: expected one of {valid}, got {autoreset_mode!r}"
            ) from None
        self.config = config_from_options(config, **options)
        self.tables, self.artifact = load_tables(artifact)
        self.dynamics = SimDynamics(self.tables, self.config)
        if max_episode_steps is not None:
            if int(max_episode_steps) < 1:
                raise InputError(
                    f"option max_episode_steps: expected an integer >= 1, got {max_episode_steps!r}"
                )
            limit = self.dynamics.time_limit
            self.dynamics.time_limit = (
                int(max_episode_steps) if limit is None else min(limit, int(max_episode_steps))
            )
        self.num_envs = int(num_envs)
        self.metadata = {"render_modes": [], "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.single_observation_space = self.tables.observation_space
        self.single_action_space = self.tables.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._cells = np.zeros(n, dtype=np.int64)
        self._obs = np.zeros((n, self.tables.obs_dim))
        self._steps = np.zeros(n, dtype=np.int64)
        self._ended = np.ones(n, dtype=bool)
        self._started = False
        self.halt_count = 0

    @property
    def artifact_id(self) -> str:
        """The id of the artifact this env simulates."""
        return self.tables.artifact_id

    # ------------------------------------------------------------------ randomness
    def _rng(self, i: int) -> np.random.Generator:
        rng = self._rngs[i]
        if rng is None:
            rng, _ = seeding.np_random()
            self._rngs[i] = rng
        return rng

    def _uniforms(self, idx: np.ndarray) -> np.ndarray:
        # One draw per sub-env from its own generator: the same draws a single env makes.
        return np.array([self._rng(int(i)).random() for i in idx], dtype=np.float64)

    # ------------------------------------------------------------------ reset
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all sub-envs, or those in ``options["reset_mask"]``.

        Args:
            seed: None (keep each sub-env's generator), an int (sub-env ``i`` gets
                ``seed + i``) or one seed per sub-env.
            options: ``{"reset_mask": (num_envs,) bool}`` to reset only some sub-envs.

        Returns:
            The batch of observations and the infos ``{"cell", "row"}``.
        """
        n = self.num_envs
        seeds: list[int | None]
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise InputError(
                    f"reset seed: expected {n} seeds (one per sub-env), got {len(seeds)}"
                )
        mask = np.ones(n, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (n,) or mask.dtype != np.bool_:
                raise InputError(
                    f"reset options reset_mask: expected a ({n},) bool array, got {mask.shape} {mask.dtype}"
                )
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        if seed is not None:
            super().reset(seed=seeds[0])
        idx = np.flatnonzero(mask)
        rows = self._start(idx)
        self._started = True
        info = {
            "cell": self._cells.copy(),
            "_cell": mask.copy(),
            "row": np.full(n, -1, np.int64),
            "_row": mask.copy(),
        }
        info["row"][idx] = rows
        return self._observations(), info

    def _start(self, idx: np.ndarray) -> np.ndarray:
        rows, obs, cells = self.dynamics.start(self._uniforms(idx))
        self._cells[idx], self._obs[idx], self._steps[idx] = cells, obs, 0
        self._ended[idx] = False
        return rows

    # ------------------------------------------------------------------ step
    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with one batched lookup (see the module docstring for autoreset)."""
        if not self._started:
            raise gym_error.ResetNeeded("rehearsal/Sim-v0 vector env: call reset() before step()")
        n = self.num_envs
        acts = check_actions(self.tables, actions, batch=n)
        rewards = np.zeros(n, dtype=np.float64)
        terminations = np.zeros(n, dtype=bool)
        truncations = np.zeros(n, dtype=bool)
        info: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = np.flatnonzero(self._ended)
            stepping = np.flatnonzero(~self._ended)
        else:
            if self._ended.any():
                raise gym_error.ResetNeeded(
                    f"sub-envs {np.flatnonzero(self._ended).tolist()} have ended; reset them with options={{'reset_mask': mask}}"
                )
            resetting = np.zeros(0, dtype=np.int64)
            stepping = np.arange(n)
        if stepping.size:
            uniforms = (
                self._uniforms(stepping) if self.dynamics.random_steps else np.zeros(stepping.size)
            )
            b = self.dynamics.step(
                self._cells[stepping],
                self._obs[stepping],
                self._steps[stepping],
                acts[stepping],
                uniforms,
            )
            self._cells[stepping], self._obs[stepping], self._steps[stepping] = (
                b.next_cells,
                b.next_obs,
                b.steps,
            )
            rewards[stepping], terminations[stepping], truncations[stepping] = (
                b.reward,
                b.terminated,
                b.truncated,
            )
            self.halt_count += int((b.end_reason == END_REASONS.index("halted")).sum())
            _scatter(info, self._step_info(b), stepping, n)
            self._ended[stepping] = b.terminated | b.truncated
        if resetting.size:
            rows = self._start(resetting)
            _scatter(info, {"cell": self._cells[resetting].copy(), "row": rows}, resetting, n)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and self._ended.any():
            done = np.flatnonzero(self._ended)
            final_obs = np.full(n, None, dtype=object)
            obs_now = self._observations()
            for i in done:
                final_obs[i] = obs_now[i]
            final_info = {k: v.copy() for k, v in info.items()}
            for key in [k for k in final_info if not k.startswith("_")]:
                final_info[f"_{key}"] = final_info[f"_{key}"] & self._ended
            rows = self._start(done)
            for key in [k for k in info if not k.startswith("_")]:
                info[f"_{key}"][done] = False
            _scatter(info, {"cell": self._cells[done].copy(), "row": rows}, done, n)
            info["final_obs"], info["_final_obs"] = final_obs, self._ended_mask(done)
            info["final_info"], info["_final_info"] = final_info, self._ended_mask(done)
        return self._observations(), rewards, terminations, truncations, info

    def _ended_mask(self, done: np.ndarray) -> np.ndarray:
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[done] = True
        return mask

    def _step_info(self, b: StepBatch) -> dict[str, np.ndarray]:
        t = self.tables
        reasons = _REASONS[b.end_reason.astype(np.int64)]
        return {
            "cell": t.cell[b.rows],
            "next_cell": b.next_cells,
            "row": b.rows,
            "episode_id": t.episode_id[b.rows],
            "step": t.step[b.rows],
            "action_distance": b.action_distance,
            "stitch_distance": b.stitch_distance,
            "uncertainty": b.uncertainty,
            "penalty": b.penalty,
            "dead_end": reasons == "dead_end",
            "halted": reasons == "halted",
            "action_fallback": b.fallback,
            "end_reason": reasons,
        }

    def _observations(self) -> np.ndarray:
        space = self.single_observation_space
        return self._obs.astype(space.dtype).reshape(self.num_envs, *box_shape(space))


def _scatter(info: dict[str, Any], values: dict[str, np.ndarray], idx: np.ndarray, n: int) -> None:
    """Write per-sub-env ``values`` at ``idx`` into Gymnasium-style batched infos."""
    for key, val in values.items():
        val = np.asarray(val)
        if key not in info:
            info[key] = (
                np.full(n, "", dtype=object)
                if val.dtype == object
                else np.zeros(n, dtype=val.dtype)
            )
            info[f"_{key}"] = np.zeros(n, dtype=bool)
        info[key][idx] = val
        info[f"_{key}"][idx] = True
