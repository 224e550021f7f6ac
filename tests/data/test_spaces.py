from __future__ import annotations

import re

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.data.spaces import (
    action_dim,
    check_supported,
    describe_space,
    obs_dim,
    space_from_dict,
    space_to_dict,
    spaces_match,
)
from rehearsal_data.errors import InputError


@pytest.mark.parametrize(
    "space",
    [
        spaces.Box(-np.inf, np.inf, (11,), np.float64),
        spaces.Box(np.array([-1.0, -2.0]), np.array([1.0, 2.0]), dtype=np.float32),
        spaces.Box(0.0, 1.0, (2, 3), np.float32),
        spaces.Discrete(4),
        spaces.Discrete(3, start=-1),
    ],
)
def test_round_trip(space: spaces.Space) -> None:
    back = space_from_dict(space_to_dict(space))
    assert spaces_match(space, back)
    assert type(back) is type(space)
    if isinstance(space, spaces.Box):
        assert back.dtype == space.dtype and back.shape == space.shape


def test_json_is_standard() -> None:
    import json

    text = json.dumps(space_to_dict(spaces.Box(-np.inf, np.inf, (2,))), allow_nan=False)
    assert '"-inf"' in text


def test_dims() -> None:
    assert obs_dim(spaces.Box(0, 1, (2, 3))) == 6
    assert action_dim(spaces.Discrete(5)) == 1
    assert action_dim(spaces.Box(-1, 1, (3,))) == 3


def test_mismatch() -> None:
    assert not spaces_match(spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (4,)))
    assert not spaces_match(spaces.Box(-1, 1, (3,)), spaces.Box(-2, 1, (3,)))
    assert not spaces_match(spaces.Discrete(3), spaces.Discrete(4))
    assert not spaces_match(spaces.Discrete(3), spaces.Box(-1, 1, (1,)))


def test_unsupported() -> None:
    with pytest.raises(InputError, match=re.escape("needs a Box observation space, got Discrete")):
        check_supported(spaces.Discrete(3), spaces.Discrete(2))
    with pytest.raises(InputError, match="Box or Discrete action space, got MultiBinary"):
        check_supported(spaces.Box(-1, 1, (2,)), spaces.MultiBinary(3))
    with pytest.raises(InputError, match="unknown space type 'Tuple'"):
        space_from_dict({"type": "Tuple"})


def test_describe() -> None:
    assert describe_space(spaces.Discrete(3)) == "Discrete(3)"
    assert describe_space(spaces.Box(-1, 1, (2,), np.float32)) == "Box(2,) float32 [-1, 1]"
