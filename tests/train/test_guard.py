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


def test_counterfactual_probes_set_the_length_by_the_gains_of_both_kinds() -> None:
    g = RehearsalGuard(GuardConfig(mode="counterfactual", min_episodes=2, probe=2, window=2))
    assert g.judge([10.0, 10.0]) is None  # the first phase: a reference, no gain
    kinds = []
    # Rehearsed cycles gain 1, unrehearsed ones 10: rehearsing is a cost.
    for returns in ([11.0, 11.0], [21.0, 21.0], [22.0, 22.0], [32.0, 32.0]):
        assert g.rehearses() != g.probing
        if g.rehearses():
            g.begin()
        verdict = g.judge(returns)
        assert verdict is not None and verdict.kept
        kinds.append((verdict.outcome, verdict.scale))
    assert kinds == [("gain", 1.0), ("probe", 1.0), ("gain", 1.0), ("probe", 0.5)]
    assert (g.rehearsed_gains, g.unrehearsed_gains) == ([1.0, 1.0], [10.0, 10.0])
    assert "mean gain rehearsed 1 (n=2), unrehearsed 10 (n=2)" in verdict.reason
    g.begin()
    assert g.judge([33.0, 33.0]).scale == 0.25  # type: ignore[union-attr]
    # Unlike the rollback mode, a rehearsal that gains less than probes do shortens down
    # to a pause; the paused phases' gains count as unrehearsed ones.
    assert g.probing
    assert g.judge([43.0, 43.0]).outcome == "probe"  # type: ignore[union-attr]
    assert g.scale == 0.0 and not g.rehearses() and g.sim_steps(8192) == 0
    for returns in ([44.0, 44.0], [45.0, 45.0]):
        assert g.judge(returns) is None
    assert g.unrehearsed_gains == [1.0, 1.0] and g.scale == 0.25  # tried again
    # Now rehearsed cycles gain more (20 against 1): a tie while the window still holds
    # the old gain of 1, then longer again.
    g.begin()
    assert g.judge([65.0, 65.0]).scale == 0.25  # type: ignore[union-attr]
    assert g.judge([66.0, 66.0]).outcome == "probe"  # type: ignore[union-attr]
    g.begin()
    assert g.judge([86.0, 86.0]).scale == 0.5  # type: ignore[union-attr]
    assert (g.rehearsed_gains, g.unrehearsed_gains) == ([20.0, 20.0], [1.0, 1.0])
    copy = RehearsalGuard(g.config)
    copy.load_state_dict(g.state_dict())
    assert copy.state_dict() == g.state_dict()
    old = {k: v for k, v in g.state_dict().items() if "gain" not in k and k != "since_probe"}
    copy.load_state_dict(old)  # a checkpoint from before the counterfactual mode
    assert copy.rehearsed_gains == [] and copy.since_probe == 0


def test_a_rolled_back_rehearsal_counts_its_loss_as_a_rehearsed_gain() -> None:
    g = RehearsalGuard(GuardConfig(mode="counterfactual", min_episodes=2, probe=3))
    g.judge([10.0, 10.0])
    g.begin()
    verdict = g.judge([5.0, 5.0])
    assert verdict is not None and not verdict.kept and verdict.scale == 0.5
    assert g.rehearsed_gains == [-5.0] and g.reference == [10.0, 10.0]
    assert RehearsalGuard(GuardConfig(mode="rollback")).probing is False


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (
            {"mode": "on"},
            "option mode: expected one of ['off', 'rollback', 'counterfactual', 'twin'], got 'on'",
        ),
        ({"probe": 1}, "option probe: expected an integer >= 2, got 1"),
        ({"window": 1.5}, "option window: expected an integer >= 2, got 1.5"),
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
        assert summary["guard"] == {"kept": 0, "rolled_back": 2, "scale": 0.25, "probes": 0}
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


def _sac_config(tmp_path, sim, guard):
    """SAC rehearsing in 3 real phases of 200 steps, rollouts every 50, half of each batch."""
    return tiny_config(
        tmp_path / "run",
        sim=sim,
        algo="sac",
        schedule="real:200",
        real_budget=600,
        hyperparams={"learning_starts": 50, "batch_size": 32},
        rollouts={"every": 50, "count": 32, "horizon": "2", "ratio": 0.5},
        guard=guard,
    )


def test_sac_keeps_its_real_replay_when_a_rehearsal_is_rolled_back(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(guard_module, "compare", lambda *_args, **_kw: -1)
    trainer = Trainer(_sac_config(tmp_path, sim, ROLLBACK))
    summary = trainer.run()
    assert summary["real_steps"] == 600
    buffer = trainer.model.replay_buffer
    assert buffer.pos == 600  # every real transition stays in the replay
    # Phase 0 sets the reference; phases 1 and 2 are rolled back: the batches' simulated
    # share goes 0.5, 0.5, then 0.25, and the next would be at 0.125 of the batch.
    assert buffer.sim_ratio == pytest.approx(0.25)
    assert summary["guard"] == {"kept": 1, "rolled_back": 2, "scale": 0.25, "probes": 0}
    rows = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] == "real"]
    assert [r["guard"] for r in rows] == ["not judged", "rolled back", "rolled back"]
    guard_zip = RunFolder(tmp_path / "run").guard_path / "model.zip"
    assert _same_parameters(trainer.model, guard_zip, SAC)
    assert np.isclose(trainer.model.log_ent_coef.item(), SAC.load(guard_zip).log_ent_coef.item())


COUNTERFACTUAL = {"mode": "counterfactual", "min_episodes": 1, "probe": 2}


def test_ppo_probes_skip_every_other_rehearsal(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(guard_module, "compare", lambda *_args, **_kw: 0)  # all ties
    cfg = tiny_config(
        tmp_path / "run",
        sim=sim,
        schedule="real:200,sim:400",
        real_budget=1000,
        guard=COUNTERFACTUAL,
    )
    trainer = Trainer(cfg)
    summary = trainer.run()
    assert summary["real_steps"] == 1000 and summary["sim_steps"] == 800
    assert run_transitions(trainer.store.path, summary["run_id"]) == [200] * 5
    rows = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] != "eval"]
    assert [(r["kind"], int(r["phase_steps"]), r["guard"]) for r in rows] == [
        ("real", 200, ""), ("sim", 400, ""), ("real", 200, "no gain"),
        ("real", 200, "probe"), ("sim", 400, ""), ("real", 200, "no gain"),
        ("real", 200, "probe"),
    ]  # fmt: skip
    g = trainer.guard
    assert g is not None and len(g.rehearsed_gains) == 2 and len(g.unrehearsed_gains) == 2
    assert summary["guard"] == {"kept": 2, "rolled_back": 0, "scale": 1.0, "probes": 2}


def test_a_sac_probe_phase_learns_from_real_transitions_only(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(guard_module, "compare", lambda *_args, **_kw: 0)
    trainer = Trainer(_sac_config(tmp_path, sim, COUNTERFACTUAL))
    summary = trainer.run()
    assert summary["real_steps"] == 600
    rows = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] == "real"]
    # Phase 0 rehearses (no reference to judge it by), phase 1 is the probe, 2 rehearses.
    assert [r["guard"] for r in rows] == ["not judged", "probe", "no gain"]
    rollouts = [int(r["rollout_transitions"] or 0) for r in rows]
    assert rollouts[0] > 0 and rollouts[1] == 0 and rollouts[2] > 0
