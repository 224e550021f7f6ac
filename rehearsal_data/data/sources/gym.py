"""Collect transitions on a real Gymnasium env, run by a random policy or a saved SB3 model.

Every finished episode goes through the :class:`~rehearsal_data.data.recorder.Recorder`
into the store's episode writer, which makes it durable at once; so a crash loses at
most the episode in progress. The whole collection becomes one new version.

Budget: ``steps=N`` records exactly N transitions — the episode the budget cuts ends
with ``truncated=True`` — and ``episodes=N`` records N whole episodes. Seeding:
``reset(seed=seed)`` on the first episode only (later resets continue the env's RNG, as
Gymnasium intends), ``action_space.seed(seed)`` for the random policy, and torch's RNG
for a model's stochastic actions.

A model acts stochastically by default (``deterministic=False``): the simulator built
from the data needs several distinct actions per state, and a deterministic policy
revisits the same ones. Pass ``deterministic=True`` to record the policy's mode.

A policy trained on normalized observations must see them normalized here too. Its
statistics come from a ``normalizer.json`` beside the model (what ``rehearsal train``
writes into each checkpoint; a run folder given as the policy means its last complete
checkpoint) or from an SB3 ``VecNormalize`` pickle (``vecnormalize``, e.g. rl-zoo3's
``vecnormalize.pkl``). Either way the observations pass through SB3's
``VecNormalize.normalize_obs`` — the very function the training envs applied — on their
way to ``model.predict`` only: the dataset records the raw observations the env returned.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from rehearsal_data.data.sources.base import Advance, IngestOptions, IngestResult, no_progress
from rehearsal_data.data.spaces import check_supported, describe_space, first_mismatch
from rehearsal_data.errors import InputError, RehearsalError

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecNormalize

    from rehearsal_data.data.journal import EpisodeWriter
    from rehearsal_data.data.recorder import Recorder

__all__ = [
    "ALGOS",
    "DEFAULT_STEPS",
    "NORMALIZER_FILE",
    "collect",
    "detect_algo",
    "load_policy",
    "make_env",
]

#: Steps recorded when neither ``steps`` nor ``episodes`` is given.
DEFAULT_STEPS = 1000
#: The stable-baselines3 classes a saved model may be.
ALGOS = ("ppo", "a2c", "sac", "td3", "dqn")

#: The normalizer a ``rehearsal train`` checkpoint keeps beside its ``model.zip``.
NORMALIZER_FILE = "normalizer.json"
#: The keys of that file needed to normalize observations (``SharedNormalizer.state_dict``).
_NORMALIZER_KEYS = ("obs_mean", "obs_var", "obs_count", "norm_obs", "clip_obs")

Policy = Callable[[np.ndarray], Any]


def make_env(env_id: str, flag: str = "gym:") -> gym.Env[Any, Any]:
    """``gym.make(env_id)``, with an unknown id or unsupported spaces as :class:`InputError`.

    Raises:
        InputError: an empty or unknown id, or spaces rehearsal cannot model.
        RehearsalError: the env's constructor raised.
    """
    if not env_id:
        raise InputError(f"{flag}: the env id is empty; expected e.g. gym:Pendulum-v1")
    try:
        env = gym.make(env_id)
    except (gym.error.Error, ImportError) as exc:
        raise InputError(
            f"{flag}{env_id}: unknown or unavailable env id ({' '.join(str(exc).split())})"
        ) from None
    except Exception as exc:  # the env's own constructor failed: a run-time failure
        raise RehearsalError(
            f"{flag}{env_id}: making the env failed ({type(exc).__name__}: {exc})"
        ) from exc
    try:
        check_supported(env.observation_space, env.action_space)
    except InputError as exc:
        env.close()
        raise InputError(f"{flag}{env_id}: {exc}") from None
    return env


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
    bad = first_mismatch(
        (env.observation_space, env.action_space), (model.observation_space, model.action_space)
    )
    if bad is not None:
        what, mine, theirs = bad
        raise InputError(
            f"--policy {policy!r}: the model's {what} space {describe_space(theirs)} "
            f"does not match the env's {describe_space(mine)}"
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
    pointer = path / "state.json"
    if not (path / "checkpoints").is_dir():
        if (path / "model.zip").is_file():
            return path / "model.zip", {}
        raise InputError(
            f"--policy {policy!r}: a folder that is neither a rehearsal train run folder "
            "(state.json, checkpoints/) nor a checkpoint (model.zip)"
        )
    if not pointer.is_file():
        raise InputError(
            f"--policy {policy!r}: the run has no complete checkpoint yet (no state.json)"
        )
    try:
        checkpoint = json.loads(pointer.read_text()).get("checkpoint")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise InputError(f"--policy {policy!r}: cannot read {str(pointer)!r} ({exc})") from None
    if not isinstance(checkpoint, str):
        raise InputError(
            f"--policy {policy!r}: {str(pointer)!r} names no checkpoint (no 'checkpoint' key)"
        )
    model = path / "checkpoints" / checkpoint / "model.zip"
    if not model.is_file():
        raise InputError(
            f"--policy {policy!r}: {str(pointer)!r} points at {checkpoint!r}, which has no "
            "model.zip"
        )
    return model, {"run": str(path), "checkpoint": checkpoint}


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
    normalizer.obs_rms.mean, normalizer.obs_rms.var, normalizer.obs_rms.count = mean, var, count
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


def collect(
    env_id: str, dataset: Path, options: IngestOptions, advance: Advance = no_progress
) -> IngestResult:
    """Run the policy on ``env_id`` and record every transition into ``dataset``.

    Args:
        env_id: a registered Gymnasium id, e.g. ``"Hopper-v5"``.
        dataset: the dataset folder; created with the env's spaces and id on first ingest.
        options: ``steps`` or ``episodes`` (neither: :data:`DEFAULT_STEPS` steps), ``policy``,
            ``algo``, ``deterministic``, ``vecnormalize``, ``seed``, ``keep_info``.
        advance: progress callback: one per step with ``steps``, one per episode with ``episodes``.

    Raises:
        InputError: bad budget, unknown env id, bad policy, spaces that do not match the
            existing dataset — all found before any step is taken; or the env returned
            data its own spaces refuse (NaN, out of bounds).
        RehearsalError: the env or the policy raised; what was recorded before is kept.
    """
    from rehearsal_data.data.recorder import Recorder
    from rehearsal_data.data.store import TransitionStore

    steps, episodes = options.steps, options.episodes
    if steps is not None and episodes is not None:
        raise InputError("--steps and --episodes: give one of them, not both")
    if steps is None and episodes is None:
        steps = DEFAULT_STEPS
    for flag, value in (("--steps", steps), ("--episodes", episodes)):
        if value is not None and value < 1:
            raise InputError(f"{flag} must be at least 1, got {value}")

    env = make_env(env_id)
    try:
        act, policy_info = load_policy(
            options.policy,
            env,
            options.algo,
            options.deterministic,
            options.seed,
            options.vecnormalize,
        )
        if TransitionStore.exists(dataset):
            store = TransitionStore.open(dataset)
            store.check_spaces(env.observation_space, env.action_space, what=f"env {env_id}")
        else:
            store = TransitionStore.create(
                dataset, env.observation_space, env.action_space, env_id=env_id
            )
        source = {
            "kind": "gym",
            "env_id": env_id,
            **policy_info,
            "seed": options.seed,
            **({"steps": steps} if steps is not None else {"episodes": episodes}),
        }
        writer = store.writer(source=source, keep_info=options.keep_info)
        try:
            # The writer commits on the way out even when the rollout fails: every
            # transition the env returned is real data, kept (see EpisodeWriter.close).
            with writer:
                recorder = Recorder(env, writer, keep_info=options.keep_info)
                _run(recorder, act, steps, episodes, options.seed, advance)
        except InputError as exc:  # the env returned data its own spaces refuse
            raise InputError(f"gym:{env_id}: {exc}; {_kept(writer)}") from exc
        except Exception as exc:
            raise RehearsalError(
                f"gym:{env_id}: the env or policy failed ({type(exc).__name__}: {exc}); "
                f"{_kept(writer)}"
            ) from exc
    finally:
        env.close()
    # The writer's commit moved ``store`` to the new version: no need to reopen it.
    transitions, n_episodes = store.count()
    return IngestResult(
        dataset=str(dataset),
        version=store.version,
        added_transitions=writer.recorded_transitions,
        added_episodes=writer.recorded_episodes,
        transitions=transitions,
        episodes=n_episodes,
    )


def _kept(writer: EpisodeWriter) -> str:
    """What a failed collection kept, for its error message."""
    if writer.committed_versions:
        return (
            f"the {writer.recorded_transitions} transitions recorded before it are committed "
            f"as version {writer.committed_versions[-1]}"
        )
    if writer.pending_transitions:
        return (
            f"the {writer.pending_transitions} transitions recorded before it are kept in the "
            "dataset's journal and committed by the next ingest"
        )
    return "no transition was recorded"


def _run(
    recorder: Recorder,
    act: Policy,
    steps: int | None,
    episodes: int | None,
    seed: int | None,
    advance: Advance,
) -> None:
    """The plain rollout loop; the recorder sees every transition.

    When the step budget runs out inside an episode, ``flush_partial`` records that
    episode cut there, its last transition marked truncated. Progress is reported in
    chunks (at episode ends, or every 256 steps), not per step: a bar's update costs
    about as much as recording a step.
    """
    obs, _ = recorder.reset(seed=seed)
    taken = finished = unreported = 0
    while True:
        obs, _, terminated, truncated, _ = recorder.step(act(obs))
        taken += 1
        unreported += 1
        if steps is not None:
            if taken >= steps:
                recorder.flush_partial()
                advance(unreported)
                return
            if unreported >= 256 or terminated or truncated:
                advance(unreported)
                unreported = 0
        if terminated or truncated:
            finished += 1
            if episodes is not None:
                advance(1)
                if finished >= episodes:
                    return
            obs, _ = recorder.reset()
