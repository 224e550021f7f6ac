"""What steps off-policy rehearsal's branched rollouts: a perfect simulator, or a learned model.

Off-policy rehearsal's rollouts step the compiled simulator. This runs the same training
run, with the same config, prior data and starting artifact, but each rollout step is
answered by another source (``--source``; ``--reward-from`` takes the rewards from
another one, :class:`Mixed`, to read off which half of a model's answer harms):

- ``compiled``: the run's own simulator (with ``--reward-from``, the other half).

- ``real``: the **real env** put in the rollout's state (``env.unwrapped.set_state``, as
  ``offpolicy_diagnose.py`` does): the rollouts carry no model error at all, what a
  perfect simulator would give. If these runs do not beat real-only SAC, no simulator of
  the data would (at this mix, horizon and UTD); the gap to the compiled simulator's runs
  is what model error costs. For an env whose state is readable from its observation:
  ``qpos[1:], qvel`` (Hopper, Walker2d, HalfCheetah) or Reacher
  (``offpolicy_diagnose.put_in_state``).
- ``ensemble``: the MBPO-style ensemble of ``learned_model.py``, fitted on each artifact
  the run compiles (warm-started from the last fit), its answers clipped to the range of
  the run's ``k`` nearest stored answers; the step's row is the nearest stored one.
  ``--member random`` draws one member per step (MBPO); ``--stop-quantile Q`` ends a
  rollout where the members disagree more than on the fit's held-out quantile Q
  (:class:`SpreadStop`); ``--first-epochs``/``--warm-epochs``/``--patience`` set the fits' lengths.

It is a measurement, not a feature (a user's system cannot be reset into a chosen state,
and the ensemble lost in training), and it spends no real step of the run's budget: the
budget, the recording, the evaluations (in the run's own simulator) and the recompiles
are the trainer's own and unchanged; only the transitions in the simulated half of the
batches come from the source.

Run (a bench sweep's prior data and first artifact for the seed, the bench's keys)::

    .venv/bin/python benchmarks/rollout_sources.py --source real --env Reacher-v5 --seed 0 \\
        --data bench/box-defaults/data/Reacher-v5/seed0 \\
        --sim bench/box-defaults/runs/Reacher-v5/sac-rehearse/seed0/sim0 \\
        --grid benchmarks/grids/box-defaults.toml --config sac-rehearse \\
        --out bench/oracle/Reacher-v5/sac-rehearse-oracle/seed0
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tomllib  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learned_model import FIRST_EPOCHS, WARM_EPOCHS, EnsemblePredictor, ensemble_dynamics  # noqa: E402
from offpolicy_diagnose import put_in_state  # noqa: E402

from rehearsal_data.sim.dynamics import END_REASONS  # noqa: E402
from rehearsal_data.train.presets import config_from_keys  # noqa: E402
from rehearsal_data.train.rollouts import Rollouts  # noqa: E402
from rehearsal_data.train.sweep import BENCH_EVAL_BUDGET_FACTOR, BENCH_EVAL_EPISODES  # noqa: E402
from rehearsal_data.train.trainer import Trainer  # noqa: E402

_TERMINATED = END_REASONS.index("terminated")
_DEAD_END = END_REASONS.index("dead_end")


@dataclass
class _Step:
    """The fields of a ``StepBatch`` that ``Rollouts.run`` reads."""

    next_obs: np.ndarray
    next_cells: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    end_reason: np.ndarray
    stitch_distance: np.ndarray
    uncertainty: np.ndarray
    steps: np.ndarray


class RealDynamics:
    """``SimDynamics.step``'s interface, answered by the real env set to each state."""

    random_steps = False

    def __init__(self, env_id: str) -> None:
        self.env = gym.make(env_id)
        self.env.reset(seed=0)
        self.steps_taken = 0
        #: The largest gap between a state's observation and the one the env shows once
        #: set to it (float32 replay rows: about 1e-6, at most about 1e-3 on Reacher).
        self.max_gap = 0.0

    def step(
        self,
        cells: np.ndarray,
        obs: np.ndarray,
        steps: np.ndarray,
        actions: np.ndarray,
        uniforms: np.ndarray,
    ) -> _Step:
        n = len(obs)
        next_obs = np.empty_like(obs)
        reward = np.empty(n)
        terminated = np.zeros(n, dtype=bool)
        for i in range(n):
            put_in_state(self.env, obs[i])
            gap = float(np.abs(self.env.unwrapped._get_obs() - obs[i]).max())
            self.max_gap = max(self.max_gap, gap)
            nxt, r, term, _, _ = self.env.unwrapped.step(actions[i])
            next_obs[i], reward[i], terminated[i] = nxt, r, term
        self.steps_taken += n
        end = np.where(terminated, _TERMINATED, 0).astype(np.int8)
        # The real env steps from the state itself: no stitch, no uncertainty.
        return _Step(next_obs, cells, reward, terminated, end, np.zeros(n), np.zeros(n), steps + 1)


class SpreadStop:
    """``SimDynamics.step``'s interface: the wrapped dynamics' step, its uncertainty the
    ensemble's disagreement (``EnsemblePredictor.last_uncertainty``), so that the run's
    ``max_uncertainty`` ends rollouts where the members disagree."""

    def __init__(self, dynamics: Any, predictor: EnsemblePredictor) -> None:
        self.dynamics, self.predictor = dynamics, predictor
        self.random_steps = dynamics.random_steps

    def step(self, *args: np.ndarray) -> Any:
        batch = self.dynamics.step(*args)
        return replace(batch, uncertainty=self.predictor.last_uncertainty)


class Mixed:
    """``SimDynamics.step``'s interface: the next state (observation, termination, how a
    rollout ends) from one source's step, the reward from another's, both stepped on
    the same states and actions. Which half of a model's answer harms the learner is
    then read off the runs (``--reward-from``).

    Args:
        state, reward: the two sources' dynamics.
        tables: the artifact's tables; with ``state_is_real``, the next observation's
            cell is assigned from them, and a rollout ends where that cell holds no
            stored transition (the other source cannot step from there).
        uncertainty_from: ``"state"`` or ``"reward"``, the source whose uncertainty the
            step reports (the ensemble's, for ``--stop-quantile``).
    """

    def __init__(
        self,
        state: Any,
        reward: Any,
        tables: Any,
        state_is_real: bool,
        uncertainty_from: str = "state",
    ) -> None:
        self.state, self.reward, self.tables = state, reward, tables
        self.state_is_real = state_is_real
        self.uncertainty_from = uncertainty_from
        self.random_steps = state.random_steps or reward.random_steps

    def step(self, *args: np.ndarray) -> Any:
        moved, paid = self.state.step(*args), self.reward.step(*args)
        u = (moved if self.uncertainty_from == "state" else paid).uncertainty
        if not self.state_is_real:
            return replace(moved, reward=paid.reward, uncertainty=u)
        cells = self.tables.assign_cells(moved.next_obs)
        empty = self.tables.counts[cells] == 0
        reason = np.where(empty & (moved.end_reason == 0), _DEAD_END, moved.end_reason)
        return replace(
            moved,
            next_cells=cells,
            end_reason=reason.astype(np.int8),
            reward=paid.reward,
            uncertainty=u,
        )


class SourcedTrainer(Trainer):
    """The trainer, its branched rollouts stepped by ``source`` (``"compiled"``: the run's
    own simulator, ``"ensemble"``: :class:`EnsemblePredictor` answering in the run's
    simulator options, ``"real"``: :class:`RealDynamics`), their rewards taken from
    ``reward_from`` (None: the source). ``ensemble`` holds :class:`EnsemblePredictor`'s
    ``member``, ``stop_quantile`` and epochs; the evaluations in the simulator are the
    run's own."""

    def __init__(
        self,
        *args: Any,
        source: str,
        reward_from: str | None = None,
        ensemble: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.source, self.reward_from = source, reward_from or source
        self.ensemble = ensemble or {}
        uses = {self.source, self.reward_from}
        self.oracle = RealDynamics(str(self.config.env_id)) if "real" in uses else None
        #: Each artifact's ensemble fit: epochs run, seconds, mean held-out error, rows.
        self.fits: list[dict[str, Any]] = []

    def _rollout_maker(self) -> Rollouts:
        made = self._rollouts is None
        rollouts = super()._rollout_maker()
        if made:
            made_by = {"compiled": rollouts.dynamics, "real": self.oracle}
            if "ensemble" in (self.source, self.reward_from):
                made_by["ensemble"] = self._ensemble(rollouts)
            state, reward = made_by[self.source], made_by[self.reward_from]
            if self.source == self.reward_from:
                rollouts.dynamics = state  # type: ignore[assignment]
            else:
                stop = self.ensemble.get("stop_quantile") is not None
                rollouts.dynamics = Mixed(  # type: ignore[assignment]
                    state, reward, rollouts.tables, self.source == "real",
                    "reward" if stop and self.reward_from == "ensemble" else "state",
                )  # fmt: skip
        return rollouts

    def _ensemble(self, rollouts: Rollouts) -> Any:
        """A delta simulator over the rollouts' tables, the ensemble answering its steps."""
        dynamics = ensemble_dynamics(
            rollouts.tables, rollouts.dynamics.config, seed=self.config.seed, **self.ensemble
        )
        predictor: Any = dynamics.interpolator
        report = predictor.model.report
        self.fits.append(
            {
                "epochs": report.epochs,
                "seconds": round(report.seconds, 2),
                "holdout_mse": float(np.mean(report.holdout_mse)),
                "transitions": report.train_transitions + report.holdout_transitions,
            }
        )
        if predictor.stop_scale is not None:
            return SpreadStop(dynamics, predictor)
        return dynamics

    def summary_extra(self) -> dict[str, Any]:
        extra: dict[str, Any] = {"reward_from": self.reward_from}
        if self.oracle is not None:
            extra["real_env_rollout_steps"] = self.oracle.steps_taken
            extra["max_state_gap"] = self.oracle.max_gap
        if "ensemble" in (self.source, self.reward_from):
            extra.update(self.ensemble, fits=self.fits)
        return extra


#: Where a rollout step's next state or reward can come from (``--source``, ``--reward-from``).
SOURCES = ("compiled", "ensemble", "real")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--source", choices=SOURCES, required=True, help="what steps the rollouts")
    parser.add_argument(
        "--reward-from",
        choices=SOURCES,
        default=None,
        help="their rewards' source (default: --source)",
    )
    parser.add_argument("--env", required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--data", type=Path, required=True, help="the seed's prior dataset")
    parser.add_argument("--sim", type=Path, required=True, help="the artifact compiled from it")
    parser.add_argument("--grid", type=Path, required=True, help="the grid of the config")
    parser.add_argument("--config", required=True, help="the grid's config to run")
    parser.add_argument("--out", type=Path, required=True)
    ensemble = parser.add_argument_group("the ensemble (learned_model.EnsemblePredictor)")
    ensemble.add_argument("--member", choices=("mean", "random"), default="mean")
    ensemble.add_argument(
        "--stop-quantile",
        type=float,
        default=None,
        help="end rollouts where the members disagree more than on this share of the "
        "fit's held-out transitions (sets max_uncertainty to 1)",
    )
    ensemble.add_argument("--first-epochs", type=int, default=FIRST_EPOCHS)
    ensemble.add_argument("--warm-epochs", type=int, default=WARM_EPOCHS)
    ensemble.add_argument("--patience", type=int, default=5, help="of each fit's early stop")
    args = parser.parse_args()
    grid = tomllib.loads(args.grid.read_text())
    budget = int(grid["envs"][args.env]["real_budget"])
    keys: dict[str, Any] = {  # as the bench runs it (sweep.run_keys)
        "eval_episodes": BENCH_EVAL_EPISODES,
        "eval_budget": BENCH_EVAL_BUDGET_FACTOR * budget,
        **grid["configs"][args.config],
    }
    ensemble = {
        "member": args.member,
        "stop_quantile": args.stop_quantile,
        "first_epochs": args.first_epochs,
        "warm_epochs": args.warm_epochs,
        "patience": args.patience,
    }
    if args.stop_quantile is not None:
        if "ensemble" not in (args.source, args.reward_from):
            parser.error("--stop-quantile: the rollouts use no ensemble")
        if not 0.0 < args.stop_quantile < 1.0:
            parser.error(f"--stop-quantile: expected a share in (0, 1), got {args.stop_quantile}")
        keys["rollout_max_uncertainty"] = 1.0
    if args.out.exists():
        parser.error(f"--out {args.out}: exists; choose a new folder")
    args.out.mkdir(parents=True)
    shutil.copytree(args.data, args.out / "data")
    shutil.copytree(args.sim, args.out / "sim0")
    config = config_from_keys(
        keys,
        out=str(args.out / "run"),
        env_id=args.env,
        dataset=str(args.out / "data"),
        sim=str(args.out / "sim0"),
        real_budget=budget,
        seed=args.seed,
    )
    trainer = SourcedTrainer(
        config,
        log=lambda line: print(line, file=sys.stderr, flush=True),
        source=args.source,
        reward_from=args.reward_from,
        ensemble=ensemble,
    )
    summary = trainer.run()
    summary["rollout_source"] = {
        "source": args.source,
        **trainer.summary_extra(),
        "command": " ".join(["benchmarks/rollout_sources.py", *sys.argv[1:]]),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    print(json.dumps({k: summary[k] for k in ("real_steps", "eval", "sim_steps")}, default=str))


if __name__ == "__main__":
    main()
