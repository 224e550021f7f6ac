"""Per-dimension scaling: exact statistics, constant dimensions, streaming, round trip."""

from __future__ import annotations

import numpy as np
import pytest

from rehearsal_data.errors import InputError
from rehearsal_data.sim.scaling import DimensionScaler, Scaler


def test_standardizes_each_dimension_exactly() -> None:
    x = np.array([[0.0, 10.0], [2.0, 30.0], [4.0, 50.0]])
    s = DimensionScaler().fit(x, name="obs")
    np.testing.assert_allclose(s.mean_, [2.0, 30.0])
    np.testing.assert_allclose(s.scale_, [np.std([0, 2, 4]), np.std([10, 30, 50])])
    np.testing.assert_allclose(s.transform(x).mean(axis=0), [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(s.transform(x).std(axis=0), [1.0, 1.0], atol=1e-6)
    assert s.transform(x).dtype == np.float32
    np.testing.assert_allclose(s.inverse_transform(s.transform(x)), x, atol=1e-5)


def test_streamed_batches_give_the_same_statistics_as_one_fit() -> None:
    rng = np.random.default_rng(0)
    # A large offset checks the shifted accumulation against catastrophic cancellation.
    x = 1e6 + rng.standard_normal((10_000, 3)) * np.array([1e-3, 1.0, 100.0])
    whole = DimensionScaler().fit(x)
    streamed = DimensionScaler()
    for start in range(0, len(x), 777):
        streamed.partial_fit(x[start : start + 777])
    streamed.finish()
    np.testing.assert_allclose(streamed.mean_, x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(streamed.scale_, x.std(axis=0), rtol=1e-6)
    np.testing.assert_allclose(whole.scale_, streamed.scale_, rtol=1e-9)


def test_constant_dimension_warns_and_gets_scale_one() -> None:
    x = np.array([[1.0, 5.0], [3.0, 5.0]])
    with pytest.warns(UserWarning, match=r"obs dimension\(s\) \[1\] are constant"):
        s = DimensionScaler().fit(x, name="obs")
    assert s.scale_[1] == 1.0
    np.testing.assert_allclose(s.transform(x)[:, 1], [0.0, 0.0])


def test_none_is_the_identity() -> None:
    x = np.array([[1.0, -7.0], [3.0, 2.0]])
    s = DimensionScaler(method="none").fit(x)
    np.testing.assert_array_equal(s.transform(x), x.astype(np.float32))


def test_discrete_actions_are_never_scaled() -> None:
    scaler = Scaler("standard", discrete_actions=True)
    scaler.partial_fit(np.array([[0.0], [4.0]]), np.array([[0.0], [2.0]])).finish()
    np.testing.assert_array_equal(scaler.transform_action(np.array([[2.0]])), [[2.0]])
    np.testing.assert_allclose(scaler.transform_obs(np.array([[4.0]])), [[1.0]])


def test_round_trip_through_json_dict() -> None:
    scaler = Scaler("standard").partial_fit(
        np.array([[0.0, 1.0], [2.0, 3.0]]), np.array([[1.0], [2.0]])
    )
    scaler.finish()
    again = Scaler.from_dict(scaler.to_dict())
    x = np.array([[0.5, 0.25]])
    np.testing.assert_array_equal(again.transform_obs(x), scaler.transform_obs(x))
    np.testing.assert_array_equal(again.transform_action([[1.5]]), scaler.transform_action([[1.5]]))


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(InputError, match="--scaling must be one of"):
        Scaler("minmax")
    with pytest.raises(InputError, match=r"expected an array of shape \(n, 2\), got \(1, 3\)"):
        DimensionScaler().fit(np.zeros((2, 2)) + [[0, 0], [1, 1]]).transform(np.zeros((1, 3)))
    with pytest.raises(InputError, match="cannot fit the obs scaler on no data"):
        DimensionScaler().finish("obs")
    with pytest.raises(InputError, match="malformed scaler record"):
        DimensionScaler.from_dict({"method": "standard", "mean": [0.0], "scale": [0.0]})
