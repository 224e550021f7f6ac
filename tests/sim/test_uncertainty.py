"""The uncertainty signal, the reward penalty's arithmetic and MOReL's HALT, exactly."""

from __future__ import annotations

import numpy as np
import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.uncertainty import Uncertainty
from tests.sim.simenv_helpers import line_tables

# Cell 1 holds obs 0.8 (action +1) and 1.2 (action -1): radius 0.2, two distinct actions.
# Cell 2 holds obs 2.0 twice with the same action: radius 0, one distinct action.
DATA = [
    (0.8, 1.0, 5.0, 2.0, False, 0, 0),
    (1.2, -1.0, 7.0, 0.0, False, 1, 0),
    (2.0, 0.5, -3.0, 1.0, False, 0, 1),
    (2.0, 0.5, -3.0, 1.0, False, 1, 1),
    (0.0, 0.0, 1.0, 1.0, False, 1, 2),
]


def expected_scales() -> tuple[float, float]:
    arr = np.array(DATA)
    obs, act = arr[:, 0], arr[:, 1]
    return float(np.sqrt(np.mean((act - act.mean()) ** 2))), float(
        np.sqrt(np.mean((obs - obs.mean()) ** 2))
    )


def test_formula_per_part() -> None:
    tables = line_tables(DATA)
    d_a, d_o = expected_scales()
    u = Uncertainty(tables)
    assert u.action_scale == pytest.approx(d_a) and u.obs_scale == pytest.approx(d_o)
    got = u(np.array([1, 2, 1]), np.array([0.0, 0.0, 0.3]))
    cell1 = (0.2 / d_o + 1 / 2) / 3
    cell2 = (0.0 / d_o + 1 / 1) / 3
    assert got == pytest.approx([cell1, cell2, cell1 + 0.3 / (3 * d_a)])
    # Weights pick the parts: only the action distance.
    only_action = Uncertainty(tables, (1.0, 0.0, 0.0))
    assert only_action(np.array([2]), np.array([0.3])) == pytest.approx([0.3 / d_a])


def test_reward_penalty_is_r_minus_lambda_u() -> None:
    tables = line_tables(DATA)
    d_a, d_o = expected_scales()
    env = RehearsalEnv(
        tables,
        pessimism="penalty",
        penalty_coef=2.5,
        start="states",
        start_states=np.array([[1.2]]),
    )
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(
        np.array([0.9])
    )  # nearest stored: +1 (row of obs 0.8)
    u = (0.2 / d_o + 1 / 2) / 3 + 0.1 / (3 * d_a)
    assert info["uncertainty"] == pytest.approx(u)
    assert info["penalty"] == pytest.approx(2.5 * u)
    assert reward == pytest.approx(5.0 - 2.5 * u) and not terminated
    plain = RehearsalEnv(tables, start="states", start_states=np.array([[1.2]]))
    plain.reset(seed=0)
    _, reward, *_, info = plain.step(np.array([0.9]))
    assert reward == 5.0 and info["penalty"] == 0.0 and info["uncertainty"] == pytest.approx(u)


def test_halt_ends_in_an_absorbing_unknown_state_above_the_threshold() -> None:
    tables = line_tables(DATA)
    d_a, d_o = expected_scales()
    cell1 = (0.2 / d_o + 1 / 2) / 3
    threshold = cell1 + 0.5 / (3 * d_a)  # halts once the stored action is > 0.5 away
    env = RehearsalEnv(
        tables,
        pessimism="halt",
        halt_threshold=threshold,
        halt_reward=-100.0,
        start="states",
        start_states=np.array([[1.0]]),
    )
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(np.array([0.6]))  # 0.4 from +1: known enough
    assert not terminated and not info["halted"] and reward == 5.0
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(np.array([0.0]))  # 1.0 from ±1: unknown
    assert terminated and not truncated
    assert info["halted"] is True and info["end_reason"] == "halted" and reward == -100.0
    assert info["halt_count"] == 1
    env.reset(seed=0)
    assert env.step(np.array([-0.2]))[4]["halt_count"] == 2
    # The lowest stored reward is -3: "min" hands out that once, which on an env whose
    # rewards are negative makes HALT an escape; the default "worst" hands out -3 for every
    # step the episode could still have run (here no limit is known: 1000).
    legacy = RehearsalEnv(tables, pessimism="halt", halt_threshold=-1.0, halt_reward="min")
    legacy.reset(seed=0)
    assert legacy.step(np.array([0.0]))[1] == -3.0
    default = RehearsalEnv(tables, pessimism="halt", halt_threshold=-1.0)
    default.reset(seed=0)
    assert default.step(np.array([0.0]))[1] == -3.0 * 1000
    # With a horizon of 10: a HALT at the 1st step forgoes 10 steps, at the 2nd 9.
    short = RehearsalEnv(tables, pessimism="halt", halt_threshold=0.5, horizon=10, start="any")
    rewards = []
    for seed in range(40):
        short.reset(seed=seed)
        for n in range(1, 11):
            _, r, terminated, truncated, info = short.step(np.array([-1.0]))
            if info["halted"]:
                rewards.append((n, r))
            if terminated or truncated:
                break
    assert {n for n, _ in rewards} == {1, 2}
    assert all(r == -3.0 * (10 - n + 1) for n, r in rewards)
    with pytest.raises(InputError, match="option halt_reward: expected 'worst' or 'min'"):
        RehearsalEnv(tables, pessimism="halt", halt_reward="never")


def test_stitch_distance_is_reported_and_weighs_in_only_when_asked() -> None:
    # From obs 1.2 the action 0.9 is answered by the row that started at 0.8: the stored
    # transition is glued 0.4 away from where the episode is.
    tables = line_tables(DATA)
    d_a, d_o = expected_scales()
    start = {"start": "states", "start_states": np.array([[1.2]])}
    plain = RehearsalEnv(tables, **start)
    plain.reset(seed=0)
    info = plain.step(np.array([0.9]))[4]
    assert info["stitch_distance"] == pytest.approx(0.4)
    assert info["uncertainty"] == pytest.approx((0.2 / d_o + 1 / 2) / 3 + 0.1 / (3 * d_a))
    stitched = RehearsalEnv(tables, uncertainty_weights=(1.0, 1.0, 1.0, 2.0), **start)
    stitched.reset(seed=0)
    info = stitched.step(np.array([0.9]))[4]
    want = (0.2 / d_o + 1 / 2 + 0.1 / d_a + 2.0 * 0.4 / d_o) / 5
    assert info["uncertainty"] == pytest.approx(want)
    with pytest.raises(InputError, match="expected 3 or 4 finite weights"):
        RehearsalEnv(tables, uncertainty_weights=(1.0, 1.0))
