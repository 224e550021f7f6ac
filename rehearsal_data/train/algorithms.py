"""Build, save and load the stable-baselines3 model a run trains.

The algorithms are SB3's, unchanged. The one thing this module adds is that the
learning-rate and clip-range schedules read the run's :class:`~.callbacks.RealProgress`
instead of SB3's ``progress_remaining``: SB3 recomputes that from each ``learn`` call's
own total, and a run calls ``learn`` once per phase. A hyperparameter given as
``"lin_3e-4"`` (rl-zoo3's notation) decays linearly to 0 over the real budget; a number
stays constant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import A2C, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import load_from_zip_file, recursive_getattr
from stable_baselines3.common.utils import FloatSchedule
from stable_baselines3.common.vec_env import VecEnv

from rehearsal_data.errors import InputError
from rehearsal_data.train.callbacks import RealProgress

__all__ = [
    "ALGO_CLASSES",
    "BudgetSchedule",
    "build_model",
    "load_model",
    "refill_replay_buffer",
    "resolve_policy_kwargs",
    "restore_saved_variables",
]

ALGO_CLASSES: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3}
#: TD3's exploration noise (std of a Gaussian in [-1, 1] action units) unless
#: ``--hp action_noise=S`` says otherwise: SB3's TD3 has none by default, rl-zoo3 uses 0.1.
TD3_ACTION_NOISE = 0.1
_ACTIVATIONS = {
    "relu": torch.nn.ReLU,
    "tanh": torch.nn.Tanh,
    "elu": torch.nn.ELU,
    "leaky_relu": torch.nn.LeakyReLU,
}
#: Hyperparameters that SB3 turns into schedules of progress.
_SCHEDULED = ("learning_rate", "clip_range", "clip_range_vf")


class BudgetSchedule:
    """A value as a function of the real budget spent; ignores SB3's per-call progress.

    Args:
        start: the value at the start of the run.
        linear: decay linearly to 0 at the end of the real budget.
        progress: the run's real-budget counter.
    """

    def __init__(self, start: float, linear: bool, progress: RealProgress) -> None:
        self.start = start
        self.linear = linear
        self.progress = progress

    def __call__(self, _progress_remaining: float) -> float:
        return self.start * self.progress.remaining if self.linear else self.start

    def __repr__(self) -> str:
        return f"BudgetSchedule({'lin_' if self.linear else ''}{self.start})"


def _schedule(name: str, value: Any, progress: RealProgress) -> BudgetSchedule:
    if isinstance(value, str) and value.startswith("lin_"):
        try:
            return BudgetSchedule(float(value[4:]), True, progress)
        except ValueError:
            pass
    elif isinstance(value, int | float) and not isinstance(value, bool):
        return BudgetSchedule(float(value), False, progress)
    raise InputError(f"--hp {name}: expected a number or 'lin_<number>', got {value!r}")


def resolve_policy_kwargs(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Turn JSON policy kwargs into SB3's (``activation_fn`` by name → the torch class).

    Raises:
        InputError: an unknown activation name.
    """
    out = dict(policy_kwargs)
    if isinstance(out.get("activation_fn"), str):
        name = out["activation_fn"].lower()
        if name not in _ACTIVATIONS:
            raise InputError(
                f"policy_kwargs activation_fn: expected one of {sorted(_ACTIVATIONS)}, got {name!r}"
            )
        out["activation_fn"] = _ACTIVATIONS[name]
    return out


def _schedules(algo: str, hyperparams: dict[str, Any], progress: RealProgress) -> dict[str, Any]:
    cls = ALGO_CLASSES[algo]
    out: dict[str, Any] = {}
    for name in _SCHEDULED:
        if name in hyperparams and hyperparams[name] is not None:
            out[name] = _schedule(name, hyperparams[name], progress)
        elif name == "learning_rate" or (name == "clip_range" and algo == "ppo"):
            out[name] = BudgetSchedule(_default(cls, name), False, progress)
    return out


def _default(cls: type[BaseAlgorithm], name: str) -> float:
    import inspect

    return float(inspect.signature(cls.__init__).parameters[name].default)


def build_model(
    algo: str,
    env: VecEnv,
    hyperparams: dict[str, Any],
    policy_kwargs: dict[str, Any],
    progress: RealProgress,
    seed: int,
    device: str = "cpu",
    replay: tuple[float, int] | None = None,
) -> BaseAlgorithm:
    """A fresh SB3 model on ``env`` whose schedules follow the real budget.

    Args:
        replay: for off-policy rehearsal, ``(sim_ratio, sim_size)`` of a
            :class:`~.replay.MixedReplayBuffer` (None: SB3's own buffer).

    Raises:
        InputError: an unknown algorithm or a hyperparameter SB3 refuses.
    """
    if algo not in ALGO_CLASSES:
        raise InputError(f"--algo: expected one of {sorted(ALGO_CLASSES)}, got {algo!r}")
    cls = ALGO_CLASSES[algo]
    if algo in ("sac", "td3") and not isinstance(env.action_space, spaces.Box):
        raise InputError(
            f"--algo {algo}: SB3's {algo.upper()} takes Box actions only, and this env's are "
            f"{env.action_space}: use --algo ppo or a2c"
        )
    kwargs = {k: v for k, v in hyperparams.items() if k not in _SCHEDULED}
    kwargs.update(_schedules(algo, hyperparams, progress))
    noise = kwargs.pop("action_noise", TD3_ACTION_NOISE if algo == "td3" else None)
    if noise is not None:
        kwargs["action_noise"] = _action_noise(noise, env)
    if replay is not None:
        from rehearsal_data.train.replay import MixedReplayBuffer

        kwargs["replay_buffer_class"] = MixedReplayBuffer
        kwargs["replay_buffer_kwargs"] = {"sim_ratio": replay[0], "sim_size": replay[1]}
    try:
        return cls(
            "MlpPolicy",
            env,
            policy_kwargs=resolve_policy_kwargs(policy_kwargs) or None,
            seed=seed,
            device=device,
            verbose=0,
            **kwargs,
        )
    except TypeError as exc:
        raise InputError(f"--hp: {algo.upper()} refused the hyperparameters: {exc}") from None
    except (ValueError, AssertionError) as exc:
        raise InputError(
            f"--hp / --n-envs: {algo.upper()} refused the configuration: {exc}"
        ) from None


def _action_noise(value: Any, env: VecEnv) -> Any:
    """``--hp action_noise=S`` → a Gaussian ``NormalActionNoise`` of std S ([-1, 1] units)."""
    from stable_baselines3.common.noise import ActionNoise, NormalActionNoise

    if isinstance(value, ActionNoise):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
        raise InputError(f"--hp action_noise: expected a std >= 0, got {value!r}")
    # SB3 adds it to the action in the policy's [-1, 1] units, then clips.
    dim = int(np.prod(env.action_space.shape or ()))
    return NormalActionNoise(np.zeros(dim), np.full(dim, float(value)))


def load_model(
    algo: str, path: Path, hyperparams: dict[str, Any], progress: RealProgress, device: str = "cpu"
) -> BaseAlgorithm:
    """Load a checkpointed model and rebind its schedules to ``progress``."""
    cls = ALGO_CLASSES[algo]
    model = cls.load(path, device=device)
    # The saved schedules were bound to the killed process's counter; rebind them.
    for name, sched in _schedules(algo, hyperparams, progress).items():
        if name == "learning_rate":
            model.learning_rate = sched
            model.lr_schedule = FloatSchedule(sched)
        else:
            setattr(model, name, FloatSchedule(sched))
    return model


def restore_saved_variables(model: BaseAlgorithm, path: Path) -> None:
    """Load the tensors a model zip keeps beside its modules' state (SAC's entropy
    coefficient ``log_ent_coef``) into ``model``, as ``cls.load`` does.

    :meth:`~stable_baselines3.common.base_class.BaseAlgorithm.set_parameters` restores the
    modules and optimizers only; with this, a model set from a zip is the saved one.
    """
    _, _, variables = load_from_zip_file(path, device=model.device, load_data=False)
    for name, tensor in (variables or {}).items():
        recursive_getattr(model, name).data.copy_(tensor.data)


def refill_replay_buffer(model: BaseAlgorithm, data: dict[str, Any]) -> int:
    """Put a run's recorded real transitions back into an off-policy model's replay buffer.

    A checkpoint does not hold SAC's replay buffer (SB3 would pickle it); the transitions
    are in the dataset anyway, so a resumed run rebuilds it from there. Like SB3 with a
    VecNormalize env, the buffer holds raw observations and rewards; actions are stored
    in the policy's [-1, 1] units; only ``terminated`` ends a bootstrap.

    Args:
        model: an off-policy model (with ``replay_buffer``).
        data: ``obs``, ``next_obs``, ``action``, ``reward``, ``terminated`` arrays in
            recording order (the last ``buffer_size`` rows are kept).

    Returns:
        The number of transitions added.
    """
    buffer = getattr(model, "replay_buffer", None)
    if buffer is None or len(data["reward"]) == 0:
        return 0
    start = max(0, len(data["reward"]) - buffer.buffer_size)
    actions = model.policy.scale_action(np.asarray(data["action"][start:], dtype=np.float32))
    for i in range(start, len(data["reward"])):
        buffer.add(
            data["obs"][i][None], data["next_obs"][i][None], actions[i - start][None],
            np.asarray([data["reward"][i]]), np.asarray([bool(data["terminated"][i])]), [{}],
        )  # fmt: skip
    return len(data["reward"]) - start
