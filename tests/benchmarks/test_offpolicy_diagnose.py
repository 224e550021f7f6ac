"""``benchmarks/offpolicy_diagnose.py``: the critic measured against what the real env pays."""

from __future__ import annotations

import sys
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

from tests.benchmarks.scripts import load_script

diagnose = load_script("offpolicy_diagnose")


class _Constant:
    """A policy and critic that always answer the same: action 0 with log-prob ``logp``,
    Q = ``q``."""

    def __init__(self, q: float, logp: float, gamma: float, alpha: float) -> None:
        self.gamma, self.log_ent_coef = gamma, torch.tensor(np.log(alpha))
        self.actor = SimpleNamespace(
            action_log_prob=lambda x: (torch.zeros(len(x), 2), torch.full((len(x),), logp))
        )
        self.critic = lambda x, a: (torch.full((len(x), 1), q), torch.full((len(x), 1), q + 1))
        self.policy = SimpleNamespace(unscale_action=lambda a: a)


def test_the_critic_is_set_against_the_real_soft_return_that_follows() -> None:
    gamma, alpha, logp, steps = 0.9, 0.5, 0.3, 7
    env = gym.make("Reacher-v5")
    starts = np.stack([env.reset(seed=s)[0] for s in range(3)])
    run = {"cfg": SimpleNamespace(env_id="Reacher-v5"), "normalizer": None}
    run["model"] = _Constant(q=2.0, logp=logp, gamma=gamma, alpha=alpha)
    got = diagnose.critic_bias(run, starts, steps, seed=0)
    # By hand: the real env put in each start, action 0 for `steps` steps; the first
    # step's entropy is not in Q, each later one costs alpha * logp.
    paid = []
    for o in starts:
        assert diagnose.put_in_state(env, o)
        rewards = [float(env.step(np.zeros(2))[1]) for _ in range(steps)]
        paid.append(
            sum(gamma**t * (r - (alpha * logp if t else 0.0)) for t, r in enumerate(rewards))
        )
    env.close()
    assert got["starts"] == 3 and got["steps"] == steps
    assert got["mean_q"] == 2.0  # the smaller of the twin critics
    assert np.isclose(got["mean_real_soft_return"], np.mean(paid))
    assert np.isclose(got["bias_mean"], 2.0 - np.mean(paid))
    assert got["bias_std"] > 0  # the starts differ


def test_a_folder_that_is_no_run_exits_2(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(sys, "argv", ["offpolicy_diagnose.py", "--run", str(tmp_path)])
    with pytest.raises(SystemExit) as exited:
        diagnose.main()
    assert exited.value.code == 2
    assert f"--run {tmp_path}: not a run folder (no config.json)" in capsys.readouterr().err
