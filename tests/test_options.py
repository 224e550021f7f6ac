"""Options declared once (:mod:`rehearsal_data.options`), on a throwaway dataclass."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Literal

import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.options import (
    OptionError,
    check_choices,
    option,
    option_text,
    option_values,
    options_from_keys,
    options_of,
    parse_options,
)


def _steps(value: object) -> int | None:
    if value in (None, "none"):
        return None
    if isinstance(value, str) and value.isdigit():
        return int(value)
    if isinstance(value, int):
        return value
    raise ValueError("expected N or none")


@dataclass(frozen=True)
class Toy:
    mode: Literal["fast", "slow"] = option("fast", help="How fast.")
    every: int = option(10, help="Steps between rounds.")
    steps: int | None = option(None, help="Steps.", parse=_steps, metavar="N|none")
    weights: tuple[float, ...] = option((1.0, 2.0), help="Weights.")
    internal: object = option(None, help="Filled in by the library.", exposed=False)

    def __post_init__(self) -> None:
        check_choices(self)
        if self.every < 1:
            raise OptionError("every", f"expected an integer >= 1, got {self.every!r}")


def test_the_fields_are_the_options() -> None:
    opts = options_of(Toy)
    assert [o.name for o in opts] == ["mode", "every", "steps", "weights"]  # not "internal"
    mode, every, steps, _ = opts
    assert mode.choices == ("fast", "slow") and every.choices == ()
    assert (every.default, every.help, every.type) == (10, "Steps between rounds.", int)
    assert steps.parse is _steps and steps.metavar == "N|none"
    assert steps.flag("toy") == "--toy-steps" and steps.key("toy") == "toy_steps"
    assert opts[3].flag("toy") == "--toy-weights"


def test_a_subclass_field_is_an_option_at_once() -> None:
    @dataclass(frozen=True)
    class More(Toy):
        recent_n: int = option(5, help="New.")

    assert options_of(More)[-1].flag("toy") == "--toy-recent-n"
    cfg, rest = options_from_keys(More, {"toy_recent_n": 7, "other": 1}, "toy")
    assert cfg.recent_n == 7 and rest == {"other": 1}


def test_parse_options_parses_over_a_base_and_names_the_field() -> None:
    base = Toy(mode="slow")
    cfg = parse_options(Toy, {"steps": "none", "every": 3}, base=base)
    assert (cfg.mode, cfg.every, cfg.steps) == ("slow", 3, None)
    assert parse_options(Toy, {"steps": "12"}).steps == 12
    with pytest.raises(OptionError, match=re.escape("option steps: expected N or none, got 'x'")):
        parse_options(Toy, {"steps": "x"})
    with pytest.raises(
        OptionError, match=re.escape("option mode: expected one of ['fast', 'slow'], got 'warp'")
    ) as info:
        parse_options(Toy, {"mode": "warp"})
    assert (info.value.field, info.value.owner) == ("mode", Toy)
    with pytest.raises(
        OptionError, match=re.escape("option evrey: unknown option; did you mean every?")
    ):
        parse_options(Toy, {"evrey": 3})
    with pytest.raises(OptionError, match="unknown option"):
        parse_options(Toy, {"internal": 3})  # the library's own field is no option


def test_an_error_within_another_config_names_the_path() -> None:
    with pytest.raises(OptionError) as info:
        parse_options(Toy, {"every": 0})
    nested = info.value.within("toy_options")
    assert str(nested) == "toy_options.every: expected an integer >= 1, got 0"
    assert (nested.field, nested.owner, nested.detail) == ("every", Toy, info.value.detail)


def test_grid_keys_are_checked_against_the_fields() -> None:
    table = {"toy_every": 4, "toy_eval_episodes": 0, "schedule": "real-only"}
    cfg, rest = options_from_keys(Toy, table, "toy", also=["toy_eval_episodes"], where="g.toml")
    assert cfg.every == 4 and rest == {"toy_eval_episodes": 0, "schedule": "real-only"}
    with pytest.raises(
        InputError, match=re.escape("g.toml: toy_evrey: unknown key; did you mean toy_every?")
    ):
        options_from_keys(Toy, {"toy_evrey": 4}, "toy", where="g.toml")
    with pytest.raises(
        InputError, match=re.escape("g.toml: toy_every: expected an integer >= 1, got 0")
    ):
        options_from_keys(Toy, {"toy_every": 0}, "toy", where="g.toml")


def test_values_and_text() -> None:
    cfg = dataclasses.replace(Toy(), internal=object())
    assert option_values(cfg) == {"mode": "fast", "every": 10, "steps": None, "weights": [1.0, 2.0]}
    assert [option_text(v) for v in (None, (1.0, 0.5), 3, 2.0, "joint")] == [
        "none",
        "1,0.5",
        "3",
        "2",
        "joint",
    ]
