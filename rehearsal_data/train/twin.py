"""Do no harm, off-policy: a real-only twin beside the rehearsing learner (``--guard-mode twin``).

The rehearsal guard (:mod:`.guard`) compares a policy with its own past; what it cannot
see is what real-only learning would have reached from the same data. With SAC and TD3
that comparison costs no real trial: a second learner of the same algorithm (the
*twin*) learns from the same real replay buffer, at the same gradient steps per real
step, on real transitions only, while the run's learner rehearses (its batches mix in
branched rollouts, :mod:`.rollouts`). Both start from the same weights.

- Every ``probe``-th real phase the twin acts instead of the rehearsing learner (a
  *probe*); the other phases the rehearsing learner acts. Either way both learn from
  every real transition, and every real step is recorded and counted as usual.
- The probe's episode returns are compared with those of the rehearsing learner's real
  phases on both sides of it (the phase before and the phase after, pooled, so that
  neither side gains from one more phase of learning), by Welch's test at ``margin``
  standard errors (:func:`.guard.compare`), once each side has ``min_episodes``
  finished episodes:

  - **twin ahead**: the rehearsing learner takes the twin's weights (policy, critics,
    optimizers, entropy coefficient) and rehearses on from there, **less**: the
    simulated share of its batches is ``shrink`` times what it was; below
    ``min_scale`` of the configured ratio, rehearsing pauses for ``pause`` real phases
    (no rollouts, no probe: both learners would be real-only), then resumes at
    ``min_scale``;
  - **rehearsal ahead**: the twin takes the rehearsing learner's weights and learns on
    from there without rehearsing; the simulated share grows ``1 / shrink`` times, up
    to the configured ratio;
  - **tie**: both go on as they are.

  So each comparison starts from one policy: after it, the two differ only in whether
  the simulated transitions were in their batches. Measured on Reacher-v5 without the
  shrinking (the twin ahead in 7 of 8 judgements), copying alone left the run between
  real-only and rehearsing SAC: the phases rehearsed after each copy cost it again.
- The run's policy (evaluated, kept in ``best/``, checkpointed as ``model.zip``) is
  always the rehearsing learner's; the twin is checkpointed beside it (``twin.zip``)
  and resumed with it. The twin costs a second set of gradient steps, no real step.

Composition with SB3 only: the twin is SB3's own SAC/TD3, whose ``replay_buffer`` is a
:class:`RealOnlyReplay` view of the rehearsing learner's
:class:`~.replay.MixedReplayBuffer` (one storage; the view samples its real part), and
the learner that does not act is trained by :class:`TrainAlongside`, a callback on the
acting learner's ``learn`` call that gives it the same gradient steps after each of SB3's
rollouts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import recursive_getattr
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from rehearsal_data.train.guard import GuardConfig, Verdict, compare, lengthened, shortened
from rehearsal_data.train.replay import MixedReplayBuffer

__all__ = [
    "TWIN_FILE",
    "RealOnlyReplay",
    "TrainAlongside",
    "TwinJudge",
    "attach_real_view",
    "copy_learner",
]

#: The twin's model zip, beside ``model.zip`` in a checkpoint.
TWIN_FILE = "twin.zip"


class RealOnlyReplay:
    """The real part of a :class:`~.replay.MixedReplayBuffer`, as SB3's replay buffer.

    ``sample`` draws real transitions only, exactly as a plain ``ReplayBuffer`` over the
    same storage would; everything else (``add``, ``pos``, ``size()``, ...) is the shared
    buffer's, so transitions SB3 stores while the twin acts land in the one storage.
    """

    def __init__(self, shared: MixedReplayBuffer) -> None:
        object.__setattr__(self, "shared", shared)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """``batch_size`` real transitions (the simulated part is never drawn)."""
        return ReplayBuffer.sample(self.shared, batch_size, env=env)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.shared, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self.shared, name, value)


def attach_real_view(twin: Any, learner: BaseAlgorithm) -> None:
    """Point ``twin``'s replay buffer at ``learner``'s real transitions (one storage)."""
    shared = getattr(learner, "replay_buffer", None)
    if not isinstance(shared, MixedReplayBuffer):
        raise TypeError(f"expected a MixedReplayBuffer, got {type(shared).__name__}")
    twin.replay_buffer = RealOnlyReplay(shared)


def copy_learner(source: BaseAlgorithm, target: BaseAlgorithm) -> None:
    """Give ``target`` ``source``'s weights: the modules and optimizers SB3 saves
    (``get_parameters``) and the tensors it saves beside them (SAC's entropy
    coefficient). Replay buffers, counters and exploration noise stay ``target``'s."""
    params: Any = source.get_parameters()  # module name -> state dict, as SB3 loads them
    target.set_parameters(params, exact_match=True, device=target.device)
    _, variables = source._get_torch_save_params()
    for name in variables:
        recursive_getattr(target, name).data.copy_(recursive_getattr(source, name).data)


class TrainAlongside(BaseCallback):
    """Give ``other`` the gradient steps the acting model takes, on ``other``'s buffer.

    After each of SB3's rollouts (``train_freq`` steps), once the acting model's
    ``learning_starts`` is passed, ``other.train`` runs the acting model's
    ``gradient_steps`` (-1: as many as the rollout's env steps, as SB3 does). ``other``
    shares the acting model's step count, so its schedules and logs follow the run's.
    """

    def __init__(self, other: BaseAlgorithm) -> None:
        super().__init__()
        self.other = other
        self.steps = 0

    def _on_rollout_start(self) -> None:
        self.steps = 0

    def _on_step(self) -> bool:
        self.steps += self.training_env.num_envs
        return True

    def _on_rollout_end(self) -> None:
        acting: Any = self.model
        other: Any = self.other
        other.num_timesteps = acting.num_timesteps
        if not (acting.num_timesteps > 0 and acting.num_timesteps > acting.learning_starts):
            return
        steps = acting.gradient_steps if acting.gradient_steps >= 0 else self.steps
        if steps > 0:
            other._vec_normalize_env = acting._vec_normalize_env
            other._current_progress_remaining = acting._current_progress_remaining
            other.train(batch_size=other.batch_size, gradient_steps=steps)


class TwinJudge:
    """The rule of the module docstring, as a small state machine the trainer drives.

    Before each real phase :attr:`probing` says whether the twin acts in it; after the
    phase :meth:`judge` takes its episode returns and returns a :class:`~.guard.Verdict`
    when a probe could be judged, whose ``outcome`` tells the trainer which learner
    takes the other's weights.
    """

    def __init__(self, config: GuardConfig) -> None:
        self.config = config
        #: Real phases the rehearsing learner acted in since the last probe was judged.
        self.since_probe = 0
        #: Returns of the rehearsing learner's phase before the pending probe.
        self.before: list[float] = []
        #: The pending probe's returns (None: no probe waits for its judgement).
        self.probe_returns: list[float] | None = None
        self.probes = 0
        self.twin_ahead = 0
        self.rehearsal_ahead = 0
        self.ties = 0
        self.not_judged = 0
        #: The simulated share of the rehearsing learner's batches, as a share of the
        #: configured ratio (0: paused).
        self.scale = 1.0
        #: Real phases of the pause left.
        self.paused = 0

    @property
    def probing(self) -> bool:
        """Whether the twin acts in the coming real phase (never while paused)."""
        return (
            self.scale > 0
            and self.probe_returns is None
            and self.since_probe >= self.config.probe - 1
        )

    def rehearses(self) -> bool:
        """Whether the rehearsing learner makes rollouts in the coming real phase."""
        return self.scale > 0

    def judge(self, returns: list[float]) -> Verdict | None:
        """Take a real phase's episode returns (the twin's when :attr:`probing` was true).

        Returns:
            After the phase that follows a probe, the verdict on it: ``twin ahead``
            (the rehearsing learner takes the twin's weights), ``rehearsal ahead`` (the
            twin takes the rehearsing learner's), ``tie`` or ``not judged``; None after
            other phases.
        """
        cfg = self.config
        if self.scale == 0:  # paused: this phase counts down the pause
            self.paused -= 1
            if self.paused <= 0:
                self.scale, self.since_probe = cfg.min_scale, 0
            self.before = list(returns)
            return None
        if self.probing:
            self.probe_returns = list(returns)
            self.probes += 1
            return None
        if self.probe_returns is None:
            self.since_probe += 1
            self.before = list(returns)
            return None
        probe, model = self.probe_returns, self.before + list(returns)
        self.probe_returns, self.before, self.since_probe = None, list(returns), 1
        twin_mean = float(np.mean(probe)) if probe else None
        model_mean = float(np.mean(model)) if model else None
        if len(probe) < cfg.min_episodes or len(model) < cfg.min_episodes:
            self.not_judged += 1
            return Verdict(
                True,
                "not judged",
                f"twin not judged: {len(probe)} episodes in its phase, {len(model)} in the "
                f"rehearsing learner's around it (need {cfg.min_episodes})",
                model_mean,
                twin_mean,
                self.scale,
            )
        outcome = compare(probe, model, cfg.margin)
        text = (
            f"real return {twin_mean:.4g} learning from real data only against "
            f"{model_mean:.4g} rehearsing (n={len(probe)}, {len(model)})"
        )
        if outcome > 0:
            self.twin_ahead += 1
            self.scale, self.paused = shortened(self.scale, cfg)
            return Verdict(False, "twin ahead", text, model_mean, twin_mean, self.scale)
        if outcome < 0:
            self.rehearsal_ahead += 1
            self.scale = lengthened(self.scale, cfg)
            return Verdict(True, "rehearsal ahead", text, model_mean, twin_mean, self.scale)
        self.ties += 1
        return Verdict(True, "tie", text, model_mean, twin_mean, self.scale)

    def state_dict(self) -> dict[str, Any]:
        """JSON state for a checkpoint (the run's ``guard_state``)."""
        return {
            "mode": "twin",
            "since_probe": self.since_probe,
            "before": list(self.before),
            "probe_returns": None if self.probe_returns is None else list(self.probe_returns),
            "probes": self.probes,
            "twin_ahead": self.twin_ahead,
            "rehearsal_ahead": self.rehearsal_ahead,
            "ties": self.ties,
            "not_judged": self.not_judged,
            "scale": self.scale,
            "paused": self.paused,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output."""
        self.since_probe = int(state["since_probe"])
        self.before = [float(r) for r in state["before"]]
        probe = state["probe_returns"]
        self.probe_returns = None if probe is None else [float(r) for r in probe]
        for name in ("probes", "twin_ahead", "rehearsal_ahead", "ties", "not_judged"):
            setattr(self, name, int(state[name]))
        self.scale = float(state.get("scale", 1.0))
        self.paused = int(state.get("paused", 0))
