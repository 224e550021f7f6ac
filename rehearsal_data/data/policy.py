"""A saved policy, loaded to act on a real env: a random policy, an SB3 model zip, a
``rehearsal train`` checkpoint or run folder, with the observation normalizer it trained with.

``rehearsal ingest gym:ENV --policy`` records what such a policy does, and
``rehearsal eval-sim --policy`` compares it in the simulator and the real env. Loading
it is one concept, so it is one module: the model (its SB3 class read from the zip, its
spaces checked against the env's), the checkpoint a run folder points at, and the
statistics the policy's observations were normalized with.

A policy trained on normalized observations must see them normalized here too. Its
statistics come from a ``normalizer.json`` beside the model (what ``rehearsal train``
writes into each checkpoint) or from an SB3 ``VecNormalize`` pickle (``vecnormalize``,
e.g. rl-zoo3's ``vecnormalize.pkl``). Either way the observations pass through SB3's
``VecNormalize.normalize_obs`` (the very function the training envs applied) on their
way to ``model.predict`` only; what the env returned is what gets recorded.

The run folder's layout (the pointer file, the checkpoints folder, the model and
normalizer names) is defined here, in the data wing, and ``rehearsal_data.train.run``
writes run folders with these names: the data wing never imports the trainer.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from rehearsal_data.data.spaces import check_same_spaces, describe_space
from rehearsal_data.errors import InputError

if TYPE_CHECKING:
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

__all__ = [
    "ALGOS",
    "CHECKPOINTS_DIR",
    "MODEL_FILE",
    "NORMALIZER_FILE",
    "RUN_POINTER_FILE",
    "Policy",
    "detect_algo",
    "find_run_folder",
    "is_run_folder",
    "last_checkpoint",
    "load_policy",
]

#: The stable-baselines3 classes a saved model may be.
ALGOS = ("ppo", "a2c", "sac", "td3", "dqn")

# The layout of a ``rehearsal train`` run folder, as far as finding its policy goes.
# ``rehearsal_data.train.run.RunFolder`` writes it with these names, so they live here once.
#: The run folder's pointer to its last complete checkpoint (``{"checkpoint": NAME}``).
RUN_POINTER_FILE = "state.json"
#: The run folder's checkpoints, one folder each (``phase-NNNN``).
CHECKPOINTS_DIR = "checkpoints"
#: A checkpoint's model, in SB3's format.
MODEL_FILE = "model.zip"
#: The normalizer a checkpoint keeps beside its model.
NORMALIZER_FILE = "normalizer.json"
#: The keys of that file needed to normalize observations (``SharedNormalizer.state_dict``).
_NORMALIZER_KEYS = ("obs_mean", "obs_var", "obs_count", "norm_obs", "clip_obs")

Policy = Callable[[np.ndarray], Any]


def detect_algo(path: Path) -> str:
    """Which SB3 class saved ``path``, read from the zip's JSON ``data`` (nothing is unpickled).

    SAC, TD3 and DQN have their own policy modules; PPO and A2C share one, and PPO's
    record has ``clip_range``.

    Raises:
        InputError: if the file is not an SB3 model zip.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, OSError):
        raise InputError(f"--policy {str(path)!r}: not a stable-baselines3 model zip") from None
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for algo in ("sac", "td3", "dqn"):
        if f".{algo}." in module:
            return algo
    if module.startswith("stable_baselines3.common"):
        return "ppo" if "clip_range" in data else "a2c"
    raise InputError(
        f"--policy {str(path)!r}: cannot tell the algorithm from policy class module {module!r}; "
        f"pass --algo ({'|'.join(ALGOS)})"
    )


def load_policy(
    policy: str,
    env: gym.Env[Any, Any],
    algo: str | None,
    deterministic: bool,
    seed: int | None,
    vecnormalize: str | None = None,
) -> tuple[Policy, dict[str, Any]]:
    """The action function for ``policy`` and its description for the version's source.

    A model with a ``normalizer.json`` beside it, or given ``vecnormalize``, acts on
    observations normalized with those statistics; the description's ``normalizer`` says
    which (``kind`` ``"rehearsal"`` or ``"vecnormalize"``, ``path``, ``norm_obs``), or is
    None.

    Args:
        policy: ``"random"``, the path of a saved SB3 model (.zip), a checkpoint folder
            holding ``model.zip``, or a ``rehearsal train`` run folder (its last complete
            checkpoint is used).
        env: the env the policy acts in (its spaces must match the model's).
        algo: the SB3 class, or None to detect it.
        deterministic: use the model's deterministic action.
        seed: seeds the action space (random) or torch (model).
        vecnormalize: the path of an SB3 ``VecNormalize`` pickle to normalize
            observations with (unpickled: only a file you trust).

    Raises:
        InputError: missing file, unknown algo, a model made for other spaces, or a
            normalizer that cannot be read, is made for other observations, or is given
            twice (a ``normalizer.json`` beside the model and ``vecnormalize``).
    """
    if policy == "random":
        for flag, given in (
            ("--algo", algo is not None),
            ("--deterministic", deterministic),
            ("--vecnormalize", vecnormalize is not None),
        ):
            if given:
                raise InputError(
                    f"{flag} applies only with --policy MODEL.zip, not the random policy"
                )
        space = env.action_space
        space.seed(seed)
        return (lambda obs: space.sample()), {"policy": "random"}
    path, run_info = _model_file(policy)
    beside = path.parent / NORMALIZER_FILE
    if vecnormalize is not None and beside.exists():
        raise InputError(
            f"--vecnormalize {vecnormalize!r}: the model {str(path)!r} has its own normalizer "
            f"{str(beside)!r}; give one normalizer, not both (drop --vecnormalize, or move "
            "the model away from that file)"
        )
    if algo is not None and algo.lower() not in ALGOS:
        raise InputError(f"--algo {algo!r}: expected one of {', '.join(ALGOS)}")
    name = algo.lower() if algo else detect_algo(path)
    import stable_baselines3 as sb3
    from stable_baselines3.common.utils import set_random_seed

    cls = getattr(sb3, name.upper())
    try:
        model = cls.load(path, device="cpu")
    except Exception as exc:  # SB3 raises many kinds on a foreign or broken zip
        raise InputError(
            f"--policy {policy!r}: cannot load as {name.upper()} ({type(exc).__name__}: {exc})"
        ) from None
    check_same_spaces(
        (env.observation_space, env.action_space),
        (model.observation_space, model.action_space),
        lambda what, mine, theirs: (
            f"--policy {policy!r}: the model's {what} space {theirs} does not match the env's {mine}"
        ),
    )
    if vecnormalize is not None:
        normalizer, normalizer_info = _load_vecnormalize(Path(vecnormalize), env)
    elif beside.exists():
        normalizer, normalizer_info = _load_normalizer_json(beside, env)
    else:
        normalizer, normalizer_info = None, None
    if seed is not None:
        set_random_seed(seed)

    def act(obs: np.ndarray) -> Any:
        # Only the model sees normalized observations; the recorder keeps the env's own.
        seen = obs if normalizer is None else normalizer.normalize_obs(obs)
        action, _ = model.predict(seen, deterministic=deterministic)
        return action

    return act, {
        "policy": str(path),
        **run_info,
        "algo": name,
        "deterministic": deterministic,
        "normalizer": normalizer_info,
    }


def is_run_folder(path: Path) -> bool:
    """Whether ``path`` is a ``rehearsal train`` run folder (it holds ``checkpoints/``)."""
    return (path / CHECKPOINTS_DIR).is_dir()


def find_run_folder(path: str | Path) -> Path | None:
    """The run folder ``path`` names: the folder itself, a checkpoint folder in it
    (``RUN/checkpoints/phase-0007``) or a model file in one
    (``RUN/checkpoints/phase-0007/model.zip``); None if it names none.

    The one place a path is resolved to a run (``eval-sim --policy`` finds the options a
    run trained with by it).
    """
    path = Path(path)
    for candidate in (path, path.parent.parent, path.parent.parent.parent):
        if is_run_folder(candidate):
            return candidate
    return None


def _model_file(policy: str) -> tuple[Path, dict[str, Any]]:
    """The model zip ``policy`` names, and what the source records about a run folder.

    A run folder (``state.json`` pointing at ``checkpoints/phase-NNNN/``, as
    ``rehearsal_data.train.run.RunFolder`` writes it) means its last complete checkpoint;
    a checkpoint folder means its ``model.zip``.
    """
    path = Path(policy)
    if path.is_file():
        return path, {}
    if not path.is_dir():
        raise InputError(
            f"--policy {policy!r}: no such model file (expected 'random', an SB3 .zip or a "
            "rehearsal train run folder)"
        )
    if not is_run_folder(path):
        if (path / MODEL_FILE).is_file():
            return path / MODEL_FILE, {}
        raise InputError(
            f"--policy {policy!r}: a folder that is neither a rehearsal train run folder "
            "(state.json, checkpoints/) nor a checkpoint (model.zip)"
        )
    try:
        last = last_checkpoint(path)
    except InputError as exc:
        raise InputError(f"--policy {policy!r}: {exc}") from None
    if last is None:
        raise InputError(
            f"--policy {policy!r}: the run has no complete checkpoint yet (no state.json)"
        )
    directory, _ = last
    return directory / MODEL_FILE, {"run": str(path), "checkpoint": directory.name}


def last_checkpoint(run: Path) -> tuple[Path, dict[str, Any]] | None:
    """The last complete checkpoint of the run folder ``run``, as its pointer
    (``state.json``) names it: ``(its directory, the pointer's other fields)``; None
    before the first checkpoint.

    Raises:
        InputError: an unreadable pointer, one that names no checkpoint, or one that
            points at a checkpoint without a model.
    """
    pointer = run / RUN_POINTER_FILE
    if not pointer.is_file():
        return None
    try:
        fields = json.loads(pointer.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read {str(pointer)!r} ({exc})") from None
    if not isinstance(fields, dict):
        raise InputError(f"cannot read {str(pointer)!r} (expected a JSON object)")
    checkpoint = fields.pop("checkpoint", None)
    if not isinstance(checkpoint, str):
        raise InputError(f"{str(pointer)!r} names no checkpoint (no 'checkpoint' key)")
    directory = run / CHECKPOINTS_DIR / checkpoint
    if not (directory / MODEL_FILE).is_file():
        raise InputError(f"{str(pointer)!r} points at {checkpoint!r}, which has no {MODEL_FILE}")
    return directory, fields


def _stand_in(env: gym.Env[Any, Any], **kwargs: Any) -> VecNormalize:
    """A ``VecNormalize`` over ``env`` that is only asked to normalize, never stepped."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    return VecNormalize(DummyVecEnv([lambda: env]), training=False, norm_reward=False, **kwargs)


def _load_normalizer_json(
    path: Path, env: gym.Env[Any, Any]
) -> tuple[VecNormalize | None, dict[str, Any]]:
    """The observation normalizer of a ``rehearsal train`` checkpoint's ``normalizer.json``.

    The file holds ``SharedNormalizer.state_dict()`` (or ``null`` for a run trained
    without normalization). Its statistics go into a ``VecNormalize`` built as
    ``SharedNormalizer.wrap`` builds the training envs' (default epsilon), so the model
    sees what it saw in training.
    """
    where = f"--policy: the normalizer beside the model, {str(path)!r}"
    try:
        state = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{where}: not readable as JSON ({exc})") from None
    info = {"kind": "rehearsal", "path": str(path), "norm_obs": False}
    if state is None:  # the run trained without a normalizer
        return None, info
    missing = [k for k in _NORMALIZER_KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise InputError(
            f"{where}: not a rehearsal normalizer (missing {', '.join(missing)}; expected "
            "what SharedNormalizer.save writes)"
        )
    if not state["norm_obs"]:
        return None, info
    shape = env.observation_space.shape
    try:
        mean = np.asarray(state["obs_mean"], dtype=np.float64)
        var = np.asarray(state["obs_var"], dtype=np.float64)
        count, clip = float(state["obs_count"]), float(state["clip_obs"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: the statistics are not numbers ({exc})") from None
    if mean.shape != shape or var.shape != shape:
        raise InputError(
            f"{where}: its observation shape {mean.shape} does not match the env's {shape}"
        )
    if not (np.isfinite(mean).all() and np.isfinite(var).all() and (var >= 0).all()):
        raise InputError(f"{where}: obs_mean and obs_var must be finite, obs_var ≥ 0")
    normalizer = _stand_in(env, clip_obs=clip)
    # A Box observation space: one RunningMeanStd. SB3 leaves obs_rms unannotated, so mypy
    # takes its type from the first assignment in VecNormalize.__init__ (a Dict space's dict).
    rms: RunningMeanStd = normalizer.obs_rms  # type: ignore[assignment]
    rms.mean, rms.var, rms.count = mean, var, count
    return normalizer, {**info, "norm_obs": True}


def _load_vecnormalize(
    path: Path, env: gym.Env[Any, Any]
) -> tuple[VecNormalize | None, dict[str, Any]]:
    """An SB3 ``VecNormalize`` pickle, loaded with SB3's own ``VecNormalize.load``."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    flag = f"--vecnormalize {str(path)!r}"
    if not path.is_file():
        raise InputError(
            f"{flag}: no such file (expected a stable-baselines3 VecNormalize pickle, "
            "e.g. rl-zoo3's vecnormalize.pkl)"
        )
    mine = describe_space(env.observation_space)
    try:
        normalizer = VecNormalize.load(str(path), DummyVecEnv([lambda: env]))
    except AssertionError as exc:  # set_venv: the pickled observation space is not the env's
        raise InputError(
            f"{flag}: its observation space does not match the env's {mine} ({exc})"
        ) from None
    except Exception as exc:  # anything pickle or a foreign object's set_venv may raise
        raise InputError(
            f"{flag}: not a stable-baselines3 VecNormalize pickle ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(normalizer, VecNormalize):
        raise InputError(
            f"{flag}: not a stable-baselines3 VecNormalize pickle "
            f"(it holds a {type(normalizer).__name__})"
        )
    info = {"kind": "vecnormalize", "path": str(path), "norm_obs": bool(normalizer.norm_obs)}
    if not normalizer.norm_obs:
        return None, info
    rms = normalizer.obs_rms
    # Checked again here: set_venv's own check is an assert, gone under python -O.
    if not isinstance(rms, RunningMeanStd) or rms.mean.shape != env.observation_space.shape:
        theirs = rms.mean.shape if isinstance(rms, RunningMeanStd) else type(rms).__name__
        raise InputError(f"{flag}: its observation shape {theirs} does not match the env's {mine}")
    return normalizer, info
