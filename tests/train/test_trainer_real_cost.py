"""The trainer's real cost: one real env per run, every real step counted, evaluation
opt-in and within its budget, and progress reported in simulated phases too."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.train.run import RunFolder
from rehearsal_data.train.trainer import Trainer, train
from tests.train.trainer_helpers import make_sim, run_transitions, tiny_config


class CountingPendulum:
    """An env factory that counts the instances it made, closed, and steps taken.

    ``fail_at``: the step (over all instances) at which an instance raises.
    """

    def __init__(self, fail_at: int | None = None) -> None:
        self.made = 0
        self.closed = 0
        self.steps = 0
        self.fail_at = fail_at

    def __call__(self) -> gym.Env[Any, Any]:
        self.made += 1
        return _Counted(gym.make("Pendulum-v1"), self)


class _Counted(gym.Wrapper[Any, Any, Any, Any]):
    def __init__(self, env: gym.Env[Any, Any], counts: CountingPendulum) -> None:
        super().__init__(env)
        self.counts = counts

    def step(self, action: Any) -> Any:
        self.counts.steps += 1
        if self.counts.fail_at is not None and self.counts.steps >= self.counts.fail_at:
            raise RuntimeError("the rig lost power")
        return super().step(action)

    def close(self) -> None:
        self.counts.closed += 1
        super().close()


def test_one_real_env_for_the_run_reused_by_evaluation_and_closed(tmp_path: Path) -> None:
    data, sim = make_sim(tmp_path)
    before = TransitionStore.open(data).count()[0]
    factory = CountingPendulum()
    cfg = tiny_config(
        tmp_path / "run", env_id=factory, sim=sim, real_budget=400, schedule="real:200,sim:128"
    )
    summary = train(cfg)
    assert factory.made == 1 and factory.closed == 1  # no probe, no placeholder, no eval env
    # Three real evaluations of one episode (at 0, 200 and 400 real steps) on that instance,
    # none of them recorded: the dataset grew by the training steps only.
    assert summary["eval_steps"] == 3 * 200 and summary["real_steps"] == 400
    assert factory.steps == 400 + 600
    assert TransitionStore.open(data).count()[0] == before + 400
    assert run_transitions(data, summary["run_id"]) == [200, 200]
    # The factory is recorded by name, in config.json and as the dataset's env.
    name = f"{__name__}:CountingPendulum"
    assert json.loads((tmp_path / "run" / "config.json").read_text())["env_id"] == name
    assert summary["real_cost"] == {
        "train_steps": 400, "eval_steps": 600, "total_steps": 1000,
        "train_budget": 400, "eval_budget": 10_000,
    }  # fmt: skip


def test_an_evaluation_between_phases_leaves_the_cut_episode_recorded_whole(
    tmp_path: Path,
) -> None:
    # Phases of 300 steps cut Pendulum's 200-step episodes; the evaluation after a phase
    # resets the same instance, which must not touch what the phase recorded.
    factory = CountingPendulum()
    cfg = tiny_config(tmp_path / "run", env_id=factory, real_budget=600, schedule="real-only:300")
    summary = train(cfg)
    assert factory.made == 1 and factory.closed == 1
    rows = TransitionStore.open(tmp_path / "run" / "real-data").read_numpy(
        columns=["source", "step", "truncated", "episode_id"]
    )
    assert len(rows["step"]) == 600
    for phase in (0, 1):
        mine = rows["source"] == f"train:{summary['run_id']}:{phase}"
        steps = rows["step"][mine]
        # 0..199 (time limit), then 0..99 cut by the phase's end and marked truncated.
        assert list(steps) == [*range(200), *range(100)]
        assert rows["truncated"][mine].sum() == 2


def test_a_fresh_env_per_evaluation_when_asked(tmp_path: Path) -> None:
    factory = CountingPendulum()
    cfg = tiny_config(
        tmp_path / "run", env_id=factory, real_budget=400, schedule="real-only:200",
        separate_eval_env=True,
    )  # fmt: skip
    train(cfg)
    assert factory.made == 1 + 3 and factory.closed == 1 + 3


def test_the_real_env_is_closed_when_training_raises(tmp_path: Path) -> None:
    factory = CountingPendulum(fail_at=150)
    cfg = tiny_config(
        tmp_path / "run", env_id=factory, real_budget=400, schedule="real-only:200",
        eval_episodes=0,
    )  # fmt: skip
    with pytest.raises(RuntimeError, match="the rig lost power"):
        train(cfg)
    assert factory.made == 1 and factory.closed == 1


def test_a_factory_that_makes_no_env_is_bad_input(tmp_path: Path) -> None:
    from rehearsal_data.errors import InputError

    cfg = tiny_config(tmp_path / "run", env_id=lambda: "Pendulum-v1")
    with pytest.raises(InputError, match=r"the factory returned a str, not a gymnasium\.Env"):
        train(cfg)
    assert not (tmp_path / "run" / "config.json").exists()


def test_resuming_a_run_of_an_env_factory_takes_the_factory_again(tmp_path: Path) -> None:
    factory = CountingPendulum()
    cfg = tiny_config(tmp_path / "run", env_id=factory, real_budget=200, schedule="real-only:200")
    train(cfg)
    again = Trainer(cfg, resume=True)
    assert again.config.env_id is factory
    assert again.run()["real_steps"] == 200  # finished: nothing more is recorded
    assert factory.made == 2 and factory.closed == 2


def test_with_a_simulator_the_default_spends_no_real_evaluation_step(tmp_path: Path) -> None:
    _data, sim = make_sim(tmp_path)
    factory = CountingPendulum()
    cfg = tiny_config(
        tmp_path / "run", env_id=factory, sim=sim, real_budget=400, schedule="real:200,sim:128",
        eval_episodes=None, eval_budget=None, keep_best="sim", sim_eval_episodes=2,
    )  # fmt: skip
    assert cfg.eval_episodes == 0 and cfg.eval_budget == 0
    summary = train(cfg)
    assert factory.steps == 400  # every real step a recorded training step
    assert summary["eval_steps"] == 0 and summary["real_cost"]["total_steps"] == 400
    assert summary["sim_cost"]["eval_steps"] == summary["sim_eval_steps"] > 0
    assert summary["sim_eval"]["episodes"] == 2
    assert summary["best"]["by"] == "sim" and summary["best"]["eval_return"] is None
    assert (tmp_path / "run" / "best" / "model.zip").is_file()
    evals = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] == "eval"]
    assert [int(r["real_steps"]) for r in evals] == [0, 200, 400]
    assert all(r["eval_return"] == "" and r["sim_eval_return"] != "" for r in evals)
    assert int(evals[-1]["sim_eval_steps"]) == summary["sim_eval_steps"]
    assert summary["learning_curve"] is not None and Path(summary["learning_curve"]).is_file()


def test_real_evaluation_stays_within_its_budget_and_keeps_the_final_one(tmp_path: Path) -> None:
    factory = CountingPendulum()
    # Two 200-step episodes an evaluation. The first (at 0 real steps) costs 400 of 1000;
    # the ones at 200 and 400 would leave less than two like it, so they are skipped and
    # the final evaluation (at 600) still runs whole.
    cfg = tiny_config(
        tmp_path / "run", env_id=factory, real_budget=600, schedule="real-only:200",
        eval_episodes=2, eval_budget=1000,
    )  # fmt: skip
    summary = train(cfg)
    evals = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] == "eval"]
    assert [int(r["real_steps"]) for r in evals] == [0, 600]
    assert summary["eval_steps"] == 800 <= cfg.eval_budget
    assert summary["eval"]["episodes"] == 2
    assert factory.steps == 600 + 800


def test_a_budget_that_cannot_pay_for_an_episode_starts_none(tmp_path: Path) -> None:
    factory = CountingPendulum()
    cfg = tiny_config(
        tmp_path / "run", env_id=factory, real_budget=200, schedule="real-only:200",
        eval_episodes=3, eval_budget=500,
    )  # fmt: skip
    summary = train(cfg)
    # At 0: two episodes fit (400), the third is not started; at the end 100 are left.
    assert summary["eval_steps"] == 400 and factory.steps == 200 + 400
    assert summary["eval"]["episodes"] == 2


def test_progress_moves_in_simulated_phases(tmp_path: Path) -> None:
    _data, sim = make_sim(tmp_path)
    real_calls: list[int] = []
    sim_calls: list[tuple[int, float | None]] = []
    cfg = tiny_config(
        tmp_path / "run", sim=sim, real_budget=400, schedule="real:200,sim:600",
        sim_options={"horizon": 50},
    )  # fmt: skip
    summary = train(
        cfg,
        on_real_steps=real_calls.append,
        on_sim_steps=lambda n, ret: sim_calls.append((n, ret)),
    )
    assert sum(real_calls) == summary["real_steps"] == 400
    assert sum(n for n, _ in sim_calls) == summary["sim_steps"] == 1200
    assert len(sim_calls) >= 4  # several calls a phase, not one at its end
    # 50-step simulated episodes end within a phase: the display shows their return.
    returns = [r for _, r in sim_calls if r is not None]
    assert returns and all(isinstance(r, float) for r in returns)


def test_progress_moves_during_off_policy_rollouts(tmp_path: Path) -> None:
    _data, sim = make_sim(tmp_path)
    sim_calls: list[int] = []
    cfg = tiny_config(
        tmp_path / "run", sim=sim, algo="sac", real_budget=100, schedule="real:100",
        hyperparams={"learning_starts": 50, "batch_size": 32},
        rollouts={"every": 50, "count": 20, "horizon": "5", "ratio": 0.5}, eval_episodes=0,
        sim_eval_episodes=0, keep_best="off",
    )  # fmt: skip
    summary = train(cfg, on_sim_steps=lambda n, _ret: sim_calls.append(n))
    assert sim_calls and sum(sim_calls) == summary["sim_steps"] > 0
