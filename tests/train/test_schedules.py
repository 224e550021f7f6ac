"""Schedules: the spec parser, the fixed cycle, real-only and the adaptive rule."""

from __future__ import annotations

import re

import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.train.schedules import (
    AdaptiveSchedule,
    FixedSchedule,
    Phase,
    PhaseFeedback,
    RealOnlySchedule,
    parse_schedule,
)


def test_fixed_cycle_repeats_in_the_order_given() -> None:
    s = parse_schedule("sim:30,real:10,sim:5")
    assert isinstance(s, FixedSchedule) and s.uses_sim
    got = [s.next_phase(None) for _ in range(4)]
    assert got == [Phase("sim", 30), Phase("real", 10), Phase("sim", 5), Phase("sim", 30)]
    assert s.real_phase_lengths() == [10]


def test_default_spec_parses_to_2048_real_then_8192_sim() -> None:
    s = parse_schedule("real:2048,sim:8192")
    assert [s.next_phase(None) for _ in range(2)] == [Phase("real", 2048), Phase("sim", 8192)]


def test_real_only_with_and_without_a_chunk() -> None:
    assert parse_schedule("real-only").next_phase(None) == Phase("real", 2048)
    s = parse_schedule("real-only:500")
    assert isinstance(s, RealOnlySchedule) and not s.uses_sim
    assert s.next_phase(None) == Phase("real", 500)


def test_state_round_trip_resumes_the_cycle() -> None:
    s = parse_schedule("real:1,sim:2,sim:3")
    s.next_phase(None)
    s.next_phase(None)
    t = parse_schedule("real:1,sim:2,sim:3")
    t.load_state_dict(s.state_dict())
    assert t.next_phase(None) == s.next_phase(None) == Phase("sim", 3)


@pytest.mark.parametrize(
    ("spec", "why"),
    [
        ("real:x", "'x' is not a whole number of steps"),
        ("real:0", "step counts must be >= 1, got 0"),
        ("walk:10", "item 'walk:10' is not real:N or sim:N"),
        ("sim:100", "a fixed schedule needs at least one real:N item"),
        ("adaptive:speed=3", "adaptive option 'speed=3' unknown"),
        ("adaptive:min-improve=abc", "adaptive option min-improve expects a number"),
    ],
)
def test_bad_specs_name_the_flag_and_the_problem(spec: str, why: str) -> None:
    with pytest.raises(InputError, match=re.escape(f"--schedule {spec!r}: {why}")):
        parse_schedule(spec)


def _sim(
    steps: int,
    ret: float | None,
    covered: float | None = None,
    dist: float | None = None,
    u: float | None = None,
) -> PhaseFeedback:
    return PhaseFeedback(Phase("sim", steps), ret, covered, dist, u)


def test_adaptive_rehearses_while_improving_then_returns_on_plateau() -> None:
    s = parse_schedule("adaptive:real=100,chunk=50,max-sim=1000,patience=1,min-improve=0.1")
    assert isinstance(s, AdaptiveSchedule)
    assert s.next_phase(None) == Phase("sim", 50)
    assert s.next_phase(_sim(50, 10.0)) == Phase("sim", 50)  # first measurement sets the best
    assert s.next_phase(_sim(50, 12.0)) == Phase("sim", 50)  # +20% > 10%: improving
    assert s.next_phase(_sim(50, 12.5)) == Phase("real", 100)  # +4%: plateau
    assert s.reason.startswith("plateau")
    assert s.next_phase(PhaseFeedback(Phase("real", 100))) == Phase("sim", 50)
    assert s.best is None and s.sim_in_stretch == 0


def test_adaptive_goes_real_on_thin_data_and_at_max_sim() -> None:
    s = parse_schedule("adaptive:real=10,chunk=40,max-sim=100,min-covered=0.5,max-distance=2")
    s.next_phase(None)
    assert s.next_phase(_sim(40, 1.0, covered=0.4)) == Phase("real", 10)
    assert "thin data" in s.reason
    s.next_phase(PhaseFeedback(Phase("real", 10)))
    assert s.next_phase(_sim(40, 1.0, covered=0.9, dist=3.0)) == Phase("real", 10)
    assert "action distance" in s.reason
    s.next_phase(PhaseFeedback(Phase("real", 10)))
    assert s.next_phase(_sim(40, 1.0, covered=0.9, dist=1.0, u=0.4)) == Phase("sim", 40)
    s.next_phase(PhaseFeedback(Phase("real", 10)))
    assert s.next_phase(_sim(40, 1.0)) == Phase("sim", 40)
    assert s.next_phase(_sim(40, 2.0)) == Phase("sim", 20)  # the last chunk fills up to max-sim
    assert s.next_phase(_sim(20, 3.0)) == Phase("real", 10)
    assert s.reason.startswith("max-sim")


def test_adaptive_goes_real_when_the_steps_are_uncertain() -> None:
    s = parse_schedule("adaptive:real=10,chunk=40,max-u=0.5")
    s.next_phase(None)
    assert s.next_phase(_sim(40, 1.0, u=0.45)) == Phase("sim", 40)
    assert s.next_phase(_sim(40, 2.0, u=0.55)) == Phase("real", 10)
    assert s.reason == "thin data: mean uncertainty 0.55"
    with pytest.raises(InputError, match="max-u expects a number >= 0"):
        parse_schedule("adaptive:max-u=-1")


def test_adaptive_state_round_trip() -> None:
    s = parse_schedule("adaptive")
    s.next_phase(None)
    s.next_phase(_sim(2048, 5.0))
    t = parse_schedule("adaptive")
    t.load_state_dict(s.state_dict())
    assert t.state_dict() == s.state_dict()
    assert t.next_phase(_sim(2048, 5.0)) == s.next_phase(_sim(2048, 5.0))
