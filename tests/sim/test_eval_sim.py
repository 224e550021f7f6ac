"""The options eval-sim measures a simulator with (sim/eval_sim.py)."""

from __future__ import annotations

import dataclasses
import re

import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.options import OptionError
from rehearsal_data.sim.eval_sim import UNTRAINED, eval_sim_report, measured_options
from rehearsal_data.sim.options import SIM_PRESETS


def test_a_policy_that_is_no_runs_is_measured_over_full_episodes() -> None:
    assert measured_options() == UNTRAINED
    assert (UNTRAINED.start, UNTRAINED.horizon) == ("episode_starts", None)
    assert UNTRAINED.lookup == SIM_PRESETS["default"].lookup


def test_a_runs_options_are_the_base_and_the_given_ones_win() -> None:
    trained = dataclasses.replace(SIM_PRESETS["paper"], horizon=30, lookup="action")
    measured = measured_options(trained, {"lookup": "joint"})
    assert (measured.horizon, measured.lookup) == (30, "joint")


def test_a_run_started_at_its_real_states_is_measured_from_the_recent_ones() -> None:
    trained = dataclasses.replace(SIM_PRESETS["default"], start="states")
    assert measured_options(trained).start == "recent"
    assert measured_options(None, {"start": "states"}).start == "recent"


def test_a_bad_option_is_named_by_its_field() -> None:
    with pytest.raises(OptionError, match=re.escape("option lookup: expected one of")):
        measured_options(None, {"lookup": "nearest"})


def test_the_report_needs_a_holdout_or_a_policy() -> None:
    with pytest.raises(InputError, match="expected a holdout dataset and/or a policy"):
        eval_sim_report("sim")
