"""Fidelity on held-out transitions: exact figures on the line world, baselines beside them."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from rehearsal_data.sim.fidelity import evaluate_fidelity, fidelity_from_store
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import SimTables
from tests.sim.simenv_helpers import compiled, line_tables, walk

TRAIN = walk(0, [1.0, 1.0, 1.0, 1.0], 0) + walk(2, [-1.0, -1.0, 0.5, 0.5, 0.5], 1)


def holdout_of(transitions: list[tuple]) -> dict[str, np.ndarray]:
    arr = np.array(transitions, dtype=np.float64)
    return {
        "obs": arr[:, 0:1],
        "action": arr[:, 1:2],
        "reward": arr[:, 2],
        "next_obs": arr[:, 3:4],
        "terminated": arr[:, 4].astype(bool),
        "episode_id": arr[:, 5].astype(np.int64),
        "step": arr[:, 6].astype(np.int64),
    }


def test_the_training_data_itself_is_reproduced_exactly() -> None:
    tables = line_tables(TRAIN)
    report = evaluate_fidelity(tables, holdout_of(TRAIN), horizon=4)
    one = report["one_step"]
    assert one["transitions"] == len(TRAIN) and one["uncovered"] == 0
    assert one["next_obs_error"]["sim"] == 0.0
    assert one["reward_mae"]["sim"] == 0.0
    assert one["termination_agreement"]["sim"] == 1.0
    assert one["action_distance"]["sim"] == 0.0
    # Baselines, by hand: every step moves by one, so "next obs = this obs" is off by 1.
    assert one["next_obs_error"]["baseline"] == pytest.approx(1.0)
    rewards = np.array([t[2] for t in TRAIN])
    assert one["reward_mae"]["baseline"] == pytest.approx(np.abs(rewards.mean() - rewards).mean())
    assert one["termination_agreement"]["baseline"] == pytest.approx(
        1 - 1 / len(TRAIN)
    )  # majority: never
    loop = report["open_loop"]
    assert loop["episodes"] == 2 and [h["h"] for h in loop["horizons"]] == [1, 4]
    for h in loop["horizons"]:
        assert h["obs_error"]["sim"] == 0.0 and h["return_error"]["sim"] == 0.0
        assert h["obs_error"]["baseline"] > 0
    h4 = loop["horizons"][1]
    # After 4 steps: episode 0 at 4 (from 0), episode 1 back at 2 (2→1→0→1→2): |4-0| and 0.
    assert h4["episodes"] == 2 and h4["obs_error"]["baseline"] == pytest.approx(2.0)


def test_delta_predicts_the_change_where_stored_mode_jumps() -> None:
    tables = line_tables(TRAIN)
    # Held out: the same moves, started 0.3 off the stored states (within their cells).
    shifted = [(o + 0.3, a, r, n + 0.3, d, e, st) for o, a, r, n, d, e, st in TRAIN]
    stored = evaluate_fidelity(tables, holdout_of(shifted), horizon=1)["one_step"]
    delta = evaluate_fidelity(
        tables, holdout_of(shifted), horizon=1, config=SimEnvConfig(next_obs="delta")
    )["one_step"]
    assert stored["next_obs_error"]["sim"] == pytest.approx(0.3)
    assert delta["next_obs_error"]["sim"] == pytest.approx(0.0, abs=1e-12)
    assert delta["next_obs_error"]["baseline"] == stored["next_obs_error"]["baseline"]


def test_u_and_its_parts_rank_the_one_step_errors() -> None:
    tables = line_tables(TRAIN)
    # The same moves started ever farther off the stored states (0.05 ... 0.45): the
    # stored next observation is off by exactly that offset, the stitch distance too.
    offsets = np.linspace(0.05, 0.45, len(TRAIN))
    shifted = [
        (o + d, a, r, n + d, term, e, st)
        for (o, a, r, n, term, e, st), d in zip(TRAIN, offsets, strict=True)
    ]
    weights = (1.0, 1.0, 1.0, 1.0)
    report = evaluate_fidelity(
        tables, holdout_of(shifted), horizon=1, config=SimEnvConfig(uncertainty_weights=weights)
    )
    assert report["options"]["uncertainty_weights"] == list(weights)
    unc = report["one_step"]["uncertainty"]
    assert unc["weights"] == list(weights)
    ranks = unc["rank_correlation"]
    assert set(ranks) == {"u", "action_distance", "cell_radius", "few_actions", "stitch_distance"}
    assert ranks["stitch_distance"]["next_obs_error"] == pytest.approx(1.0)
    # Every held-out action is a stored one: the action distance is constant (0), so it
    # ranks nothing, and the rewards are exact, so no part ranks the reward error.
    assert ranks["action_distance"] == {"next_obs_error": None, "reward_error": None}
    assert ranks["stitch_distance"]["reward_error"] is None
    assert 0 < unc["u"]["median"] <= unc["u"]["p90"]
    # With delta the stored change is applied where the episode is: no error to rank.
    delta = evaluate_fidelity(
        tables, holdout_of(shifted), horizon=1, config=SimEnvConfig(next_obs="delta")
    )["one_step"]["uncertainty"]["rank_correlation"]
    assert delta["stitch_distance"]["next_obs_error"] is None


def test_an_unseen_action_and_an_uncovered_state() -> None:
    tables = line_tables(TRAIN, n_cells=6)
    # From 3 the data only knows +1 (to the goal); held out: -1 goes back to 2.
    held = [(3.0, -1.0, 29.0, 2.0, False, 0, 0), (5.0, 1.0, 0.0, 5.0, False, 1, 0)]
    report = evaluate_fidelity(tables, holdout_of(held), horizon=1)
    one = report["one_step"]
    assert one["uncovered"] == 1 and one["covered_share"] == 0.5
    assert one["next_obs_error"]["sim"] == pytest.approx(2.0)  # sim goes to 4, truth is 2
    assert one["next_obs_error"]["baseline"] == pytest.approx(1.0)
    assert one["action_distance"]["sim"] == pytest.approx(2.0)
    assert one["termination_agreement"]["sim"] == 0.0  # the sim terminates, the truth does not
    assert report["open_loop"]["uncovered_starts"] == 1


def test_bad_holdouts_are_refused(tmp_path) -> None:
    tables = line_tables(TRAIN)
    with pytest.raises(InputError, match="holds no transitions"):
        evaluate_fidelity(tables, {k: v[:0] for k, v in holdout_of(TRAIN).items()})
    with pytest.raises(InputError, match="--horizon: expected an integer >= 1"):
        evaluate_fidelity(tables, holdout_of(TRAIN), horizon=0)
    artifact = compiled(tmp_path, "Pendulum-v1", steps=400, cells=10)
    other = TransitionStore.create(
        tmp_path / "other", spaces.Box(-1, 1, (2,)), spaces.Box(-1, 1, (1,))
    )
    with pytest.raises(InputError, match=r"has observation space .* the dataset has"):
        fidelity_from_store(SimTables.from_artifact(artifact), other.path)


def test_a_compiled_artifact_beats_the_stay_baseline_on_its_own_env(tmp_path) -> None:
    artifact = compiled(tmp_path, "Pendulum-v1", steps=3000, cells=30, name="train")
    from rehearsal_data.data.sources.base import IngestOptions
    from rehearsal_data.data.sources.gym import collect

    collect("Pendulum-v1", tmp_path / "holdout", IngestOptions(steps=600, seed=123))
    report = fidelity_from_store(
        SimTables.from_artifact(artifact), f"{tmp_path / 'holdout'}@1", horizon=10
    )
    assert report["holdout"]["version"] == 1 and report["holdout"]["transitions"] == 600
    one = report["one_step"]
    assert one["covered_share"] == 1.0
    assert one["reward_mae"]["sim"] < one["reward_mae"]["baseline"]
    assert one["action_distance"]["sim"] < one["action_distance"]["baseline"]
    assert [h["h"] for h in report["open_loop"]["horizons"]] == [1, 5, 10]


def test_chunked_lookups_give_the_same_report(monkeypatch) -> None:
    import rehearsal_data.sim.fidelity as fidelity

    tables = line_tables(TRAIN)
    whole = evaluate_fidelity(tables, holdout_of(TRAIN), horizon=3)
    monkeypatch.setattr(fidelity, "_CHUNK", 2)
    assert evaluate_fidelity(tables, holdout_of(TRAIN), horizon=3) == whole
    # Row-bounded passes (the lookup's and the cell-mean baseline's) change nothing either.
    for lookup in ("action", "joint"):
        config = SimEnvConfig(lookup=lookup)
        monkeypatch.setattr(fidelity.dynamics, "MAX_SEGMENT_ROWS", 1 << 21)
        unbounded = evaluate_fidelity(tables, holdout_of(TRAIN), horizon=3, config=config)
        monkeypatch.setattr(fidelity.dynamics, "MAX_SEGMENT_ROWS", 2)
        assert evaluate_fidelity(tables, holdout_of(TRAIN), horizon=3, config=config) == unbounded
