"""The arrays the simulator reads from an artifact, with the few it derives from them.

:class:`SimTables` is the one place that knows the artifact's Python interface
(``docs/architecture.md``, "sim → env: the artifact"); the env, the vector env, coverage
and fidelity read only this. Rows are the artifact's transitions sorted by the cell of
``obs``: rows of cell ``c`` are ``cell_offsets[c]:cell_offsets[c + 1]``.

The tables keep the artifact's own arrays (memory-mapped when the artifact is: shared
between processes, never written) and convert only the rows a step reads
(:meth:`SimTables.rows`). The whole-table float64 views (``obs``, ``scaled_obs``, ...)
are built on first use, for the callers that need every row (coverage, the cell
geometry, the interpolating and joint lookups): a float64 copy of a 10M-row table is
gigabytes of private memory a process stepping the paper's lookup never needs.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.data.spaces import check_supported
from rehearsal_data.errors import InputError

__all__ = ["TABLE_NAMES", "SimTables", "load_tables", "tables_of"]

#: The per-row float64 tables :meth:`SimTables.rows` reads.
TABLE_NAMES = ("obs", "action", "next_obs", "scaled_obs", "scaled_action")

SearchFn = Callable[[np.ndarray, np.ndarray, int], tuple[np.ndarray, np.ndarray]]
ArrayFn = Callable[[np.ndarray], np.ndarray]


class SimTables:
    """An artifact's transition table as numpy arrays, plus scaling, cells and the index.

    Args:
        obs: (n, obs_dim) float64 observations, sorted by cell.
        action: (n, act_dim) float64 actions (a Discrete action is one column).
        reward: (n,) float64.
        next_obs: (n, obs_dim) float64.
        terminated: (n,) bool.
        episode_id: (n,) int64.
        step: (n,) int64 step within the episode (0 = episode start).
        cell: (n,) int64 cell of ``obs`` (non-decreasing).
        next_cell: (n,) int64 cell of ``next_obs``.
        cell_offsets: (n_cells + 1,) int64.
        scale_obs: (m, obs_dim) raw → scaled observations.
        scale_action: (m, act_dim) raw → scaled actions.
        assign_cells: (m, obs_dim) raw observations → (m,) int64 cells.
        search: ``(cells (m,), scaled_actions (m, act_dim), k) -> (rows (m, k), distances)``,
            the nearest stored actions within each cell, rows -1 where a cell has fewer.
        observation_space, action_space: the spaces the artifact was compiled for.
        max_episode_steps: the source env's episode limit, or None.
        artifact_id: the artifact's id.
        coverage: the artifact's per-cell coverage arrays
            (:data:`~rehearsal_data.sim.artifact.COVERAGE_FIELDS`), or None to compute them.
    """

    def __init__(
        self,
        *,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        episode_id: np.ndarray,
        step: np.ndarray,
        cell: np.ndarray,
        next_cell: np.ndarray,
        cell_offsets: np.ndarray,
        scale_obs: ArrayFn,
        scale_action: ArrayFn,
        assign_cells: ArrayFn,
        search: SearchFn,
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        max_episode_steps: int | None = None,
        artifact_id: str = "",
        coverage: dict[str, np.ndarray] | None = None,
    ) -> None:
        check_supported(observation_space, action_space)
        n = len(reward)
        if n == 0:
            raise InputError("simulator: the artifact holds no transitions")
        # float32 or float64 arrays are kept as they are (an artifact's mapped pages);
        # the float64 values a caller sees are the same either way.
        self._obs, self._action = _as_float(obs, n), _as_float(action, n)
        self._next_obs = _as_float(next_obs, n)
        self.reward = np.asarray(reward, dtype=np.float64)
        self.terminated = np.asarray(terminated, dtype=bool)
        self.episode_id = np.asarray(episode_id, dtype=np.int64)
        self.step = np.asarray(step, dtype=np.int64)
        self.cell = np.asarray(cell, dtype=np.int64)
        self.next_cell = np.asarray(next_cell, dtype=np.int64)
        self.cell_offsets = np.asarray(cell_offsets, dtype=np.int64)
        self.observation_space = observation_space
        self.action_space = action_space
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.artifact_id = artifact_id
        self.coverage = coverage
        self._scale_obs, self._scale_action = scale_obs, scale_action
        self._assign_cells, self._search = assign_cells, search

        self.n_rows = n
        self.n_cells = len(self.cell_offsets) - 1
        self.obs_dim = self._obs.shape[1]
        self.act_dim = self._action.shape[1]
        self.discrete = isinstance(action_space, spaces.Discrete)
        #: (n_cells,) int64 stored transitions per cell.
        self.counts = np.diff(self.cell_offsets)
        if self.counts.sum() != n or np.any(self.counts < 0):
            raise InputError(
                f"simulator: cell_offsets cover {int(self.counts.sum())} rows, the table holds {n}"
            )
        valid_next = (self.next_cell >= 0) & (self.next_cell < self.n_cells)
        #: (n,) bool the row leads into a cell with no outgoing transitions.
        self.dead_end = ~valid_next | (
            self.counts[np.clip(self.next_cell, 0, self.n_cells - 1)] == 0
        )
        self._joint_indexes: dict[float, Any] = {}

    @cached_property
    def obs(self) -> np.ndarray:
        """(n, obs_dim) float64 observations (built on first use)."""
        return np.asarray(self._obs, dtype=np.float64)

    @cached_property
    def action(self) -> np.ndarray:
        """(n, act_dim) float64 actions (built on first use)."""
        return np.asarray(self._action, dtype=np.float64)

    @cached_property
    def next_obs(self) -> np.ndarray:
        """(n, obs_dim) float64 next observations (built on first use)."""
        return np.asarray(self._next_obs, dtype=np.float64)

    @cached_property
    def scaled_obs(self) -> np.ndarray:
        """(n, obs_dim) float64 scaled observations (built on first use)."""
        return self.scale_obs(self._obs)

    @cached_property
    def scaled_action(self) -> np.ndarray:
        """(n, act_dim) float64 scaled actions (built on first use)."""
        return self.scale_action(self._action)

    def rows(self, name: str, rows: np.ndarray | slice) -> np.ndarray:
        """Some rows of one of :data:`TABLE_NAMES`, as float64, without building the table.

        Equal to ``getattr(self, name)[rows]`` (scaling is per row), and read from that
        table when it has been built.

        Args:
            name: ``"obs"``, ``"action"``, ``"next_obs"``, ``"scaled_obs"`` or
                ``"scaled_action"``.
            rows: (m,) int row indices, or a slice.

        Returns:
            (m, dim) float64.
        """
        if name not in TABLE_NAMES:
            raise KeyError(f"SimTables.rows: unknown table {name!r}; expected one of {TABLE_NAMES}")
        built = self.__dict__.get(name)
        if built is not None:
            return built[rows]
        if name == "scaled_obs":
            return self.scale_obs(self._obs[rows])
        if name == "scaled_action":
            return self.scale_action(self._action[rows])
        raw: np.ndarray = getattr(self, f"_{name}")
        return np.asarray(raw[rows], dtype=np.float64)

    def scale_obs(self, obs: np.ndarray) -> np.ndarray:
        """(m, obs_dim) raw → (m, obs_dim) float64 scaled observations."""
        return np.asarray(self._scale_obs(np.asarray(obs, dtype=np.float64)), dtype=np.float64)

    def scale_action(self, action: np.ndarray) -> np.ndarray:
        """(m, act_dim) raw → (m, act_dim) float64 scaled actions."""
        return np.asarray(
            self._scale_action(np.asarray(action, dtype=np.float64)), dtype=np.float64
        )

    def assign_cells(self, obs: np.ndarray) -> np.ndarray:
        """(m, obs_dim) raw observations → (m,) int64 cells."""
        return np.asarray(self._assign_cells(np.asarray(obs, dtype=np.float64)), dtype=np.int64)

    def search(
        self, cells: np.ndarray, scaled_actions: np.ndarray, k: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest stored actions in each query's cell (rows -1 past the cell's size)."""
        rows, dist = self._search(np.asarray(cells, dtype=np.int64), scaled_actions, k)
        return np.asarray(rows, dtype=np.int64).reshape(len(cells), k), np.asarray(dist).reshape(
            len(cells), k
        )

    def joint_search(
        self,
        cells: np.ndarray,
        scaled_actions: np.ndarray,
        scaled_obs: np.ndarray,
        weight: float,
        k: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` stored transitions nearest in joint (action, observation) space.

        Within each query's cell, by ``d² = |a - a_i|² + weight·|o - o_i|²`` on scaled
        values, on a :class:`~rehearsal_data.sim.joint_index.JointIndex` built on first use
        for this weight (a FAISS index of the joint vectors whose inverted lists are the
        cells, and matrix products for the batch's crowded cells; ties as described
        there). Rows -1 past the cell's size; distances are ``d`` (not squared).
        """
        index = self._joint_indexes.get(weight)
        if index is None:
            from rehearsal_data.sim.joint_index import JointIndex

            index = self._joint_indexes[weight] = JointIndex(
                self.scaled_action, self.scaled_obs, self.cell_offsets, weight
            )
        return index.search(cells, scaled_actions, scaled_obs, k)

    @classmethod
    def from_artifact(cls, artifact: Any) -> SimTables:
        """Read the tables of a loaded :class:`~rehearsal_data.sim.artifact.SimArtifact`."""
        return cls(**_artifact_arrays(artifact))


def load_tables(artifact: Any) -> tuple[SimTables, Any]:
    """Tables from an artifact, a path to one, or tables already built.

    Returns:
        (tables, the loaded artifact or None when tables were passed).

    Raises:
        InputError: not an artifact (the artifact loader's own message for a bad path).
    """
    if isinstance(artifact, SimTables):
        return artifact, None
    if isinstance(artifact, str | Path):
        from rehearsal_data.sim.artifact import SimArtifact

        artifact = SimArtifact.load(Path(artifact))
    if artifact is None:
        raise InputError("option artifact: required (a SimArtifact or the path to one), got None")
    if not hasattr(artifact, "cell_offsets") or not hasattr(artifact, "search"):
        raise InputError(
            f"option artifact: expected a SimArtifact, the path to one, or SimTables, got {type(artifact).__name__}"
        )
    return tables_of(artifact), artifact


def tables_of(artifact: Any) -> SimTables:
    """Cached tables of an artifact object (built once, shared by every env made from it)."""
    cached = getattr(artifact, "_rehearsal_sim_tables", None)
    if isinstance(cached, SimTables):
        return cached
    tables = SimTables.from_artifact(artifact)
    with contextlib.suppress(AttributeError):  # a slotted artifact: no cache, still correct
        artifact._rehearsal_sim_tables = tables
    return tables


def _as_float(values: Any, n: int) -> np.ndarray:
    """``values`` as an (n, dim) float array, not copied when already float32 or float64."""
    arr = np.asarray(values)
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    return arr.reshape(n, -1)


def _artifact_arrays(artifact: Any) -> dict[str, Any]:
    names = (
        "obs",
        "action",
        "reward",
        "next_obs",
        "terminated",
        "episode_id",
        "step",
        "cell",
        "next_cell",
        "cell_offsets",
    )
    return {
        **{name: getattr(artifact, name) for name in names},
        "scale_obs": artifact.scale_obs,
        "scale_action": artifact.scale_action,
        "assign_cells": artifact.assign_cells,
        "search": artifact.search,
        "observation_space": artifact.observation_space,
        "action_space": artifact.action_space,
        "max_episode_steps": artifact.max_episode_steps,
        "artifact_id": artifact.artifact_id,
        "coverage": getattr(artifact, "coverage", None),
    }
