"""Lookups that combine several stored neighbours instead of copying one.

The default lookup answers a proposed action with one stored transition's reward and
change, so near the data the simulated outcome barely depends on the action: moving the
action a little keeps the same nearest neighbour, and the same answer. The two rules here
combine the ``k`` stored transitions nearest to the query (in the lookup's own space:
joint (scaled observation, scaled action) for ``lookup="joint"``, scaled action for
``"action"``, within the current cell), each answering with a reward ``r_i`` and a change
``Δ_i = o'_i − o_i``:

- ``"weighted"``: the inverse-distance weighted mean of their rewards and changes,
  ``Σ w_i·y_i`` with ``w_i ∝ 1 / d_i²`` (``d_i`` the lookup's distance; an exact match
  takes all the weight).
- ``"linear"``: a local linear model. With ``x_i = [a_i − a, √w·(o_i − o)]`` (scaled; ``w``
  the joint lookup's observation weight) and the same weights, a weighted ridge
  regression ``y_i ≈ b + B·x_i`` (ridge ``λ`` on ``B``, none on ``b``) fitted on the ``k``
  neighbours; the prediction at the query is its value at ``x = 0``, the intercept ``b``.
  It moves with the action through the slope ``B``. Where the fit is ill-conditioned
  (fewer than two neighbours, or a weighted Gram matrix ``Σ w_i x̃_i x̃_iᵀ + λI`` of the
  centred inputs whose condition number exceeds :data:`MAX_CONDITION`) the prediction is
  the weighted mean. A large ``λ`` shrinks the slope to 0, which is the weighted mean too.
  With ``bound="neighbours"`` (the default) each predicted quantity is clipped to the
  range of its neighbours' answers: the fit interpolates, it does not extrapolate (an
  unbounded fit compounds along a long simulated episode).

Both answer termination by a weighted vote (terminated when the terminating neighbours
hold more than half of the weight), and both are meant for ``next_obs="delta"``: the next
observation is ``o + Δ``, clipped to the space, in the cell it falls in. The nearest of the
``k`` is still the step's ``row`` (its provenance, action distance and stitch distance).
All of it is a few numpy passes over ``(queries, k)`` arrays: no Python loop per query,
no randomness.

Example::

    model = Interpolator(tables, combine="linear", k=16, lookup="joint")
    p = model.predict(cells, tables.scale_obs(obs), tables.scale_action(actions))
    p.reward, obs + p.change, p.terminated
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rehearsal_data.sim.tables import SimTables

__all__ = ["MAX_CONDITION", "Interpolator", "Prediction", "clip_to_neighbours", "nearest_k"]

#: Above this condition number of the regularized Gram matrix a local fit is not trusted
#: and the weighted mean is used instead.
MAX_CONDITION = 1e6
#: Distances below this count as an exact match (its inverse weight is capped there).
_EXACT = 1e-9
#: (query, neighbour) pairs per pass: bounds the temporaries to ~100 MB at Hopper's width.
_PAIRS_PER_PASS = 1 << 18


@dataclass(frozen=True)
class Prediction:
    """What an interpolating lookup answers for a batch of queries.

    Attributes:
        rows: (n,) int64 the nearest stored transition of each query (its ``row``).
        action_distance: (n,) float64 scaled L2 distance from the proposed action to
            that row's action.
        reward: (n,) float64 predicted reward.
        change: (n, obs_dim) float64 predicted change of the observation, raw units.
        terminated: (n,) bool the weighted vote of the neighbours' terminations.
        fitted: (n,) bool the local linear fit was used (False: the weighted mean, which
            is always the answer of ``"weighted"``).
        neighbours: (n,) int64 how many stored transitions were combined (fewer than
            ``k`` where the cell holds fewer).
    """

    rows: np.ndarray
    action_distance: np.ndarray
    reward: np.ndarray
    change: np.ndarray
    terminated: np.ndarray
    fitted: np.ndarray
    neighbours: np.ndarray


class Interpolator:
    """Combine the ``k`` nearest stored transitions of each query (module docstring).

    Args:
        tables: the artifact's tables (Box actions).
        combine: ``"weighted"`` or ``"linear"``.
        k: neighbours combined per query.
        lookup: the neighbourhood: ``"joint"`` (scaled observation and action) or
            ``"action"`` (scaled action), within the query's cell.
        joint_obs_weight: ``w`` of the joint distance ``d² = |a − a_i|² + w·|o − o_i|²``,
            and of the observation inputs of the linear fit.
        ridge: ``λ`` of the linear fit, in the units of the weighted variance of the
            neighbours' scaled offsets (the weights sum to 1).
    """

    def __init__(
        self,
        tables: SimTables,
        combine: Literal["weighted", "linear"],
        k: int,
        lookup: Literal["action", "joint"] = "joint",
        joint_obs_weight: float = 1.0,
        ridge: float = 0.01,
        bound: Literal["neighbours", "none"] = "neighbours",
    ) -> None:
        self.tables = tables
        self.combine = combine
        self.k = int(k)
        self.lookup = lookup
        self.joint_obs_weight = float(joint_obs_weight)
        self.ridge = float(ridge)
        self.bound = bound
        # What the neighbours answer: reward, then the change of each observation dimension.
        self._targets = np.column_stack([tables.reward, tables.next_obs - tables.obs])
        #: (n, act_dim [+ obs_dim]) the stored rows in the lookup's coordinates, [a, √w·o]:
        #: the inputs of the linear fit, whose norm is the joint distance.
        self._coords = self._query_coords(tables.scaled_obs, tables.scaled_action)

    def predict(
        self, cells: np.ndarray, scaled_obs: np.ndarray, scaled_actions: np.ndarray
    ) -> Prediction:
        """Combine each query's ``k`` nearest stored transitions.

        Args:
            cells: (n,) int64 the queries' cells, each holding stored transitions.
            scaled_obs: (n, obs_dim) float64 scaled observations.
            scaled_actions: (n, act_dim) float64 scaled proposed actions.

        Returns:
            The batch's :class:`Prediction`.
        """
        n = len(cells)
        per_pass = max(1, _PAIRS_PER_PASS // self.k)
        if n <= per_pass:
            return self._predict(cells, scaled_obs, scaled_actions)
        parts = [
            self._predict(*(a[lo : lo + per_pass] for a in (cells, scaled_obs, scaled_actions)))
            for lo in range(0, n, per_pass)
        ]
        return Prediction(
            **{
                f.name: np.concatenate([getattr(p, f.name) for p in parts])
                for f in dataclasses.fields(Prediction)
            }
        )

    def _predict(
        self, cells: np.ndarray, scaled_obs: np.ndarray, scaled_actions: np.ndarray
    ) -> Prediction:
        t, act_dim = self.tables, self.tables.act_dim
        found = nearest_k(
            t, self.lookup, cells, scaled_obs, scaled_actions, self.k, self.joint_obs_weight
        )
        valid = found >= 0
        # Missing neighbours (a cell smaller than k) stand in as the nearest, weight 0.
        rows = np.where(valid, found, found[:, :1])
        x = self._coords[rows] - self._query_coords(scaled_obs, scaled_actions)[:, None, :]
        # Distances recomputed in float64 (FAISS's are float32), so exact matches are exact.
        d2 = np.square(x if self.lookup == "joint" else x[:, :, :act_dim]).sum(axis=2)
        weights = np.where(valid, 1.0 / np.maximum(d2, _EXACT**2), 0.0)
        weights /= weights.sum(axis=1, keepdims=True)

        fitted = np.zeros(len(cells), dtype=bool)
        coef = weights
        if self.combine == "linear":
            coef, fitted = self._linear_coefficients(x, weights, valid)
        # Both rules are linear in the neighbours' answers: Σ coef_i · (r_i, Δ_i).
        targets = self._targets[rows]
        mean = np.matmul(coef[:, None, :], targets)[:, 0]
        if self.combine == "linear" and self.bound == "neighbours":
            # The weighted mean lies within the neighbours' answers; a fit may leave them.
            mean = clip_to_neighbours(mean, targets, valid)
        votes = np.matmul(weights[:, None, :], t.terminated[rows, None].astype(np.float64))
        return Prediction(
            rows=rows[:, 0].astype(np.int64),
            action_distance=np.linalg.norm(x[:, 0, :act_dim], axis=1),
            reward=mean[:, 0].copy(),
            change=mean[:, 1:].copy(),
            terminated=votes[:, 0, 0] > 0.5,
            fitted=fitted,
            neighbours=valid.sum(axis=1).astype(np.int64),
        )

    def _query_coords(self, scaled_obs: np.ndarray, scaled_actions: np.ndarray) -> np.ndarray:
        """``[a, √w·o]`` of the queries, as :attr:`_coords` is of the stored rows."""
        if self.joint_obs_weight == 0:
            return np.asarray(scaled_actions, dtype=np.float64)
        return np.hstack([scaled_actions, np.sqrt(self.joint_obs_weight) * scaled_obs])

    def _linear_coefficients(
        self, x: np.ndarray, weights: np.ndarray, valid: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Weighted ridge fits, one per query, evaluated at the query (``x = 0``), as
        coefficients on the neighbours' answers.

        With the inputs centred on their weighted mean ``x̄`` (``x̃_i = x_i − x̄``), the
        slope is ``B = (X̃ᵀWX̃ + λI)⁻¹ X̃ᵀWY`` and the value at ``x = 0`` is ``ȳ − x̄·B``
        (the intercept is not penalized). That is ``Σ_i c_i·y_i`` with
        ``c_i = w_i·(1 − x̃_i·z)``, ``z = (X̃ᵀWX̃ + λI)⁻¹ x̄``: one solve with one right-hand
        side per query, whatever the number of targets.

        Returns:
            the coefficients (n, k) (the weights themselves where the fit is not
            trusted) and whether each query's are a fit (n,) bool.
        """
        x_bar = np.matmul(weights[:, None, :], x)  # (n, 1, dim)
        xc = x - x_bar
        xw = xc * np.sqrt(weights)[:, :, None]
        gram = np.matmul(xw.transpose(0, 2, 1), xw)
        # The unregularized Gram matrix is PSD, so the regularized one's eigenvalues lie in
        # [λ, trace + λ]: where that bound already keeps the condition number below the
        # limit, the (costly) eigenvalues are not needed.
        bounded = np.trace(gram, axis1=1, axis2=2) + self.ridge <= MAX_CONDITION * self.ridge
        gram += self.ridge * np.eye(x.shape[2])
        enough = valid.sum(axis=1) >= 2
        ok = enough & bounded
        check = np.flatnonzero(enough & ~bounded)
        if check.size:
            eig = np.linalg.eigvalsh(gram[check])  # ascending
            ok[check] = (eig[:, 0] > 0) & (eig[:, -1] <= MAX_CONDITION * eig[:, 0])
        coef = weights.copy()
        if ok.any():
            z = np.linalg.solve(gram[ok], x_bar[ok].transpose(0, 2, 1))  # (m, dim, 1)
            coef[ok] *= 1.0 - np.matmul(xc[ok], z)[:, :, 0]
        return coef, ok


def nearest_k(
    tables: SimTables,
    lookup: str,
    cells: np.ndarray,
    scaled_obs: np.ndarray,
    scaled_actions: np.ndarray,
    k: int,
    joint_obs_weight: float = 1.0,
) -> np.ndarray:
    """Each query's ``k`` nearest stored rows in its cell, (n, k) int64 (-1 past the
    cell's size), in the ``"joint"`` (scaled action and observation) or ``"action"``
    neighbourhood."""
    if lookup == "joint":
        found, _ = tables.joint_search(cells, scaled_actions, scaled_obs, joint_obs_weight, k)
    else:
        found, _ = tables.search(cells, scaled_actions, k)
    return found


def clip_to_neighbours(answer: np.ndarray, targets: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``answer`` (n, q) clipped, quantity by quantity, to the range the valid neighbours'
    ``targets`` (n, k, q) span (``valid`` (n, k) bool): what keeps a fitted answer near
    the data."""
    lo = np.where(valid[:, :, None], targets, np.inf).min(axis=1)
    hi = np.where(valid[:, :, None], targets, -np.inf).max(axis=1)
    return np.clip(answer, lo, hi)
