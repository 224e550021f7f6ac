"""The rehearsal guard: its rule, its options, and the trainer rolling a rehearsal back."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC

from rehearsal_data.options import OptionError
from rehearsal_data.train import guard as guard_module
from rehearsal_data.train.guard import GuardConfig, RehearsalGuard, compare, worse
from rehearsal_data.train.run import RunFolder
from rehearsal_data.train.trainer import Trainer
from tests.train.trainer_helpers import make_sim, run_transitions, tiny_config

ROLLBACK = {"mode": "rollback", "min_episodes": 1}


def test_worse_asks_for_a_drop_beyond_the_margin_in_standard_errors() -> None:
    before = [100.0, 110.0, 90.0, 105.0, 95.0]  # mean 100, se ~3.2
    assert not worse([98.0, 99.0, 97.0, 101.0, 96.0], before, margin=1.0)
    assert worse([80.0, 82.0, 78.0, 81.0, 79.0], before, margin=1.0)
    assert not worse([80.0, 82.0, 78.0, 81.0, 79.0], before, margin=10.0)
    # No spread at all (CartPole's 500s): any drop counts, a tie does not.
    assert worse([499.0, 499.0], [500.0, 500.0], margin=1.0)
    assert not worse([500.0, 500.0], [500.0, 500.0], margin=1.0)
    assert worse([10.0], [20.0], margin=1.0)  # single episodes add no spread
    assert compare([120.0, 122.0, 118.0, 121.0, 119.0], before, margin=1.0) == 1
    assert compare([101.0, 99.0, 102.0, 98.0, 100.0], before, margin=1.0) == 0


def test_the_guard_rehearses_less_after_each_rollback_pauses_then_tries_again() -> None:
    g = RehearsalGuard(GuardConfig(mode="rollback", min_episodes=2, pause=2))
    assert g.judge([10.0, 11.0]) is None and g.reference == [10.0, 11.0]  # nothing pending
    scales = []
    for _ in range(3):
        g.begin()
        verdict = g.judge([1.0, 2.0])
        assert verdict is not None and not verdict.kept
        scales.append(verdict.scale)
    assert scales == [0.5, 0.25, 0.0]
    assert g.reference == [10.0, 11.0]  # the rolled-back rehearsals set no reference
    assert g.sim_steps(8192) == 0
    assert g.judge([9.0, 9.5]) is None and g.scale == 0.0  # paused: one real phase...
    assert g.judge([9.0, 9.5]) is None and g.scale == 0.25  # ...two: try the shortest again
    assert g.sim_steps(8192) == 2048
    g.begin()
    kept = g.judge([12.0, 12.2])  # a gain on the reference, the paused phases' returns
    assert kept is not None and (kept.kept, kept.outcome, kept.scale) == (True, "gain", 0.5)
    g.begin()
    assert g.judge([14.0, 14.1]).scale == 1.0  # type: ignore[union-attr]
    g.begin()
    flat = g.judge([14.1, 14.0])  # no gain: kept, but the next rehearsal is shorter
    assert flat is not None and (flat.kept, flat.outcome, flat.scale) == (True, "no gain", 0.5)
    assert g.reference == [14.1, 14.0]
    for _ in range(3):
        g.begin()
        g.judge([14.0, 14.1])
    assert g.scale == 0.25  # no gain shortens down to min_scale, never pauses
    assert (g.kept, g.rolled_back) == (6, 3)


def test_too_few_episodes_are_not_judged_and_state_round_trips() -> None:
    g = RehearsalGuard(GuardConfig(mode="rollback", min_episodes=3))
    g.begin()
    verdict = g.judge([1.0, 2.0])
    assert verdict is not None and verdict.kept and "not judged" in verdict.reason
    g.begin()
    copy = RehearsalGuard(g.config)
    copy.load_state_dict(g.state_dict())
    assert copy.state_dict() == g.state_dict() and copy.pending


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"mode": "on"}, "option mode: expected one of ['off', 'rollback'], got 'on'"),
        ({"shrink": 1.0}, "option shrink: expected a factor in (0, 1), got 1.0"),
        ({"min_scale": 0}, "option min_scale: expected a share in (0, 1], got 0"),
        ({"margin": -1}, "option margin: expected a number >= 0, got -1"),
        ({"min_episodes": 0}, "option min_episodes: expected an integer >= 1, got 0"),
    ],
)
def test_bad_guard_options_name_the_field(values, message) -> None:
    with pytest.raises(OptionError, match=__import__("re").escape(message)):
        GuardConfig(**values)


def _same_parameters(model, path, cls) -> bool:
    saved = cls.load(path).policy.state_dict()
    return all(torch.equal(v, saved[k]) for k, v in model.policy.state_dict().items())


@pytest.mark.parametrize("harmful", [True, False])
def test_ppo_rehearsals_judged_worse_are_rolled_back_and_shortened(
    tmp_path, monkeypatch, harmful
) -> None:
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(guard_module, "compare", lambda *_args, **_kw: -1 if harmful else 1)
    cfg = tiny_config(
        tmp_path / "run", sim=sim, schedule="real:200,sim:400", real_budget=600, guard=ROLLBACK
    )
    trainer = Trainer(cfg)
    summary = trainer.run()
    assert summary["real_steps"] == 600
    assert run_transitions(trainer.store.path, summary["run_id"]) == [200, 200, 200]
    rows = RunFolder(tmp_path / "run").read_metrics()
    phases = [r for r in rows if r["kind"] in ("real", "sim")]
    sim_steps = [int(r["phase_steps"]) for r in phases if r["kind"] == "sim"]
    verdicts = [r["guard"] for r in phases if r["kind"] == "real"]
    if harmful:
        assert sim_steps == [400, 200]  # half as long after the first rollback
        assert verdicts == ["", "rolled back", "rolled back"]
        assert summary["guard"] == {"kept": 0, "rolled_back": 2, "scale": 0.25}
        assert summary["sim_steps"] == 600
        # The policy is the one from before the last rehearsal, not the rehearsed one.
        guard_zip = RunFolder(tmp_path / "run").guard_path / "model.zip"
        assert _same_parameters(trainer.model, guard_zip, PPO)
    else:
        assert sim_steps == [400, 400]
        assert verdicts == ["", "gain", "gain"]
        assert summary["guard"]["kept"] == 2 and summary["guard"]["rolled_back"] == 0


def test_a_paused_guard_skips_simulated_phases(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(guard_module, "compare", lambda *_args, **_kw: -1)
    cfg = tiny_config(
        tmp_path / "run",
        sim=sim,
        schedule="real:200,sim:400",
        real_budget=1000,
        guard={**ROLLBACK, "min_scale": 0.5, "pause": 1},
    )
    summary = Trainer(cfg).run()
    assert summary["real_steps"] == 1000
    rows = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] != "eval"]
    # Rolled back after sim 400 (next at 0.5) and after sim 200 (0.25 < min_scale: pause
    # for one real phase), then tried again at 0.5.
    assert [(r["kind"], int(r["phase_steps"])) for r in rows] == [
        ("real", 200), ("sim", 400), ("real", 200), ("sim", 200), ("real", 200),
        ("real", 200), ("sim", 200), ("real", 200),
    ]  # fmt: skip


def test_sac_keeps_its_real_replay_when_a_rehearsal_is_rolled_back(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(guard_module, "compare", lambda *_args, **_kw: -1)
    cfg = tiny_config(
        tmp_path / "run",
        sim=sim,
        algo="sac",
        schedule="real:200",
        real_budget=600,
        hyperparams={"learning_starts": 50, "batch_size": 32},
        rollouts={"every": 50, "count": 32, "horizon": "2", "ratio": 0.5},
        guard=ROLLBACK,
    )
    trainer = Trainer(cfg)
    summary = trainer.run()
    assert summary["real_steps"] == 600
    buffer = trainer.model.replay_buffer
    assert buffer.pos == 600  # every real transition stays in the replay
    # Phase 0 sets the reference; phases 1 and 2 are rolled back: the batches' simulated
    # share goes 0.5, 0.5, then 0.25, and the next would be at 0.125 of the batch.
    assert buffer.sim_ratio == pytest.approx(0.25)
    assert summary["guard"] == {"kept": 1, "rolled_back": 2, "scale": 0.25}
    rows = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] == "real"]
    assert [r["guard"] for r in rows] == ["not judged", "rolled back", "rolled back"]
    guard_zip = RunFolder(tmp_path / "run").guard_path / "model.zip"
    assert _same_parameters(trainer.model, guard_zip, SAC)
    assert np.isclose(trainer.model.log_ent_coef.item(), SAC.load(guard_zip).log_ent_coef.item())
