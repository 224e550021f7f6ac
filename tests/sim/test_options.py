"""The simulated env's options: presets, values from outside, the checks."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.options import OptionError, options_of, parse_options
from rehearsal_data.sim.options import (
    MODEL_OPTIONS,
    SIM_PRESETS,
    SimEnvConfig,
    config_from_options,
)


def test_presets_are_the_papers_and_the_trainers() -> None:
    paper = SIM_PRESETS["paper"]
    assert paper == SimEnvConfig()
    assert (paper.start, paper.horizon, paper.lookup, paper.next_obs) == (
        "episode_starts",
        None,
        "action",
        "stored",
    )
    default = SIM_PRESETS["default"]
    assert default == SimEnvConfig(
        start="recent", recent_n=20_000, horizon=50, lookup="joint", next_obs="delta"
    )
    assert default.halt_reward == "worst" and default.pessimism == "none"


def test_the_model_keeps_what_a_step_answers_and_nothing_else() -> None:
    given = dataclasses.replace(
        SIM_PRESETS["default"],
        k=8,
        combine="linear",
        terminate="tree",
        pessimism="penalty",
        penalty_coef=2.0,
        horizon=7,
    )
    model = given.model()
    assert {n: getattr(model, n) for n in MODEL_OPTIONS} == {
        n: getattr(given, n) for n in MODEL_OPTIONS
    }
    others = {f.name for f in dataclasses.fields(SimEnvConfig)} - set(MODEL_OPTIONS)
    default = SimEnvConfig(time_limit=None)
    assert {n: getattr(model, n) for n in others if n != "start_states"} == {
        n: getattr(default, n) for n in others if n != "start_states"
    }
    assert (model.pessimism, model.horizon, model.time_limit) == ("none", None, None)


def test_with_model_of_takes_how_a_step_is_answered_and_nothing_else() -> None:
    rehearsed = dataclasses.replace(
        SIM_PRESETS["default"], combine="draw", k=1, next_obs="stored", horizon=5,
        pessimism="penalty", penalty_coef=2.0, start="any",
    )  # fmt: skip
    judged = rehearsed.with_model_of(SIM_PRESETS["offpolicy"])
    for name in MODEL_OPTIONS:
        assert getattr(judged, name) == getattr(SIM_PRESETS["offpolicy"], name), name
    others = {f.name for f in dataclasses.fields(SimEnvConfig)} - set(MODEL_OPTIONS)
    assert {n: getattr(judged, n) for n in others if n != "start_states"} == {
        n: getattr(rehearsed, n) for n in others if n != "start_states"
    }
    assert (judged.next_obs, judged.combine, judged.k) == ("delta", "linear", 32)
    assert rehearsed.with_model_of(rehearsed) == rehearsed


def test_every_field_but_the_start_states_is_an_option_with_help() -> None:
    names = [f.name for f in dataclasses.fields(SimEnvConfig)]
    assert [o.name for o in options_of(SimEnvConfig)] == [n for n in names if n != "start_states"]
    assert all(o.help.endswith(".") for o in options_of(SimEnvConfig))
    choices = {o.name: o.choices for o in options_of(SimEnvConfig)}
    assert choices["lookup"] == ("action", "joint")
    assert choices["next_obs"] == ("stored", "delta")
    assert choices["start"] == ("episode_starts", "any", "recent", "states")
    assert choices["pessimism"] == ("none", "penalty", "halt")
    assert choices["halt_reward"] == ()  # a number too: its parser says what it takes


@pytest.mark.parametrize(
    ("given", "field", "value"),
    [
        ({"horizon": 0}, "horizon", None),
        ({"horizon": "none"}, "horizon", None),
        ({"horizon": "20"}, "horizon", 20),
        ({"time_limit": "none"}, "time_limit", None),
        ({"time_limit": "artifact"}, "time_limit", "artifact"),
        ({"time_limit": "300"}, "time_limit", 300),
        ({"halt_reward": "3"}, "halt_reward", 3.0),
        ({"halt_reward": "min"}, "halt_reward", "min"),
        ({"halt_reward": None}, "halt_reward", "min"),
        ({"uncertainty_weights": "1,1,1,0"}, "uncertainty_weights", (1.0, 1.0, 1.0, 0.0)),
        ({"uncertainty_weights": [1, 0, 1]}, "uncertainty_weights", (1.0, 0.0, 1.0)),
    ],
)
def test_values_from_outside_are_parsed_by_their_field(given, field, value) -> None:
    assert getattr(parse_options(SimEnvConfig, given), field) == value


@pytest.mark.parametrize(
    ("given", "message"),
    [
        (
            {"horizon": "x"},
            "option horizon: expected an integer >= 1, or 0 or 'none' for no horizon, got 'x'",
        ),
        ({"horizon": -2}, "option horizon: expected an integer >= 1, got -2"),
        (
            {"time_limit": "soon"},
            "option time_limit: expected 'artifact', 'none' or a number of steps, got 'soon'",
        ),
        (
            {"halt_reward": "low"},
            "option halt_reward: expected 'worst', 'min' or a number, got 'low'",
        ),
        (
            {"uncertainty_weights": "1,x"},
            "option uncertainty_weights: expected 3 or 4 comma-separated numbers",
        ),
        (
            {"uncertainty_weights": "1,1"},
            "option uncertainty_weights: expected 3 or 4 finite weights",
        ),
        (
            {"pessimism": "maybe"},
            "option pessimism: expected one of ['none', 'penalty', 'halt'], got 'maybe'",
        ),
        ({"k": 0}, "option k: expected an integer >= 1, got 0"),
    ],
)
def test_bad_values_name_the_field(given, message) -> None:
    with pytest.raises(OptionError, match=re.escape(message)) as info:
        parse_options(SimEnvConfig, given)
    assert info.value.owner is SimEnvConfig and info.value.field == next(iter(given))


def test_start_states_are_required_when_an_env_is_built() -> None:
    later = SimEnvConfig(start="states")  # the trainer fills them in at run time
    with pytest.raises(
        InputError, match=re.escape('option start_states: required with start="states", got None')
    ):
        config_from_options(later)
    ready = config_from_options(later, start_states=np.zeros((2, 1)))
    assert ready.start_states.shape == (2, 1) and not ready.start_states.flags.writeable
    with pytest.raises(
        InputError, match=re.escape('option start_states: only used with start="states"')
    ):
        SimEnvConfig(start_states=np.zeros((2, 1)))


def test_configs_compare_by_value() -> None:
    states = np.array([[1.0], [2.0]])
    a = SimEnvConfig(start="states", start_states=states)
    assert a == SimEnvConfig(start="states", start_states=states.copy())
    assert a != SimEnvConfig(start="states", start_states=states + 1)
    assert SimEnvConfig(horizon=5) != SimEnvConfig()
