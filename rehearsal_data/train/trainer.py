"""The training loop: rehearse in the simulator, act for real, record, recompile.

One SB3 model is trained across phases by composition only: ``model.set_env(env)`` then
``model.learn(n, reset_num_timesteps=False, callback=...)``. A phase is exactly ``n``
steps (:class:`~.callbacks.PhaseBudget`).

- A **real** phase runs the real env wrapped by the recorder; every transition goes into
  the dataset through one episode writer (durable per episode, one dataset version per
  phase, the run as its source). The phase's episode still running at its end is
  recorded truncated. Real steps count toward the budget once recorded.
- After a real phase the simulator is **recompiled** from the dataset's new version,
  warm-started from the current artifact (its parent); the next rehearsal uses it.
- A **sim** phase trains in the batched simulator. Simulated steps never touch the budget.
- An **off-policy** learner (SAC, TD3) rehearses inside its real phases instead: every
  few real steps, branched rollouts from real replay states through the simulator fill a
  simulated replay that every gradient batch mixes in (:mod:`.rollouts`, :mod:`.replay`).
- The run opens its real env **once** (``n_envs`` instances, :class:`~.envs.RealEnvs`),
  checks the data's and the artifact's spaces against it, and closes it at the end or
  on an error; no probe or placeholder instance is opened.
- Before each real phase (a cycle's end) and at the end, the policy is **evaluated**
  deterministically in the simulator (``sim_eval_episodes``) and, opted in with
  ``eval_episodes``, on the real env between phases, unrecorded, within its own budget
  (``eval_budget``, apart from ``real_budget``). Every real step is counted: training
  (``real_steps``) and evaluation (``eval_steps``) apart.
- The best evaluated policy so far is kept in ``RUN_DIR/best`` (``--keep-best``): by
  the real evaluation's return when the run evaluates for real (those trials are spent
  anyway), else by its simulated return (no real trial is spent on choosing).
- With ``--guard-mode rollback`` (:mod:`.guard`) each rehearsal is judged by the real
  episodes after it: when the real return fell, the policy is rolled back to its
  snapshot from before the rehearsal and the next rehearsal is shorter.
- With ``--guard-mode twin`` (:mod:`.twin`, SAC/TD3 rehearsing) a real-only twin
  learns from the same replay buffer and acts in every ``probe``-th real phase; judged
  by the real episodes around it, the learner behind takes the other's weights.
- After every phase a **checkpoint** is written. ``resume`` restarts from it; real
  episodes recorded after it (the killed phase's finished episodes, committed by the
  store's journal recovery) count toward that phase, so the budget is never exceeded and
  no transition is recorded twice.
"""

from __future__ import annotations

import dataclasses
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from rehearsal_data.data.policy import MODEL_FILE, NORMALIZER_FILE
from rehearsal_data.data.spaces import box_shape
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError, RehearsalError
from rehearsal_data.killpoints import kill_point
from rehearsal_data.train.actor_states import attach_real_state_actor
from rehearsal_data.train.algorithms import (
    build_model,
    load_model,
    refill_replay_buffer,
    restore_saved_variables,
)
from rehearsal_data.train.bc import behaviour_clone
from rehearsal_data.train.callbacks import PhaseBudget, PhaseStats, RealProgress
from rehearsal_data.train.config import NO_EVAL_LIMIT, OFF_POLICY, TrainConfig
from rehearsal_data.train.conservative import attach_conservative
from rehearsal_data.train.envs import (
    RealEnvs,
    SimEnvs,
    check_env_spaces,
    make_env,
    spaces_only_env,
)
from rehearsal_data.train.evaluate import EvalResult, evaluate_policy
from rehearsal_data.train.guard import RehearsalGuard, Verdict
from rehearsal_data.train.metrics import RunMetrics
from rehearsal_data.train.normalize import SharedNormalizer, policy_inputs
from rehearsal_data.train.replay import MixedReplayBuffer
from rehearsal_data.train.rollouts import RolloutCallback, Rollouts, RolloutStats
from rehearsal_data.train.run import RunFolder, RunState, run_summary, undo_new_run
from rehearsal_data.train.schedules import Phase, PhaseFeedback, parse_schedule
from rehearsal_data.train.simulator import Simulator
from rehearsal_data.train.twin import (
    TWIN_FILE,
    TrainAlongside,
    TwinJudge,
    attach_real_view,
    copy_learner,
)

__all__ = ["Trainer", "train"]

Log = Callable[[str], None]
#: ``on_sim_steps(n, recent_return)``: ``n`` new simulated transitions (a simulated
#: phase's, or an off-policy phase's branched rollouts) and the mean return of the last
#: simulated episodes (None before the first ends, and for rollouts).
SimProgress = Callable[[int, float | None], None]
#: Simulated steps gathered before ``on_sim_steps`` is called (a display need not hear of
#: every step, and a simulated step is cheap enough for the call to show).
SIM_PROGRESS_EVERY = 256


def train(
    config: TrainConfig,
    resume: bool = False,
    on_real_steps: Callable[[int], None] | None = None,
    log: Log | None = None,
    on_sim_steps: SimProgress | None = None,
) -> dict[str, Any]:
    """Run (or resume) a training run; returns the summary (``rehearsal train --json``).

    ``config.env_id`` may be an env factory (a callable returning a ``gymnasium.Env``)
    instead of an id; to resume such a run, pass a config with the same factory.
    """
    return Trainer(
        config, resume=resume, on_real_steps=on_real_steps, log=log, on_sim_steps=on_sim_steps
    ).run()


class Trainer:
    """One training run, from a config or from the run folder's last checkpoint.

    Args:
        config: the run's config. With ``resume``, only ``config.out`` is read: the rest
            comes from the run folder's ``config.json``.
        resume: continue the run in ``config.out`` from its last checkpoint.
        on_real_steps: called with the number of new real transitions (progress bars).
        log: called with one line per event (stderr in the CLI).
        on_sim_steps: called as simulated transitions are made (:data:`SimProgress`).
    """

    def __init__(
        self,
        config: TrainConfig,
        resume: bool = False,
        on_real_steps: Callable[[int], None] | None = None,
        log: Log | None = None,
        on_sim_steps: SimProgress | None = None,
    ) -> None:
        self.folder = RunFolder(Path(config.out))
        self.resume = resume
        if resume and not self.folder.is_run():
            raise InputError(f"--resume: {self.folder.path} holds no run (no config.json)")
        self.config = TrainConfig.load(self.folder.config_path) if resume else config
        if resume and callable(config.env_id) and config.env_name == self.config.env_id:
            # config.json names a factory by module:qualname; the caller gives it again.
            self.config = dataclasses.replace(self.config, env_id=config.env_id)
        self.config.validate()
        self.on_real_steps = on_real_steps
        self.on_sim_steps = on_sim_steps
        self.log = log or (lambda _msg: None)
        self.real: RealEnvs | None = None

    # ------------------------------------------------------------------ set-up

    def _setup(self) -> None:
        cfg = self.config
        # The run's real env, opened once: the spaces are checked on it, the real phases
        # record it, evaluation reuses it between phases (run() closes it).
        self.real = RealEnvs(cfg.env_id, cfg.n_envs, name=cfg.env_name)
        probe = self.real.envs[0]
        self.real_spaces = (probe.observation_space, probe.action_space)
        self.schedule = parse_schedule(cfg.schedule_spec)
        self.guard = RehearsalGuard(cfg.guard) if cfg.guard.on and not cfg.guard.twin else None
        self.judge = TwinJudge(cfg.guard) if cfg.guard.twin else None
        self.twin: Any = None  # the real-only twin's SB3 model (--guard-mode twin)
        self._acting: Any = None  # the model acting in the current real phase
        self.progress = RealProgress(cfg.real_budget)
        checkpoint = self._open_checkpoint() if self.resume else None
        state = checkpoint[0] if checkpoint else None
        artifact_path = state.artifact_path if state else cfg.sim
        self.sim = Simulator.open(artifact_path, cfg) if artifact_path else None
        if self.sim is not None:
            check_env_spaces(
                f"--sim {artifact_path}",
                *self.sim.spaces,
                probe,
                cfg.env_name,
                inferred=self.sim.artifact.env_id is None,
            )
        dataset = Path(state.dataset) if state and state.dataset else self._default_dataset()
        if TransitionStore.exists(dataset):
            existing = TransitionStore.open(dataset)
            # Before a real step is spent: a damaged dataset would fail the first recompile.
            existing.ensure_intact()
            check_env_spaces(
                f"--dataset {dataset}",
                existing.observation_space,
                existing.action_space,
                probe,
                cfg.env_name,
                inferred=existing.spaces_inferred,
            )
        if checkpoint is None:
            # Everything is checked: only now does the run folder come to exist (a
            # --resume that found no checkpoint starts afresh in the folder it has). Until
            # the first checkpoint is written (the model built, the hyperparameters
            # accepted), a failure takes back what this call made, so the same --out can
            # be rerun; a folder that was there before is never touched.
            with undo_new_run(self.folder, dataset):
                if not self.resume:
                    self.folder.create()
                    cfg.save(self.folder.config_path)
                self._start(dataset)
        else:
            self._open_store(dataset)
            self.state, directory = checkpoint
            self._resume_model(directory)
            if self.sim is not None:  # --sim-start states: the last real phase's, as before
                self.sim.set_last_real_tag(self.store, self.state.last_real_tag)
            # best/ may be newer than the checkpoint (kept at an evaluation the kill cut
            # off from its phase): it is a policy this run evaluated, so it stays the bar.
            self.state.best = self.folder.read_best() or self.state.best
        self.model.set_logger(configure(str(self.folder.tensorboard / "sb3"), ["tensorboard"]))
        # Not saved with the model: attached to the built or loaded one alike.
        self.conservative = (
            attach_conservative(self.model, cfg.rollouts.conservative)
            if cfg.rollouts.conservative
            else None
        )
        self.real_state_actor = (
            attach_real_state_actor(self.model) if cfg.rollouts.actor == "real" else None
        )
        if self.twin is not None:
            self.twin.set_logger(configure(str(self.folder.tensorboard / "twin"), ["tensorboard"]))
        self.metrics = RunMetrics(self.folder)
        # A checkpoint written after an evaluation of its policy (the final one) needs none
        # again: resuming a finished run neither re-evaluates nor counts it twice.
        self.policy_changed = checkpoint is None or not self._evaluated_checkpoint()
        self._rollouts: Rollouts | None = None

    def _open_store(self, dataset: Path) -> None:
        cfg = self.config
        self.store = TransitionStore.open_or_create(dataset, *self.real_spaces, env_id=cfg.env_name)
        self.normalizer = (
            SharedNormalizer(
                box_shape(self.real_spaces[0]),
                float(cfg.hyperparams.get("gamma", 0.99)),
                norm_reward=cfg.normalize_reward,
            )
            if cfg.normalize
            else None
        )

    def _start(self, dataset: Path) -> None:
        """A new run: its store, first state, fresh model and first checkpoint."""
        self._open_store(dataset)
        self.state = RunState(
            run_id=uuid.uuid4().hex[:12],
            initial_artifact_id=self.sim.artifact_id if self.sim else None,
            artifact_id=self.sim.artifact_id if self.sim else None,
            artifact_path=str(self.sim.path) if self.sim else None,
            dataset=str(dataset),
            dataset_version=self.store.version,
        )
        self._fresh_model()
        self.carry = 0
        self.feedback: PhaseFeedback | None = None
        kill_point("setup")
        self._checkpoint()

    def _default_dataset(self) -> Path:
        if self.config.dataset:
            return Path(self.config.dataset)
        if self.sim is not None and self.sim.dataset_path is not None:
            path = self.sim.dataset_path
            if not TransitionStore.exists(path):
                raise InputError(
                    f"--dataset: the artifact's source dataset {path} is not there any more; "
                    "give --dataset PATH for the real transitions"
                )
            return path
        return self.folder.default_dataset

    def _open_checkpoint(self) -> tuple[RunState, Path] | None:
        checkpoint = self.folder.last_checkpoint()
        if checkpoint is None:
            # Killed before its first checkpoint: nothing was spent yet, so the run starts
            # over from its config.json, in its own folder.
            self.log(
                f"{self.folder.path}: no checkpoint yet; starting the run from its config.json"
            )
        return checkpoint

    def _placeholder_env(self) -> DummyVecEnv:
        # SB3 needs an env to build a model; this one has the spaces and is never stepped.
        return spaces_only_env(*self.real_spaces, self.config.n_envs)

    def _fresh_model(self) -> None:
        cfg = self.config
        if self.normalizer is not None and cfg.normalizer_init and self.sim is not None:
            self.normalizer.init_from_data(*self.sim.normalizer_data())
        self.model = build_model(
            cfg.algo,
            self._placeholder_env(),
            cfg.hyperparams,
            cfg.policy_kwargs,
            self.progress,
            cfg.seed,
            cfg.device,
            replay=(cfg.rollouts.ratio, cfg.rollouts.sim_size)
            if cfg.rehearses_off_policy
            else None,
        )
        self.bc_report = None
        if cfg.bc_init:
            data = self.store.read_numpy(columns=["obs", "action", "reward", "episode_id", "step"])
            report = behaviour_clone(
                self.model, data, self.normalizer, cfg.bc_top, cfg.bc_epochs, seed=cfg.seed
            )
            self.bc_report = report.to_dict()
            self.log(
                f"bc-init: {report.transitions} transitions from {report.episodes} episodes, actor loss "
                f"{report.actor_loss_start:.4g} -> {report.actor_loss_end:.4g}"
            )
        if self.judge is not None:
            # Its buffer is a view of the learner's (one storage): it allocates none of its own.
            self.twin = build_model(
                cfg.algo,
                self._placeholder_env(),
                {**cfg.hyperparams, "buffer_size": 1},
                cfg.policy_kwargs,
                self.progress,
                cfg.seed,
                cfg.device,
            )
            copy_learner(self.model, self.twin)
            attach_real_view(self.twin, self.model)

    def _resume_model(self, directory: Path) -> None:
        cfg = self.config
        if self.normalizer is not None:
            self.normalizer.load(directory / NORMALIZER_FILE)
        self.model = load_model(
            cfg.algo, directory / MODEL_FILE, cfg.hyperparams, self.progress, cfg.device
        )
        if self.state.schedule_state:  # the checkpoint before phase 0 has none yet
            self.schedule.load_state_dict(self.state.schedule_state)
        if self.guard is not None and self.state.guard_state:
            self.guard.load_state_dict(self.state.guard_state)
        if self.judge is not None:
            if self.state.guard_state:
                self.judge.load_state_dict(self.state.guard_state)
            self.twin = load_model(
                cfg.algo, directory / TWIN_FILE, cfg.hyperparams, self.progress, cfg.device
            )
            attach_real_view(self.twin, self.model)
        self.feedback = (
            PhaseFeedback(
                Phase(**self.state.last_feedback.pop("phase")), **self.state.last_feedback
            )
            if self.state.last_feedback
            else None
        )
        self.bc_report = None
        self.store.recover()
        recorded = self._recorded_by_run()
        self.carry = recorded - self.state.real_steps
        if self.carry < 0:
            raise RehearsalError(
                f"{self.store.path}: holds {recorded} transitions of run {self.state.run_id}, "
                f"fewer than its checkpoint's {self.state.real_steps}"
            )
        self.progress.real_steps = recorded
        if cfg.algo in OFF_POLICY:
            data = self.store.read_numpy(
                columns=["obs", "next_obs", "action", "reward", "terminated", "source"]
            )
            mine = np.char.startswith(data["source"].astype(str), f"train:{self.state.run_id}:")
            refill_replay_buffer(self.model, {k: v[mine] for k, v in data.items()})
        self.folder.truncate_metrics(self.state.phases_done, self._evaluated_checkpoint())
        self.log(
            f"resumed {self.folder.path} after phase {self.state.phases_done}: "
            f"{recorded} real steps recorded ({self.carry} after the checkpoint)"
        )

    def _evaluated_checkpoint(self) -> bool:
        """Whether the checkpoint resumed from holds an evaluation of its own policy."""
        state = self.state
        return state.last_eval_real_steps is not None and state.last_eval_phase == state.phases_done

    def _recorded_by_run(self) -> int:
        self.store = TransitionStore.open(self.store.path)
        return sum(
            v.added_transitions
            for v in self.store.history()
            if v.source.get("run") == self.state.run_id
        )

    # ------------------------------------------------------------------ the loop

    def run(self) -> dict[str, Any]:
        """Train until the real budget is spent (and the rehearsal after it is done).

        The run's real env is closed when it returns or raises.
        """
        try:
            return self._run()
        finally:
            if self.real is not None:
                self.real.close()

    def _run(self) -> dict[str, Any]:
        self._setup()
        cfg, state = self.config, self.state
        if self.on_real_steps is not None and self.progress.real_steps:
            self.on_real_steps(
                self.progress.real_steps
            )  # a resumed run's bar starts where it stopped
        started = time.monotonic()
        wall_before = state.wall_seconds
        self._elapsed = lambda: wall_before + time.monotonic() - started
        last_eval: EvalResult | None = None
        if state.phases_done == 0 and state.last_eval_real_steps is None and cfg.evaluates:
            last_eval = self._evaluate()
        while True:
            phase = self.schedule.next_phase(self.feedback)
            rollout_stats = None
            verdict: Verdict | None = None
            if phase.kind == "real":
                if state.real_steps >= cfg.real_budget:
                    break
                if self._eval_due():
                    last_eval = self._evaluate()
                steps = min(phase.steps, cfg.real_budget - state.real_steps)
                rule = self._length_rule
                rehearses = cfg.rehearses_off_policy and (rule is None or rule.rehearses())
                if cfg.rehearses_off_policy and self.guard is not None and self.guard.probing:
                    self.log(
                        "guard: a counterfactual probe, this real phase learns from real data only"
                    )
                # Resumed inside this phase too: the model is the checkpoint's, the policy
                # the killed run snapshotted, and the phase's rehearsal is still judged.
                if rehearses and self.guard is not None:
                    self._guard_begin()
                rollout_stats = RolloutStats() if rehearses else None
                twin_acts = self.judge is not None and self.judge.probing
                if twin_acts:
                    self.log("twin: the real-only twin acts in this real phase")
                stats = self._real_phase(steps, rollout_stats, twin_acts)
                self._after_real_phase()
                verdict = (
                    self._guard_judge(stats.returns)
                    if self.judge is None
                    else self._twin_judge(stats.returns)
                )
            else:
                if self.guard is not None and state.real_steps >= cfg.real_budget:
                    break  # no real episode would follow to judge this rehearsal
                steps = phase.steps if self.guard is None else self.guard.sim_steps(phase.steps)
                if steps == 0:  # paused, or a probe: on to the schedule's next phase
                    assert self.guard is not None
                    why = "a counterfactual probe" if self.guard.probing else "rehearsal paused"
                    self.log(f"guard: {why}, {phase.steps} simulated steps skipped")
                    self.feedback = PhaseFeedback(phase)
                    continue
                # (A skipped phase is no obstacle: a run killed in the real phase after
                # it resumes there, with the real steps it recorded carried.)
                if self.carry:
                    raise RehearsalError(
                        f"resume: {self.carry} real steps were recorded after the checkpoint, "
                        f"but the schedule's next phase is simulated"
                    )
                if self.guard is not None and not self.guard.pending:
                    self._guard_begin()
                stats = self._sim_phase(steps)
            self.policy_changed = True
            ran = Phase(phase.kind, steps)
            self.feedback = PhaseFeedback(
                ran,
                stats.mean_return,
                stats.well_covered_share,
                stats.mean_action_distance,
                stats.mean_uncertainty,
            )
            state.phases_done += 1
            state.schedule_state = self.schedule.state_dict()
            if self.guard is not None:
                state.guard_state = self.guard.state_dict()
            if self.judge is not None:
                state.guard_state = self.judge.state_dict()
            state.last_feedback = asdict(self.feedback)
            state.wall_seconds = self._elapsed()
            self._count_updates(rollout_stats)
            self.metrics.phase(
                state,
                ran,
                stats,
                getattr(self.schedule, "reason", None),
                rollout_stats,
                guard=self._guard_column(verdict),
                conservative_gap=self.conservative.take_gap() if self.conservative else None,
            )
            self._checkpoint()
        if cfg.evaluates and (self.policy_changed or state.last_eval_real_steps is None):
            last_eval = self._evaluate(final=True) or last_eval
        state.wall_seconds = self._elapsed()
        self._checkpoint()
        self.metrics.close()
        self.folder.plot_learning_curve(
            f"{cfg.env_name}: {cfg.algo.upper()}, schedule {cfg.schedule}"
        )
        return run_summary(self.folder, self.state, last_eval, self.bc_report, cfg)

    def _eval_due(self) -> bool:
        cfg, state = self.config, self.state
        if not cfg.evaluates or not self.policy_changed:
            return False
        last = state.last_eval_real_steps
        return last is None or state.real_steps - last >= cfg.eval_every

    # ------------------------------------------------------------------ phases

    def _source(self) -> dict[str, Any]:
        cfg, state = self.config, self.state
        return {
            "kind": "train",
            "run": state.run_id,
            "phase": state.phases_done,
            "env_id": cfg.env_name,
            "algo": cfg.algo,
            "seed": cfg.seed,
            "tag": f"train:{state.run_id}:{state.phases_done}",
        }

    def _real_phase(
        self, steps: int, rollout_stats: RolloutStats | None = None, twin_acts: bool = False
    ) -> PhaseStats:
        """Run ``steps`` recorded real steps (fewer if a killed run recorded some already).

        With ``rollout_stats`` (off-policy rehearsal), branched rollouts run inside the
        phase and add their figures there. With ``twin_acts`` the real-only twin acts
        and the run's learner is trained beside it; otherwise a twin is trained beside
        the learner.
        """
        cfg, state = self.config, self.state
        remaining = steps - self.carry
        stats = PhaseStats()
        self.log(
            f"phase {state.phases_done}: real, {remaining} steps"
            + (f" ({self.carry} recorded before the restart)" if self.carry else "")
        )
        if remaining > 0:
            base = state.real_steps + self.carry

            def on_steps(n: int) -> None:
                self.progress.real_steps += n
                if self.on_real_steps is not None:
                    self.on_real_steps(n)
                kill_point("real-step")

            self.progress.real_steps = base
            envs = self.real
            if envs is None:
                raise RehearsalError("the run's real env is not open")
            with self.store.writer(self._source()) as writer:
                venv = envs.phase(
                    writer,
                    self.normalizer,
                    seed=cfg.seed * 100_003 + state.phases_done * cfg.n_envs,
                )
                # Whole vector steps; a killed run's recovered episodes can leave a few
                # transitions over, taken by the first copies alone (RealEnvs.top_up).
                vector = remaining - remaining % cfg.n_envs
                acting = self.twin if twin_acts else self.model
                self._acting = acting
                callbacks = [PhaseBudget(vector, on_steps), stats]
                if rollout_stats is not None:
                    callbacks.append(
                        RolloutCallback(
                            self._rollout_maker(),
                            self._policy_obs,
                            base,
                            rollout_stats,
                            on_transitions=self._rollout_progress(),
                            learner=self.model,
                        )
                    )
                if self.twin is not None:
                    callbacks.append(TrainAlongside(self.model if twin_acts else self.twin))
                buffer = getattr(self.model, "replay_buffer", None)
                if isinstance(buffer, MixedReplayBuffer):  # the guard may rehearse less
                    rule = self._length_rule
                    scale = 1.0 if rule is None else rule.scale
                    buffer.sim_ratio = cfg.rollouts.ratio * scale if rollout_stats else 0.0
                try:
                    if vector:
                        acting.set_env(venv)
                        acting.learn(vector, reset_num_timesteps=False, callback=callbacks)
                    if remaining > vector:
                        on_steps(envs.top_up(remaining - vector, self._act))
                finally:
                    self._acting = self.model
                    if self.twin is not None:  # one step count, whichever acted
                        self.model.num_timesteps = self.twin.num_timesteps = acting.num_timesteps
                    # The episode cut by the phase's end is real data too: recorded
                    # truncated now, before an evaluation resets the same instances.
                    envs.flush()
                recorded = envs.recorded_steps
            if recorded != remaining:
                raise RehearsalError(
                    f"real phase {state.phases_done}: recorded {recorded} transitions, "
                    f"expected {remaining}"
                )
        total = self._recorded_by_run()
        if total != state.real_steps + steps:
            raise RehearsalError(
                f"{self.store.path}: run {state.run_id} has {total} recorded transitions, "
                f"expected {state.real_steps + steps}"
            )
        state.real_steps = total
        state.dataset_version = self.store.version
        self.progress.real_steps = total
        self.carry = 0
        return stats

    def _after_real_phase(self) -> None:
        if self.sim is None:
            return
        phase_tag = f"train:{self.state.run_id}:{self.state.phases_done}"
        if self.config.recompile:
            out = self.folder.artifact_dir(self.state.artifacts_compiled + 1)
            kill_point("recompile")
            seconds = self.sim.recompile(self.store, out)
            kill_point("recompiled")
            self._add_seconds("compile", seconds)
            self._rollouts = None
            self.state.artifacts_compiled += 1
            self.state.artifact_id = self.sim.artifact_id
            self.state.artifact_path = str(self.sim.path)
            refit = " (cells refitted)" if self.sim.artifact.manifest.get("refit") else ""
            self.log(
                f"recompiled the simulator in {seconds:.1f} s: {self.sim.artifact_id} "
                f"({self.sim.transitions} transitions){refit}"
            )
        self.state.last_real_tag = phase_tag
        self.sim.set_last_real_tag(self.store, phase_tag)

    def _sim_phase(self, steps: int) -> PhaseStats:
        cfg = self.config
        if self.sim is None:
            raise RehearsalError("a simulated phase needs an artifact (--sim)")
        envs: SimEnvs = self.sim.envs(
            self.normalizer, self.real_spaces, seed=cfg.seed * 100_003 + self.state.phases_done
        )
        stats = PhaseStats(covered=envs.covered)
        self.log(f"phase {self.state.phases_done}: sim, {steps} steps on {self.sim.artifact_id}")
        self.model.set_env(envs.venv)
        report = self._sim_progress(stats)

        def sim_steps_done(n: int) -> None:
            kill_point("sim-step")
            if report is not None:
                report(n)

        self.model.learn(
            steps, reset_num_timesteps=False, callback=[stats, PhaseBudget(steps, sim_steps_done)]
        )
        if report is not None:
            report(0, flush=True)
        self.state.sim_steps += steps
        return stats

    def _rollout_progress(self) -> Callable[[int], None] | None:
        """What reports a round of branched rollouts (each round at once: it is a batch)."""
        report = self._sim_progress(None)
        return None if report is None else (lambda n: report(n, flush=True))

    def _sim_progress(self, stats: PhaseStats | None) -> _SimReport | None:
        """What reports simulated steps to ``on_sim_steps`` (None when nobody listens)."""
        if self.on_sim_steps is None:
            return None
        return _SimReport(self.on_sim_steps, stats)

    # ------------------------------------------------------------------ off-policy rehearsal

    def _rollout_maker(self) -> Rollouts:
        """The branched rollouts over the current artifact (rebuilt after a recompile)."""
        if self.sim is None:
            raise RehearsalError("off-policy rehearsal needs an artifact (--sim)")
        if self._rollouts is None:
            from rehearsal_data.sim.tables import tables_of

            self._rollouts = Rollouts(
                tables_of(self.sim.artifact),
                self.sim.sim_config(),
                self.config.rollouts,
                seed=self.config.seed * 100_003 + self.state.phases_done,
            )
        return self._rollouts

    def _act(self, obs: np.ndarray) -> np.ndarray:
        """Actions of the acting policy as it explores, for raw observations ``(n, obs_dim)``."""
        acting = self._acting or self.model
        return acting.predict(self._policy_obs(obs), deterministic=False)[0]

    def _policy_obs(self, obs: np.ndarray) -> np.ndarray:
        """Raw observations → what the policy sees (the shared normalizer's scaling)."""
        return policy_inputs(self.normalizer, obs)

    def _count_updates(self, rollout_stats: RolloutStats | None) -> None:
        """Fold the phase's gradient steps, sampled transitions and rollouts into the state."""
        state = self.state
        state.gradient_steps = int(getattr(self.model, "_n_updates", state.gradient_steps))
        buffer = getattr(self.model, "replay_buffer", None)  # on-policy models have none
        if isinstance(buffer, MixedReplayBuffer):
            state.real_sampled += buffer.real_sampled
            state.sim_sampled += buffer.sim_sampled
            buffer.real_sampled = buffer.sim_sampled = 0
        if rollout_stats is not None:
            state.sim_steps += rollout_stats.transitions
            self._add_seconds("rollouts", rollout_stats.seconds)

    def _add_seconds(self, part: str, seconds: float) -> None:
        self.state.seconds[part] = self.state.seconds.get(part, 0.0) + seconds

    # ------------------------------------------------------------------ the guard

    def _guard_begin(self) -> None:
        """Snapshot the policy a rehearsal starts from (the guard may roll back to it)."""
        assert self.guard is not None
        path = self.folder.guard_path
        path.mkdir(exist_ok=True)
        self.model.save(path / MODEL_FILE)
        self._save_normalizer(path / NORMALIZER_FILE)
        self.guard.begin()

    def _guard_judge(self, returns: list[float]) -> Verdict | None:
        """Judge the pending rehearsal by a real phase's returns; roll back when worse."""
        if self.guard is None:
            return None
        verdict = self.guard.judge(returns)
        if verdict is None:
            return None
        if verdict.outcome == "probe":
            self.log(f"guard: {verdict.reason}; next rehearsal at {verdict.scale:g}×")
            return verdict
        if verdict.kept:
            self.log(f"guard: rehearsal kept ({verdict.reason}); next at {verdict.scale:g}×")
            return verdict
        path = self.folder.guard_path
        self.model.set_parameters(
            str(path / MODEL_FILE), exact_match=True, device=self.config.device
        )
        restore_saved_variables(self.model, path / MODEL_FILE)
        if self.normalizer is not None:
            self.normalizer.load(path / NORMALIZER_FILE)
        self.log(
            f"guard: rehearsal rolled back ({verdict.reason}); "
            + (f"next at {verdict.scale:g}×" if verdict.scale else "rehearsing paused")
        )
        return verdict

    def _twin_judge(self, returns: list[float]) -> Verdict | None:
        """Feed a real phase's returns to the twin's judge; the learner behind takes the
        other's weights."""
        assert self.judge is not None and self.twin is not None
        verdict = self.judge.judge(returns)
        if verdict is None:
            return None
        share = f"{verdict.scale:g}× the ratio" if verdict.scale else "paused"
        if verdict.outcome == "twin ahead":
            copy_learner(self.twin, self.model)
            self.log(
                f"twin: ahead ({verdict.reason}); the rehearsing learner takes its weights, "
                f"rehearsing at {share}"
            )
        elif verdict.outcome == "rehearsal ahead":
            copy_learner(self.model, self.twin)
            self.log(
                f"twin: behind ({verdict.reason}); it takes the rehearsing learner's weights, "
                f"rehearsing at {share}"
            )
        else:
            self.log(f"twin: {verdict.reason}" + (": a tie" if verdict.outcome == "tie" else ""))
        return verdict

    @property
    def _length_rule(self) -> RehearsalGuard | TwinJudge | None:
        """What sets how much the coming real phase rehearses (``rehearses()``, ``scale``):
        the rehearsal guard or the twin's judge, None without either."""
        return self.guard if self.guard is not None else self.judge

    def _guard_column(self, verdict: Verdict | None) -> tuple[str | None, float] | None:
        """The metrics' ``guard`` and ``guard_scale`` for a phase (None: no guard)."""
        if self.judge is not None:  # SAC/TD3 only: every phase is real
            acted = self.judge.probe_returns is not None and verdict is None
            label = verdict.label if verdict else "twin acted" if acted else None
            return (label, self.judge.scale)
        if self.guard is None:
            return None
        return (verdict.label if verdict else None, self.guard.scale)

    # ------------------------------------------------------------------ measuring

    def _evaluate(self, final: bool = False) -> EvalResult | None:
        started = time.monotonic()
        res = self._run_evaluation(final)
        self._add_seconds("eval", time.monotonic() - started)
        return res

    def _real_eval_budget_left(self, final: bool) -> int:
        """Real evaluation steps this evaluation may take (0: skip it).

        An evaluation before the end runs only if what is left after it would still pay
        for one like the last, so the final evaluation is not starved.
        """
        cfg, state = self.config, self.state
        if not cfg.eval_episodes:
            return 0
        left = max(0, cfg.real_eval_budget - state.eval_steps)
        if not final and left < 2 * state.last_real_eval_cost:
            return 0
        return left

    def _run_evaluation(self, final: bool) -> EvalResult | None:
        """Evaluate in the simulator and, opted in and within its budget, on the real env.

        Returns:
            The real evaluation, or None when none ran (or none finished an episode).
        """
        cfg, state = self.config, self.state
        seed = cfg.seed * 100_003 + 77_777
        kill_point("eval-real")
        res: EvalResult | None = None
        left = self._real_eval_budget_left(final)
        if left > 0:
            env: Any = (
                (lambda: make_env(cfg.env_id, cfg.env_name))
                if cfg.separate_eval_env or self.real is None
                else self.real.envs[0]  # between phases: the cut episode is recorded already
            )
            res = evaluate_policy(
                self.model, env, self.normalizer, cfg.real_eval_episodes, seed, budget=left
            )
            state.eval_steps += res.steps
            state.last_real_eval_cost = res.steps
            if res.cut or res.not_started:
                self.log(
                    f"eval: the real evaluation budget ({cfg.eval_budget} steps) stopped it "
                    f"after {res.episodes} of {cfg.eval_episodes} episodes"
                    + (" (one cut, its return left out)" if res.cut else "")
                )
            if not res.episodes:
                res = None
        elif cfg.eval_episodes:
            self.log(
                f"eval: real evaluation skipped, {cfg.real_eval_budget - state.eval_steps} of "
                f"its budget of {cfg.eval_budget} steps left"
            )
        sim_res = None
        kill_point("eval-sim")
        if self.sim is not None and cfg.sim_eval_episodes:
            sim_res = evaluate_policy(
                self.model,
                self.sim.eval_env,
                self.normalizer,
                cfg.sim_eval_episodes,
                seed,
                # The simulator's own bound: an artifact that knows no time limit (logs of
                # a system without an env) would otherwise run to the 100k safety stop.
                max_steps=self.sim.eval_episode_limit(),
            )
            state.sim_eval_steps += sim_res.steps
        state.last_eval_real_steps = state.real_steps
        state.last_eval_phase = state.phases_done
        if res is not None:
            state.last_eval = res.to_dict()
        if sim_res is not None:
            state.last_sim_eval = sim_res.to_dict()
        self.policy_changed = False
        if res is None and sim_res is None:
            return None
        self.metrics.evaluation(state, res, sim_res, self._elapsed())
        self._keep_best(res, sim_res)
        kill_point("eval-end")
        if res is not None:
            velocity = (
                f", velocity {res.mean_velocity:.3f}" if res.mean_velocity is not None else ""
            )
            gap = f", in the sim {sim_res.mean_return:.1f}" if sim_res else ""
            limit = "no limit" if cfg.real_eval_budget >= NO_EVAL_LIMIT else cfg.eval_budget
            self.log(
                f"eval at {state.real_steps} real steps: return {res.mean_return:.1f} ± "
                f"{res.std_return:.1f}{velocity}{gap} ({state.eval_steps} real evaluation "
                f"steps of {limit})"
            )
        elif sim_res is not None:
            self.log(
                f"eval at {state.real_steps} real steps: in the sim {sim_res.mean_return:.1f} "
                f"± {sim_res.std_return:.1f} (no real trial spent)"
            )
        return res

    def _keep_best(self, res: EvalResult | None, sim_res: EvalResult | None) -> None:
        """Keep the policy in ``best/`` if this evaluation scores at least the kept one's.

        A tie goes to the later policy: at a score the evaluation cannot tell apart (a
        capped return, 1000 on InvertedPendulum), the later one has learnt from more real
        data; keeping the first kept a 4k-step policy of 641 real return where every later
        one balanced (docs/benchmarks.md, "Off-policy rehearsal")."""
        by = self.config.best_by()
        chosen = sim_res if by == "sim" else res if by == "real" else None
        if chosen is None:
            return
        best = self.state.best
        if best is not None and chosen.mean_return < best["score"]:
            return
        record = {
            "by": by,
            "score": chosen.mean_return,
            "real_steps": self.state.real_steps,
            "phase": self.state.phases_done,
            "eval_return": None if res is None else res.mean_return,
            "sim_eval_return": None if sim_res is None else sim_res.mean_return,
        }
        self.folder.write_best(record, self.model.save, self._save_normalizer)
        self.state.best = record

    # ------------------------------------------------------------------ checkpoints, summary

    def _save_normalizer(self, path: Path) -> None:
        if self.normalizer is not None:
            self.normalizer.save(path)
        else:
            path.write_text("null\n")

    def _checkpoint(self) -> None:
        self.folder.write_checkpoint(self.state, self._save_models, self._save_normalizer)

    def _save_models(self, path: Path) -> None:
        """The learner's model zip at ``path``, and the twin's beside it (:data:`TWIN_FILE`)."""
        self.model.save(path)
        if self.twin is not None:
            self.twin.save(path.with_name(TWIN_FILE))


class _SimReport:
    """Gathers simulated steps for ``on_sim_steps``, calling it every
    :data:`SIM_PROGRESS_EVERY` steps with the recent simulated return."""

    def __init__(self, listener: SimProgress, stats: PhaseStats | None) -> None:
        self.listener = listener
        self.stats = stats
        self.pending = 0

    def __call__(self, n: int, flush: bool = False) -> None:
        self.pending += n
        if self.pending and (flush or self.pending >= SIM_PROGRESS_EVERY):
            recent = self.stats.recent_return if self.stats is not None else None
            self.listener(self.pending, recent)
            self.pending = 0
