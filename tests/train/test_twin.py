"""--guard-mode twin: a real-only twin beside off-policy rehearsal (rehearsal_data.train.twin)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rehearsal_data.errors import InputError
from rehearsal_data.train import twin as twin_module
from rehearsal_data.train.guard import GuardConfig
from rehearsal_data.train.replay import MixedReplayBuffer
from rehearsal_data.train.run import RunFolder
from rehearsal_data.train.trainer import Trainer
from rehearsal_data.train.twin import TWIN_FILE, RealOnlyReplay, TwinJudge
from tests.train.trainer_helpers import make_sim, run_transitions, tiny_config


def _buffer() -> MixedReplayBuffer:
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    buffer = MixedReplayBuffer(64, box, box, device="cpu", sim_ratio=0.5, sim_size=64)
    n = 32
    obs = np.zeros((n, 2), np.float32)
    buffer.simulated.extend(obs, obs, obs, np.full(n, -7.0), np.zeros(n, bool))
    return buffer


def test_the_real_only_view_samples_real_transitions_and_adds_to_the_shared_storage() -> None:
    buffer = _buffer()
    view = RealOnlyReplay(buffer)
    for i in range(10):  # through the view, as SB3 stores what the acting twin does
        o = np.full((1, 2), i, np.float32)
        view.add(o, o, o * 0, np.array([float(i)]), np.array([False]), [{}])
    assert buffer.pos == 10 and view.pos == 10 and view.size() == 10
    rewards = view.sample(256).rewards.numpy().ravel()
    assert set(rewards) <= set(range(10)) and -7.0 not in rewards
    mixed = buffer.sample(256).rewards.numpy().ravel()
    assert (mixed == -7.0).sum() == 128  # the learner's batches still mix at its ratio


def test_the_judge_probes_every_nth_phase_and_judges_it_by_the_phases_around_it(
    monkeypatch,
) -> None:
    judge = TwinJudge(GuardConfig(mode="twin", probe=3, min_episodes=2))
    seen: list[tuple[list[float], list[float]]] = []

    def spy(after, before, _margin):
        seen.append((list(after), list(before)))
        return 1

    monkeypatch.setattr(twin_module, "compare", spy)
    acted, verdicts = [], []
    for phase in range(7):
        acted.append(judge.probing)
        verdict = judge.judge([float(phase), float(phase)])
        verdicts.append(verdict and verdict.outcome)
    # Learner, learner, twin, then judged after the learner's next phase; then every third.
    assert acted == [False, False, True, False, False, True, False]
    assert verdicts == [None, None, None, "twin ahead", None, None, "twin ahead"]
    # The probe's returns against the learner's phases before and after it, pooled.
    assert seen[0] == ([2.0, 2.0], [1.0, 1.0, 3.0, 3.0])
    assert seen[1] == ([5.0, 5.0], [4.0, 4.0, 6.0, 6.0])
    again = TwinJudge(judge.config)
    again.load_state_dict(judge.state_dict())
    assert again.state_dict() == judge.state_dict()
    assert judge.state_dict()["twin_ahead"] == 2 and judge.probes == 2


def test_the_twin_ahead_shortens_the_rehearsals_then_pauses_them(monkeypatch) -> None:
    judge = TwinJudge(GuardConfig(mode="twin", probe=2, min_scale=0.25, pause=2))
    outcome = {"now": 1}
    monkeypatch.setattr(twin_module, "compare", lambda *_a, **_k: outcome["now"])
    trace = []
    for _phase in range(14):
        acted = judge.probing
        verdict = judge.judge([1.0, 2.0, 3.0])
        trace.append(("T" if acted else "L", verdict and verdict.outcome, judge.scale))
        if judge.twin_ahead == 3:
            outcome["now"] = -1  # rehearsal ahead from here on
    assert trace == [
        ("L", None, 1.0), ("T", None, 1.0), ("L", "twin ahead", 0.5),
        ("T", None, 0.5), ("L", "twin ahead", 0.25),
        ("T", None, 0.25), ("L", "twin ahead", 0.0),  # below min_scale: paused
        ("L", None, 0.0), ("L", None, 0.25),  # two real phases without rollouts or probe
        ("L", None, 0.25),  # a rehearsed phase before the next probe
        ("T", None, 0.25), ("L", "rehearsal ahead", 0.5),
        ("T", None, 0.5), ("L", "rehearsal ahead", 1.0),
    ]  # fmt: skip
    assert judge.rehearses() and judge.state_dict()["scale"] == 1.0


def test_a_probe_with_too_few_episodes_is_not_judged() -> None:
    judge = TwinJudge(GuardConfig(mode="twin", probe=2, min_episodes=2))
    judge.judge([1.0, 2.0])
    assert judge.probing
    judge.judge([5.0])  # the twin's phase: one episode
    verdict = judge.judge([1.0, 2.0])
    assert verdict is not None and verdict.outcome == "not judged" and verdict.kept
    # Measured on real returns: a twin clearly ahead is said to be.
    judge.judge([10.0, 11.0, 10.5])
    verdict = judge.judge([1.0, 2.0, 1.5])
    assert verdict is not None and verdict.outcome == "twin ahead" and not verdict.kept


def _config(tmp_path, sim, algo="sac"):
    """SAC (TD3) rehearsing in 3 real phases of 200 steps; the twin acts in phase 1 (probe 2)."""
    return tiny_config(
        tmp_path / "run",
        sim=sim,
        algo=algo,
        schedule="real:200",
        real_budget=600,
        hyperparams={"learning_starts": 50, "batch_size": 32},
        rollouts={"every": 50, "count": 32, "horizon": "2", "ratio": 0.5},
        guard={"mode": "twin", "probe": 2, "min_episodes": 1},
    )


def _parameters(model) -> list[torch.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


def _same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(_parameters(a), _parameters(b), strict=True))


@pytest.mark.parametrize(
    ("algo", "outcome", "label"),
    [("sac", 1, "twin ahead"), ("sac", -1, "rehearsal ahead"), ("td3", 1, "twin ahead")],
)
def test_the_learner_behind_takes_the_others_weights(tmp_path, monkeypatch, algo, outcome, label):
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(twin_module, "compare", lambda *_a, **_k: outcome)
    trainer = Trainer(_config(tmp_path, sim, algo))
    summary = trainer.run()
    assert summary["real_steps"] == 600
    assert run_transitions(trainer.store.path, summary["run_id"]) == [200] * 3
    buffer = trainer.model.replay_buffer
    assert buffer.pos == 600  # the twin's phase went into the one real replay
    assert isinstance(trainer.twin.replay_buffer, RealOnlyReplay)
    assert trainer.twin.replay_buffer.shared is buffer
    # Both learners took every gradient step of the run.
    assert trainer.twin._n_updates == trainer.model._n_updates > 0
    rows = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] == "real"]
    assert [r["guard"] for r in rows] == ["", "twin acted", label]
    # The learner rehearsed in every phase, the twin's too (it learns while the twin acts).
    assert all(int(r["rollout_transitions"]) > 0 for r in rows)
    # Judged after phase 2, the one behind took the other's weights; nothing learnt since.
    assert _same(trainer.model, trainer.twin)
    if algo == "sac":
        assert trainer.model.log_ent_coef.item() == trainer.twin.log_ent_coef.item()
    expected = {"twin_ahead": int(outcome > 0), "rehearsal_ahead": int(outcome < 0)}
    # The twin ahead: the next rehearsal at half the ratio; rehearsal ahead: the whole of it.
    scale = 0.5 if outcome > 0 else 1.0
    assert summary["guard"] == {
        "mode": "twin", "probes": 1, "ties": 0, "not_judged": 0, "scale": scale, **expected
    }  # fmt: skip
    assert [float(r["guard_scale"]) for r in rows] == [1.0, 1.0, scale]
    state, directory = RunFolder(tmp_path / "run").last_checkpoint() or pytest.fail("none")
    assert (directory / TWIN_FILE).is_file() and state.guard_state["mode"] == "twin"


def test_a_tie_leaves_both_learners_as_they_are(tmp_path, monkeypatch) -> None:
    _, sim = make_sim(tmp_path)
    monkeypatch.setattr(twin_module, "compare", lambda *_a, **_k: 0)
    trainer = Trainer(_config(tmp_path, sim))
    trainer.run()
    assert not _same(trainer.model, trainer.twin)  # rehearsed and real-only batches differ


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"algo": "ppo", "schedule": "real:100,sim:100"}, "needs `algo` sac or td3"),
        (
            {"algo": "sac", "schedule": "real:100", "rollouts": {"ratio": 0.0}},
            "a rollout ratio > 0",
        ),
    ],
)
def test_the_twin_is_refused_where_nothing_rehearses_off_policy(tmp_path, values, message):
    _, sim = make_sim(tmp_path)
    with pytest.raises(InputError, match=message):
        tiny_config(tmp_path / "run", sim=sim, guard={"mode": "twin"}, **values).validate()
