"""The trainer's configuration: one frozen dataclass, written whole into the run folder.

Every field maps 1:1 onto a flag of ``rehearsal train`` (``real_budget`` ↔ ``--real-budget``,
``sim_options.horizon`` ↔ ``--sim-horizon``, ...). A preset (:mod:`.presets`) fills in
the algorithm's hyperparameters and a schedule; explicit flags win over the preset. The
resolved config is what ``config.json`` records, so a run can be traced and resumed from
its folder alone.

Example::

    cfg = TrainConfig(env_id="Pendulum-v1", sim="runs/sim", out="runs/r1",
                      real_budget=10_000, schedule="real:2048,sim:8192")
    cfg.validate()
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rehearsal_data.errors import InputError
from rehearsal_data.options import OptionError, option_values, parse_options
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.train.guard import GuardConfig
from rehearsal_data.train.rollout_options import RolloutConfig

__all__ = [
    "ALGORITHMS",
    "AUTO_ALGO",
    "KEEP_BEST",
    "NORMALIZER_UPDATES",
    "NO_EVAL_LIMIT",
    "OFF_POLICY",
    "SIM_EVAL_LOOKUPS",
    "TrainConfig",
    "sim_preset",
]

#: Algorithms from stable-baselines3. The on-policy ones rehearse in simulated phases of
#: the schedule; the off-policy ones through branched rollouts into their replay buffer.
ALGORITHMS = ("ppo", "a2c", "sac", "td3")
#: ``algo`` when none is given: the learner measured best per real step for the run's
#: actions, read off the ``sim`` artifact (:func:`auto_algo`): SAC on Box actions, PPO on
#: Discrete ones and without a simulator (docs/benchmarks.md, "Which learner on Box
#: actions").
AUTO_ALGO = "auto"
#: Hyperparameters of SB3's PPO or A2C that its SAC and TD3 take no part in (SAC's own
#: ``n_steps`` is an n-step return, rarely meant): given with ``algo="auto"``, they mean an
#: on-policy run.
ON_POLICY_HYPERPARAMS = (
    "n_steps", "n_epochs", "gae_lambda", "clip_range", "clip_range_vf", "normalize_advantage",
    "vf_coef", "max_grad_norm", "target_kl", "use_rms_prop", "rms_prop_eps",
)  # fmt: skip
#: The off-policy algorithms (replay buffer, :mod:`.rollouts`).
OFF_POLICY = ("sac", "td3")
#: The schedule when none is given: simulated phases for on-policy algorithms; for
#: off-policy ones, real phases between recompiles (their rehearsal is the rollouts).
DEFAULT_SCHEDULES = {"on_policy": "real:2048,sim:8192", "off_policy": "real:2048"}
#: What picks the policy kept in ``RUN_DIR/best`` (``--keep-best``).
KEEP_BEST = ("auto", "sim", "real", "off")
#: How the simulated evaluation answers a step: as training does, or as a named preset.
SIM_EVAL_LOOKUPS = ("same", *SIM_PRESETS)
#: Which env's steps update the shared normalizer's running statistics.
NORMALIZER_UPDATES = ("real", "both")
#: How a run's recorded simulator options read where config.json lacks a key: a config
#: written before the trainer had its own defaults (``SIM_PRESETS["default"]``) ran on the
#: sim env's (``"paper"``), and before HALT's ``"worst"`` reward on ``"min"``. A config
#: written since records every option, so this changes nothing for it. A local linear fit
#: was unbounded before ``linear_bound``.
_AS_WRITTEN_BEFORE = dataclasses.replace(
    SIM_PRESETS["paper"], halt_reward="min", linear_bound="none"
)
#: ``sim_options`` when none were given: the algorithm's preset (:func:`sim_preset`). A
#: copy, told apart by identity, so that a config given whole is kept as it is.
_NOT_GIVEN = dataclasses.replace(SIM_PRESETS["default"])
#: The ``eval_budget`` of a config written before real evaluation had a budget: no limit.
NO_EVAL_LIMIT = 2**62


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on.

    Attributes:
        env_id: the real system (``--env``): a Gymnasium id or spec string (what
            :func:`~.envs.make_gym_env` takes), or, from Python, an env factory (a callable
            returning a ``gymnasium.Env``). The run opens it once (``n_envs`` instances)
            and closes it at the end; ``config.json`` records a factory by its
            ``module:qualname`` (:attr:`env_name`).
        out: the run folder (``--out``).
        sim: the starting artifact (``--sim``); None only for a real-only schedule.
        algo: ``"ppo"``, ``"a2c"``, ``"sac"`` or ``"td3"``; ``"auto"`` (default) is
            resolved at once (:func:`auto_algo`): ``"sac"`` when ``sim``'s actions are
            Box, else ``"ppo"``. ``config.json`` records the resolved one.
        real_budget: real transitions to spend, exactly (``--real-budget``).
        schedule: the schedule spec (:func:`.schedules.parse_schedule`); None: the
            algorithm's default (:data:`DEFAULT_SCHEDULES`). Off-policy algorithms take
            real phases only (``real:N`` or ``real-only:N``): N real steps between
            recompiles, evaluations and checkpoints.
        dataset: the store that receives every real transition; None: the artifact's
            source dataset, or ``OUT/real-data`` without an artifact.
        seed: seeds the algorithm, the envs' resets and the simulator.
        n_envs: parallel envs, the same number for the real and the simulated env (an
            SB3 model's rollout buffer is sized by it).
        hyperparams: keyword arguments of the SB3 algorithm (after the preset and
            ``--hp KEY=VALUE``); ``learning_rate`` and ``clip_range`` may be
            ``"lin_<x>"`` for a linear decay over the real budget.
        policy_kwargs: the policy's ``policy_kwargs`` (``activation_fn`` by name).
        normalize: one observation/reward normalizer shared by real and simulated envs.
        normalize_reward: also scale rewards (SB3 VecNormalize's ``norm_reward``).
        normalizer_update: ``"real"``: only real steps update its statistics (the
            simulator's visiting distribution is biased by the policy); ``"both"``.
        normalizer_init: start its statistics from the artifact's transitions, so a run
            that rehearses first sees normalized inputs from step one.
        sim_options: the simulator's options, a
            :class:`~rehearsal_data.sim.options.SimEnvConfig`: given as one, or as a dict
            of its fields (values as a flag or ``config.json`` gives them: ``horizon`` 0 or
            ``"none"`` is no horizon) laid over the trainer's preset for the algorithm
            (:func:`sim_preset`: ``SIM_PRESETS["default"]``, ``"offpolicy"`` for SAC
            and TD3). ``start="states"`` needs no ``start_states``: the
            trainer gathers them in each real phase. ``config.json`` records every option.
        recompile: recompile the simulator after every real phase (warm-started).
        refit_growth: at a recompile, fit the scaling and cells anew (instead of reusing
            the parent's) once the dataset holds this many times the transitions they
            were fitted on; 0: never (always warm-start).
        eval_episodes: deterministic episodes per evaluation on the real env; real
            evaluation is opt-in where the run has a simulator. None: 0 with ``sim`` (the
            policy is evaluated and chosen in the simulator, no real trial spent), 10
            without (a real-only run has nothing else to evaluate in).
        eval_budget: real evaluation steps the whole run may spend, apart from
            ``real_budget`` (which counts training transitions only). An evaluation stops
            at it: an episode the env's time limit says may not fit is not started, one
            of an env without a known limit is cut there (its steps count, its return is
            left out). An evaluation before the run's end is skipped unless what is
            left would still pay for two like the last one, so the final evaluation is
            kept. None: ``real_budget`` when ``eval_episodes`` > 0, else 0.
        eval_every: evaluate when at least this many real steps passed since the last
            evaluation (0: after every cycle); the end of the run is always evaluated.
        sim_eval_episodes: deterministic episodes in the simulator per evaluation (0:
            skip); they pick the kept policy (``keep_best``) and draw the learning curve
            where the run evaluates in the simulator only.
        sim_eval_lookup: how the simulator answers the steps of those episodes:
            ``"same"`` (default), as in training (``sim_options``); or the name of a
            :data:`~rehearsal_data.sim.options.SIM_PRESETS` entry, whose
            :data:`~rehearsal_data.sim.options.MODEL_OPTIONS` replace training's (e.g.
            rollouts from the nearest stored transition whole, judged by
            ``"default"``'s joint lookup and ``next_obs="delta"``: on Reacher-v5 that put
            such runs' policies within 0.6 of their real return, against 5–7 below it
            in their own model; on Hopper-v5 neither was reliably closer).
        separate_eval_env: open a fresh real env for each evaluation (closed after it)
            instead of evaluating on the run's own real env between phases.
        keep_best: which evaluation picks the policy kept in ``RUN_DIR/best`` (the best
            evaluated so far, like SB3's ``EvalCallback`` best model): ``"sim"``, the
            simulated return (it costs no real trials); ``"real"``, the real evaluation's;
            ``"auto"``, real when the run evaluates for real (those trials are paid for
            anyway), else sim when it has a simulator to evaluate in; ``"off"``.
        well_covered: a visited cell counts as well covered with at least this many
            distinct stored actions (capped at ``n`` for a Discrete(n) action space).
        rollouts: how an off-policy algorithm rehearses (:class:`.rollouts.RolloutConfig`):
            with a simulator and ``rollouts.ratio > 0``, branched rollouts fill a
            simulated replay mixed into every gradient batch.
        guard: whether each rehearsal is judged by the real episodes after it, and rolled
            back when it made the policy worse (:class:`.guard.GuardConfig`).
        utd: gradient steps per real step (update-to-data ratio) of an off-policy
            algorithm: sets SB3's ``train_freq=1`` and ``gradient_steps=utd × n_envs``.
            None: the hyperparameters' own (SB3's default is 1).
        bc_init: behaviour-clone the policy (and fit the critic) on the dataset first.
        bc_top: keep only this fraction of the best-returning episodes for BC.
        bc_epochs: passes over the BC data.
        preset: the preset name the config started from (recorded, not re-applied).
        device: torch device.
    """

    env_id: str | Callable[[], Any]
    out: str
    sim: str | None = None
    algo: str = AUTO_ALGO
    real_budget: int = 100_000
    schedule: str | None = None
    dataset: str | None = None
    seed: int = 0
    n_envs: int = 1
    hyperparams: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    normalize: bool = True
    normalize_reward: bool = True
    normalizer_update: str = "real"
    normalizer_init: bool = True
    sim_options: SimEnvConfig = field(default_factory=lambda: _NOT_GIVEN)
    recompile: bool = True
    refit_growth: float = 0.0
    eval_episodes: int | None = None
    eval_budget: int | None = None
    eval_every: int = 0
    sim_eval_episodes: int = 5
    sim_eval_lookup: str = "same"
    separate_eval_env: bool = False
    keep_best: str = "auto"
    well_covered: int = 4
    rollouts: RolloutConfig = field(default_factory=RolloutConfig)
    guard: GuardConfig = field(default_factory=GuardConfig)
    utd: int | None = None
    bc_init: bool = False
    bc_top: float = 1.0
    bc_epochs: int = 10
    preset: str | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.algo == AUTO_ALGO:
            object.__setattr__(self, "algo", auto_algo(self.sim, self.schedule, self.hyperparams))
        if self.schedule is None:
            object.__setattr__(self, "schedule", self.schedule_spec)
        if self.eval_episodes is None:
            object.__setattr__(self, "eval_episodes", 0 if self.sim is not None else 10)
        if self.eval_budget is None:
            budget = self.real_budget if self.eval_episodes else 0
            object.__setattr__(self, "eval_budget", budget)
        for name, cls in (("rollouts", RolloutConfig), ("guard", GuardConfig)):
            object.__setattr__(self, name, _nested_options(name, cls, getattr(self, name)))
        if self.utd is not None and self.algo in OFF_POLICY:
            _int_at_least("`utd`", self.utd, 1)
            steps = self.utd * self.n_envs
            given = self.hyperparams.get("gradient_steps")
            if given is not None and given != steps:
                raise InputError(
                    f"`utd` {self.utd}: sets gradient_steps={steps}, but `hyperparams` give gradient_steps={given}"
                )
            object.__setattr__(
                self, "hyperparams", {**self.hyperparams, "gradient_steps": steps, "train_freq": 1}
            )
        given = None if self.sim_options is _NOT_GIVEN else self.sim_options
        object.__setattr__(self, "sim_options", _sim_options(given, base=sim_preset(self.algo)))

    @property
    def env_name(self) -> str:
        """The env as ``config.json``, the dataset and the logs name it: the id or spec
        string, or a factory's ``module:qualname``."""
        if isinstance(self.env_id, str):
            return self.env_id
        module = getattr(self.env_id, "__module__", None)
        name = getattr(self.env_id, "__qualname__", None) or type(self.env_id).__qualname__
        return f"{module}:{name}" if module else str(name)

    @property
    def real_eval_episodes(self) -> int:
        """``eval_episodes`` resolved (an int, never None)."""
        return int(self.eval_episodes or 0)

    @property
    def real_eval_budget(self) -> int:
        """``eval_budget`` resolved (an int, never None)."""
        return int(self.eval_budget or 0)

    @property
    def schedule_spec(self) -> str:
        """The schedule spec: the one given, else the algorithm's default."""
        if self.schedule is not None:
            return self.schedule
        return DEFAULT_SCHEDULES["off_policy" if self.algo in OFF_POLICY else "on_policy"]

    def validate(self) -> TrainConfig:
        """Check every field; return self.

        Raises:
            InputError: naming the field (in backticks, ```real_budget``: ...``; the CLI
                names its flag instead), what was expected and what came.
        """
        from rehearsal_data.train.schedules import parse_schedule

        if self.algo not in ALGORITHMS:
            raise InputError(
                f"`algo`: expected one of {[AUTO_ALGO, *ALGORITHMS]}, got {self.algo!r}"
            )
        _int_at_least("`real_budget`", self.real_budget, 1)
        _int_at_least("`seed`", self.seed, 0)
        _check_device(self.device)
        _int_at_least("`n_envs`", self.n_envs, 1)
        if not (isinstance(self.env_id, str) or callable(self.env_id)):
            raise InputError(
                f"`env_id`: expected an env id or an env factory (a callable returning a "
                f"gymnasium.Env), got {self.env_id!r}"
            )
        _int_at_least("`eval_episodes`", self.eval_episodes, 0)
        _int_at_least("`eval_budget`", self.eval_budget, 0)
        _int_at_least("`eval_every`", self.eval_every, 0)
        _int_at_least("`sim_eval_episodes`", self.sim_eval_episodes, 0)
        if self.sim_eval_lookup not in SIM_EVAL_LOOKUPS:
            raise InputError(
                f"`sim_eval_lookup`: expected one of {list(SIM_EVAL_LOOKUPS)}, got {self.sim_eval_lookup!r}"
            )
        if self.sim_eval_lookup != "same" and self.sim is None:
            raise InputError(
                f"`sim_eval_lookup` {self.sim_eval_lookup!r}: needs `sim` (an artifact) to evaluate in"
            )
        _int_at_least("`well_covered`", self.well_covered, 1)
        _int_at_least("`bc_epochs`", self.bc_epochs, 1)
        growth = self.refit_growth
        if not (isinstance(growth, int | float) and not isinstance(growth, bool)) or not (
            growth == 0 or 1.0 < growth < float("inf")
        ):
            raise InputError(
                f"`refit_growth`: expected 0 (never) or a finite factor > 1, got {growth!r}"
            )
        if not (isinstance(self.bc_top, int | float) and 0.0 < self.bc_top <= 1.0):
            raise InputError(f"`bc_top`: expected a fraction in (0, 1], got {self.bc_top!r}")
        if self.normalizer_update not in NORMALIZER_UPDATES:
            raise InputError(
                f"`normalizer_update`: expected one of {list(NORMALIZER_UPDATES)}, got {self.normalizer_update!r}"
            )
        schedule = parse_schedule(self.schedule_spec)
        if schedule.uses_sim and self.sim is None:
            raise InputError(
                f"`sim`: schedule {self.schedule!r} rehearses in a simulator, so `sim` (an artifact) is required"
            )
        if schedule.uses_sim and self.algo in OFF_POLICY:
            raise InputError(
                f"`schedule` {self.schedule!r}: {self.algo.upper()} rehearses through branched "
                "rollouts into its replay buffer (`rollouts`), not in simulated phases; give "
                "real phases only, e.g. `schedule` 'real:2048' (real steps between recompiles)"
            )
        if self.utd is not None and self.algo not in OFF_POLICY:
            raise InputError(
                f"`utd`: only for off-policy algorithms {list(OFF_POLICY)}, got `algo` {self.algo}"
            )
        for steps in schedule.real_phase_lengths():
            if steps % self.n_envs:
                raise InputError(
                    f"`schedule`: real phases of {steps} steps must be a multiple of `n_envs` {self.n_envs}, "
                    "so that the budget is spent exactly"
                )
        if self.real_budget % self.n_envs:
            raise InputError(
                f"`real_budget`: expected a multiple of `n_envs` {self.n_envs} (each vector step makes "
                f"{self.n_envs} real transitions), got {self.real_budget}"
            )
        if self.keep_best not in KEEP_BEST:
            raise InputError(
                f"`keep_best`: expected one of {list(KEEP_BEST)}, got {self.keep_best!r}"
            )
        if self.keep_best == "sim" and (self.sim is None or not self.sim_eval_episodes):
            raise InputError(
                "`keep_best` 'sim': needs `sim` (an artifact) and `sim_eval_episodes` > 0"
            )
        if self.keep_best == "real" and not (self.eval_episodes and self.eval_budget):
            raise InputError("`keep_best` 'real': needs `eval_episodes` > 0 and `eval_budget` > 0")
        if self.eval_episodes and not self.eval_budget:
            raise InputError(
                f"`eval_budget`: 0 leaves no real step for `eval_episodes` {self.eval_episodes}; "
                "give a budget of real evaluation steps, or `eval_episodes` 0"
            )
        if self.guard.on and self.sim is None:
            raise InputError(
                f"`guard` {self.guard.mode!r}: judges rehearsals, so it needs `sim` (an artifact)"
            )
        # What acts on the rollouts or on simulated rows in the gradient batches needs off-policy
        # rehearsal.
        needs = "`algo` sac or td3, `sim` (an artifact) and a rollout ratio > 0 (--rollout-ratio)"
        for on, what in (
            (self.guard.twin, "`guard` 'twin': a real-only twin beside off-policy rehearsal"),
            (
                self.rollouts.conservative,
                f"the conservative critic term {self.rollouts.conservative} "
                "(--rollout-conservative): acts on the simulated rows of the critic's batches, so it",
            ),
            (
                self.rollouts.actor == "real",
                "the actor at real states only (--rollout-actor real): takes the simulated "
                "rows out of the actor's batches, so it",
            ),
            *(
                (
                    getattr(self.rollouts, name) is not None,
                    f"the rollout cut {getattr(self.rollouts, name)} (--rollout-"
                    f"{name.replace('_', '-')}): ends branched rollouts, so it",
                )
                for name in ("max_uncertainty", "max_distance")
            ),
        ):
            if on and not self.rehearses_off_policy:
                raise InputError(f"{what} needs {needs}")
        if self.bc_init and self.sim is None and self.dataset is None:
            raise InputError("`bc_init`: needs past data, give `sim` (an artifact) or `dataset`")
        return self

    @property
    def rehearses_off_policy(self) -> bool:
        """Whether branched rollouts feed the replay buffer (off-policy, a simulator, ratio > 0)."""
        return self.algo in OFF_POLICY and self.sim is not None and self.rollouts.ratio > 0

    def best_by(self) -> str | None:
        """The evaluation that picks the kept policy (``keep_best`` resolved), or None."""
        if self.keep_best != "auto":
            return None if self.keep_best == "off" else self.keep_best
        # Real evaluations, where the run spends them, are already paid for and rank the
        # policies as the system does; a simulator can rank them wrongly (CartPole-v1's,
        # pessimistic, kept a policy of the first two real phases in 10 of 15 runs).
        if self.eval_episodes and self.eval_budget:
            return "real"
        return "sim" if self.sim is not None and self.sim_eval_episodes else None

    @property
    def evaluates(self) -> bool:
        """Whether the run evaluates at all (for real, or in its simulator)."""
        return bool(self.eval_episodes) or (self.sim is not None and bool(self.sim_eval_episodes))

    def to_dict(self) -> dict[str, Any]:
        """The config as plain JSON types (``sim_options`` as a dict of every option)."""
        data = dataclasses.asdict(dataclasses.replace(self, env_id=self.env_name))
        data["sim_options"] = option_values(self.sim_options)
        return json.loads(json.dumps(data))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Rebuild a config written by :meth:`to_dict` (unknown keys are refused).

        ``sim_options`` keys missing from an old config read as that run used them
        (:data:`_AS_WRITTEN_BEFORE`); so does a missing ``eval_budget``: real evaluation
        had no budget before it, so such a run reads with :data:`NO_EVAL_LIMIT`.

        Raises:
            InputError: a key that is not a field of this version's config.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise InputError(
                f"config.json: unknown fields {unknown} (written by another version of rehearsal?)"
            )
        if "eval_budget" not in data and data.get("eval_episodes"):
            data = {**data, "eval_budget": NO_EVAL_LIMIT}
        if "sim_options" in data:
            written = data["sim_options"] or {}
            data = {**data, "sim_options": _sim_options(written, base=_AS_WRITTEN_BEFORE)}
        return cls(**data)

    def save(self, path: Path) -> None:
        """Write the config as indented JSON (atomically)."""
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        """Read ``config.json`` from a run folder.

        Raises:
            InputError: a missing or unreadable file.
        """
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise InputError(
                f"{path}: no such file; is this a run folder made by `rehearsal train`?"
            ) from None
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        return cls.from_dict(data)


def _nested_options(name: str, cls: type, given: Any) -> Any:
    """A nested options field from what was given: an instance, a dict of its fields, None.

    Raises:
        OptionError: a bad or unknown option, named ``NAME.FIELD``.
        InputError: anything else.
    """
    if isinstance(given, cls):
        return given
    if given is None or isinstance(given, Mapping):
        try:
            return parse_options(cls, given or {})
        except OptionError as exc:
            raise exc.within(name) from None
    raise InputError(f"{name}: expected a {cls.__name__} or a dict of its fields, got {given!r}")


def auto_algo(
    sim: str | None, schedule: str | None = None, hyperparams: Mapping[str, Any] | None = None
) -> str:
    """The algorithm ``algo="auto"`` trains: ``"sac"`` when the artifact ``sim``'s actions
    are Box, else ``"ppo"``: Discrete actions, no simulator, or what only the on-policy
    algorithms take given (a ``schedule`` with simulated phases, a hyperparameter of
    :data:`ON_POLICY_HYPERPARAMS`).

    On Box actions real-only SAC was the best learner per real step, or level with the
    best, on five of the six envs measured; rehearsing PPO was ahead on Swimmer-v5
    (docs/benchmarks.md, "Which learner on Box actions"). SB3's SAC takes no Discrete
    actions. An artifact that cannot be read gives ``"ppo"``; the run
    refuses it by name when it loads it.
    """
    if sim is None:
        return "ppo"
    from rehearsal_data.data.spaces import space_from_dict
    from rehearsal_data.sim.artifact import read_manifest

    try:
        action_space = space_from_dict(read_manifest(Path(sim))["spaces"]["action"])
    except (InputError, OSError, KeyError, TypeError, ValueError):
        return "ppo"
    return algo_for(action_space, schedule, hyperparams)


def algo_for(
    action_space: Any, schedule: str | None = None, hyperparams: Mapping[str, Any] | None = None
) -> str:
    """:func:`auto_algo`'s rule for a rehearsing run on ``action_space``: ``"sac"`` on Box
    actions, unless ``schedule`` has simulated phases or ``hyperparams`` name one of
    :data:`ON_POLICY_HYPERPARAMS`; else ``"ppo"``."""
    from gymnasium import spaces

    if set(hyperparams or {}) & set(ON_POLICY_HYPERPARAMS):
        return "ppo"
    if schedule is not None:
        from rehearsal_data.train.schedules import parse_schedule

        try:
            if parse_schedule(schedule).uses_sim:
                return "ppo"
        except InputError:
            return "ppo"  # validate() refuses it by name
    return "sac" if isinstance(action_space, spaces.Box) else "ppo"


def sim_preset(algo: str) -> SimEnvConfig:
    """The simulator options a run of ``algo`` lays the given ones over: SAC and TD3 learn
    their critic from the simulated action's effect, so they step a lookup that responds
    to it (``SIM_PRESETS["offpolicy"]``); PPO and A2C ``SIM_PRESETS["default"]``."""
    return SIM_PRESETS["offpolicy" if algo in OFF_POLICY else "default"]


def _sim_options(given: Any, base: SimEnvConfig) -> SimEnvConfig:
    """``TrainConfig.sim_options`` from what was given: a config as it is, a dict over ``base``.

    Raises:
        OptionError: a bad or unknown option, named ``sim_options.NAME``.
    """
    if isinstance(given, SimEnvConfig):
        options = given
    elif given is None or isinstance(given, Mapping):
        try:
            options = parse_options(SimEnvConfig, given or {}, base=base)
        except OptionError as exc:
            raise exc.within("sim_options") from None
    else:
        raise InputError(
            f"sim_options: expected a SimEnvConfig or a dict of its fields, got {given!r}"
        )
    if options.start_states is not None:
        raise OptionError(
            "start_states",
            "filled in by the trainer (the states of the last real phase), got an array",
            SimEnvConfig,
            "sim_options.start_states",
        )
    return options


def _check_device(device: Any) -> None:
    """Refuse a ``device`` torch cannot name (``bogus``) before the run folder exists.

    ``cuda`` on a machine without one is no error: SB3 falls back to the CPU.
    """
    import torch

    ok = isinstance(device, str) and device == "auto"
    if isinstance(device, str) and not ok:
        try:
            torch.device(device)
            ok = True
        except (RuntimeError, TypeError, ValueError):
            pass
    if not ok:
        raise InputError(
            f"`device`: expected a torch device (cpu, cuda, cuda:1, mps, auto), got {device!r}"
        )


def _int_at_least(field: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{field}: expected an integer >= {minimum}, got {value!r}")
