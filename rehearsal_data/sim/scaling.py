"""Per-dimension scaling of observations and actions.

Raw L2 distance mixes units (a joint angle in radians beside a velocity in m/s), so the
discretizer and the action index work on standardized vectors: ``(x - mean) / scale``
per dimension, fitted on the data (the paper's section 5 asks for exactly this). A
constant dimension carries no information for a distance; it gets scale 1 and a warning
instead of a division by zero. ``method="none"`` keeps the raw values (mean 0, scale 1).

The statistics are accumulated in float64 over batches (:meth:`DimensionScaler.partial_fit`),
so a dataset that does not fit in memory is scaled exactly, not from a sample.

Example:
    >>> import numpy as np
    >>> s = DimensionScaler().fit(np.array([[0.0, 1.0], [2.0, 1.0]]), name="obs")
    >>> s.transform(np.array([[1.0, 1.0]])).tolist()
    [[0.0, 0.0]]
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rehearsal_data.errors import InputError

__all__ = ["SCALING_METHODS", "DimensionScaler", "Scaler"]

#: Scaling methods a :class:`~rehearsal_data.sim.compiler.CompileConfig` accepts.
SCALING_METHODS = ("standard", "none")


@dataclass
class DimensionScaler:
    """Standardize one kind of vector (observations or actions), per dimension.

    Args:
        method: ``"standard"`` (subtract the mean, divide by the standard deviation) or
            ``"none"`` (identity).

    Attributes (after fitting):
        mean_: (dim,) float64.
        scale_: (dim,) float64, never 0.
    """

    method: str = "standard"
    mean_: np.ndarray | None = field(default=None, repr=False)
    scale_: np.ndarray | None = field(default=None, repr=False)
    _count: int = field(default=0, repr=False)
    _sum: np.ndarray | None = field(default=None, repr=False)
    _sumsq: np.ndarray | None = field(default=None, repr=False)

    def partial_fit(self, x: np.ndarray) -> DimensionScaler:
        """Accumulate the statistics of a batch ``x: (n, dim)``; call :meth:`finish` at the end."""
        if self.method not in SCALING_METHODS:
            raise InputError(f"scaling must be one of {list(SCALING_METHODS)}, got {self.method!r}")
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2:
            raise InputError(f"scaler expects a (n, dim) array, got shape {x.shape}")
        if self._sum is None:
            self._sum = np.zeros(x.shape[1])
            self._sumsq = np.zeros(x.shape[1])
        # Shift by the first batch's mean before squaring: sums of squares of large,
        # nearly constant values would otherwise cancel catastrophically.
        if self.mean_ is None and len(x):
            self.mean_ = x.mean(axis=0)
        shifted = x - (self.mean_ if self.mean_ is not None else 0.0)
        self._sum += shifted.sum(axis=0)
        self._sumsq += np.square(shifted).sum(axis=0)
        self._count += len(x)
        return self

    def finish(self, name: str = "values") -> DimensionScaler:
        """Turn the accumulated statistics into ``mean_`` and ``scale_``.

        Args:
            name: what the vectors are (``"obs"``, ``"action"``), for the warning on
                constant dimensions.
        """
        if self._count == 0 or self._sum is None or self._sumsq is None:
            raise InputError(f"cannot fit the {name} scaler on no data")
        dim = len(self._sum)
        if self.method == "none":
            self.mean_, self.scale_ = np.zeros(dim), np.ones(dim)
        else:
            shift = self.mean_ if self.mean_ is not None else np.zeros(dim)
            mean_shifted = self._sum / self._count
            var = np.maximum(self._sumsq / self._count - np.square(mean_shifted), 0.0)
            std = np.sqrt(var)
            mean = shift + mean_shifted
            constant = std <= 1e-12 * np.maximum(1.0, np.abs(mean))
            if constant.any():
                warnings.warn(
                    f"{name} dimension(s) {np.flatnonzero(constant).tolist()} are constant in the "
                    "data; they get scale 1 and do not affect distances",
                    stacklevel=2,
                )
            self.mean_ = mean
            self.scale_ = np.where(constant, 1.0, std)
        self._sum = self._sumsq = None
        self._count = 0
        return self

    def fit(self, x: np.ndarray, name: str = "values") -> DimensionScaler:
        """Fit on ``x: (n, dim)`` in one call."""
        self.mean_ = None
        return self.partial_fit(x).finish(name)

    @property
    def dim(self) -> int:
        """The number of dimensions the scaler was fitted on."""
        mean, _ = self._fitted()
        return len(mean)

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Scale ``x: (n, dim)``; returns (n, dim) float32 (what FAISS and the discretizers use)."""
        mean, scale = self._fitted()
        x = np.asarray(x)
        if x.ndim != 2 or x.shape[1] != len(mean):
            raise InputError(f"expected an array of shape (n, {len(mean)}), got {x.shape}")
        return ((x - mean) / scale).astype(np.float32)

    def inverse_transform(self, x: np.ndarray) -> np.ndarray:
        """Undo :meth:`transform`; returns (n, dim) float64."""
        mean, scale = self._fitted()
        return np.asarray(x, dtype=np.float64) * scale + mean

    def _fitted(self) -> tuple[np.ndarray, np.ndarray]:
        """``(mean_, scale_)``; RuntimeError if the scaler is not fitted."""
        if self.scale_ is None or self.mean_ is None:
            raise RuntimeError("this scaler is not fitted yet; call fit() or finish() first")
        return self.mean_, self.scale_

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready state (floats written with full precision by ``json``)."""
        mean, scale = self._fitted()
        return {"method": self.method, "mean": mean.tolist(), "scale": scale.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DimensionScaler:
        """Rebuild a fitted scaler from :meth:`to_dict`'s output."""
        try:
            mean = np.asarray(data["mean"], dtype=np.float64)
            scale = np.asarray(data["scale"], dtype=np.float64)
            method = str(data["method"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed scaler record: {exc}") from None
        if mean.shape != scale.shape or mean.ndim != 1 or np.any(scale <= 0):
            raise InputError(
                "malformed scaler record: mean and scale must be equal-length, scale > 0"
            )
        return cls(method=method, mean_=mean, scale_=scale)


@dataclass
class Scaler:
    """The pair of scalers a simulator uses: one for observations, one for actions.

    Discrete actions are never scaled (their stored value is the integer itself, and an
    exact match must stay distance 0 with integer spacing 1).

    Args:
        method: ``"standard"`` or ``"none"``.
        discrete_actions: whether the action space is ``Discrete``.
    """

    method: str = "standard"
    discrete_actions: bool = False
    obs: DimensionScaler = field(default_factory=DimensionScaler)
    action: DimensionScaler = field(default_factory=DimensionScaler)

    def __post_init__(self) -> None:
        if self.method not in SCALING_METHODS:
            raise InputError(
                f"--scaling must be one of {list(SCALING_METHODS)}, got {self.method!r}"
            )
        self.obs.method = self.method
        self.action.method = "none" if self.discrete_actions else self.method

    def partial_fit(self, obs: np.ndarray, action: np.ndarray) -> Scaler:
        """Accumulate a batch: ``obs: (n, obs_dim)``, ``action: (n, act_dim)``."""
        self.obs.partial_fit(obs)
        self.action.partial_fit(action)
        return self

    def finish(self) -> Scaler:
        """Finish fitting both scalers (warns on constant dimensions)."""
        self.obs.finish("obs")
        self.action.finish("action")
        return self

    def transform_obs(self, obs: np.ndarray) -> np.ndarray:
        """``obs: (n, obs_dim)`` → scaled (n, obs_dim) float32."""
        return self.obs.transform(obs)

    def transform_action(self, action: np.ndarray) -> np.ndarray:
        """``action: (n, act_dim)`` → scaled (n, act_dim) float32."""
        return self.action.transform(action)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready state of both scalers."""
        return {
            "method": self.method,
            "discrete_actions": self.discrete_actions,
            "obs": self.obs.to_dict(),
            "action": self.action.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scaler:
        """Rebuild a fitted :class:`Scaler` from :meth:`to_dict`'s output."""
        try:
            scaler = cls(
                method=str(data["method"]), discrete_actions=bool(data["discrete_actions"])
            )
            obs, action = data["obs"], data["action"]
        except (KeyError, TypeError) as exc:
            raise InputError(f"malformed scaler record: missing {exc}") from None
        scaler.obs = DimensionScaler.from_dict(obs)
        scaler.action = DimensionScaler.from_dict(action)
        return scaler
