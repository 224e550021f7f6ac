"""The batched simulator as a stable-baselines3 ``VecEnv``, without a loop of single envs.

SB3 speaks its own vector API (``step_async``/``step_wait``, done = terminated or
truncated, same-step reset with the last observation in ``info["terminal_observation"]``
and ``info["TimeLimit.truncated"]`` so that PPO/A2C bootstrap from the critic at
truncations). :class:`SB3VecEnv` adapts a :class:`~rehearsal_data.sim.vector_env.RehearsalVectorEnv`
run in ``SAME_STEP`` autoreset mode to it, so SB3 gets the simulator's batched lookup.

Example::

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor
    venv = VecMonitor(SB3VecEnv.from_artifact("runs/sim", num_envs=16, horizon=50))
    PPO("MlpPolicy", venv).learn(10_000)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from rehearsal_data.errors import InputError
from rehearsal_data.sim.vector_env import RehearsalVectorEnv

__all__ = ["SB3_INFO_KEYS", "SB3VecEnv"]

#: The step-info keys the adapter copies into SB3's per-env info dicts by default. SB3
#: wants one Python dict per sub-env per step; each key costs a dict insertion per
#: sub-env, so only what a trainer reads is copied (pass ``info_keys=None`` for all).
SB3_INFO_KEYS = ("cell", "row", "action_distance", "uncertainty", "penalty", "end_reason")


class SB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over a ``SAME_STEP`` :class:`RehearsalVectorEnv`.

    Args:
        venv: the batched simulator; must use ``AutoresetMode.SAME_STEP``.
        info_keys: the step-info keys copied into each sub-env's info dict (None: all),
            besides SB3's own ``terminal_observation`` and ``TimeLimit.truncated``.

    ``get_attr``/``env_method`` address the one batched env (the same answer for every
    index); it is wrapped by nothing, so ``env_is_wrapped`` is False everywhere.
    """

    def __init__(
        self, venv: RehearsalVectorEnv, info_keys: Sequence[str] | None = SB3_INFO_KEYS
    ) -> None:
        if not isinstance(venv, RehearsalVectorEnv):
            raise InputError(f"SB3VecEnv: expected a RehearsalVectorEnv, got {type(venv).__name__}")
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise InputError(
                f"SB3VecEnv: expected a vector env with autoreset_mode SAME_STEP (SB3 resets in the "
                f"same step), got {venv.autoreset_mode.value}"
            )
        self.venv = venv
        self.info_keys = None if info_keys is None else tuple(info_keys)
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.metadata = {"render_modes": []}
        self._actions: np.ndarray | None = None

    @classmethod
    def from_artifact(
        cls,
        artifact: Any,
        num_envs: int,
        info_keys: Sequence[str] | None = SB3_INFO_KEYS,
        **options: Any,
    ) -> SB3VecEnv:
        """Make the batched simulator for ``artifact`` with ``options`` and adapt it."""
        venv = RehearsalVectorEnv(
            num_envs, artifact=artifact, autoreset_mode=AutoresetMode.SAME_STEP, **options
        )
        return cls(venv, info_keys=info_keys)

    def reset(self) -> VecEnvObs:
        """Reset every sub-env (with the seeds given to :meth:`seed`, used once)."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, info = self.venv.reset(seed=seeds)
        self.reset_infos = _split_infos(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """One batched step in SB3's convention."""
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        # In SAME_STEP mode every sub-env steps every time, and ``final_info`` (present
        # when some episode ended) holds every sub-env's step info before the resets
        # overwrote cell and row; so one source serves all, masks aside.
        infos = _rows(info.get("final_info", info), self.num_envs, self.info_keys)
        for i, flag in enumerate((truncated & ~terminated).tolist()):
            infos[i]["TimeLimit.truncated"] = flag
        if dones.any():
            final_obs = info["final_obs"]
            reset = _rows({"cell": info["cell"], "row": info["row"]}, self.num_envs)
            for done in np.flatnonzero(dones):
                infos[done]["terminal_observation"] = final_obs[done]
                self.reset_infos[done] = reset[done]
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        """Close the batched env."""
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute, once per index."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the batched env (shared by every index)."""
        setattr(self.venv, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the batched env once and hand its result to every index."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No sub-env is wrapped: there are no sub-env objects."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """The simulator renders nothing."""
        return [None for _ in range(self.num_envs)]


def _rows(
    info: dict[str, Any], n: int, only: tuple[str, ...] | None = None
) -> list[dict[str, Any]]:
    """Batched infos (every sub-env present) → one dict per sub-env, masks dropped."""
    keys = [k for k in info if not k.startswith("_") and k not in ("final_obs", "final_info")]
    if only is not None:
        keys = [k for k in keys if k in only]
    if not keys:
        return [{} for _ in range(n)]
    # tolist() once per key turns numpy scalars into Python ones in C, not per item.
    cols = [info[k].tolist() if isinstance(info[k], np.ndarray) else list(info[k]) for k in keys]
    return [dict(zip(keys, row, strict=True)) for row in zip(*cols, strict=True)]


def _split_infos(info: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Batched infos with ``_key`` masks → one dict per sub-env with only its keys."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, values in info.items():
        if key.startswith("_") or key in ("final_obs", "final_info"):
            continue
        vals = values.tolist() if isinstance(values, np.ndarray) else list(values)
        mask = info.get(f"_{key}")
        keep = [True] * n if mask is None else mask.tolist()
        for i in range(n):
            if keep[i]:
                out[i][key] = vals[i]
    return out
