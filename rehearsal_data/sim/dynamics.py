"""The simulator's transition rule, batched: shared by the env, the vector env and fidelity.

State of one simulated episode: the current cell, the current observation (a stored one,
unless ``next_obs="delta"`` moved it by a stored change) and the step count.
:meth:`SimDynamics.step` takes a batch of those plus a batch of actions and answers with
one stored transition per row of the batch:

- Box actions, ``lookup="action"`` (the paper's): among the rows of the current cell, the
  one whose scaled action is nearest (L2) to the scaled proposed action — one query to
  the artifact's FAISS action index for the whole batch.
- ``lookup="joint"``: nearest in joint (scaled observation, scaled action) space within
  the cell, computed over the concatenated rows of all the batch's cells at once.
- ``k > 1``: one of the ``k`` nearest, drawn with a uniform number per episode; or, with
  ``combine="weighted"`` / ``"linear"``, their rewards and changes combined
  (:class:`~rehearsal_data.sim.interpolate.Interpolator`: no draw, and the step's row is
  the nearest of them).
- Discrete actions: the rows of the cell with that action, one drawn with the uniform; a
  cell that never saw the action falls back to the nearest stored action value (ties
  drawn the same way) and says so (``fallback``).

Randomness enters only through the ``uniforms`` the caller passes (one per episode per
random choice, drawn from that episode's own generator), so a vector env and single envs
seeded alike make the same choices.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from rehearsal_data.errors import InputError
from rehearsal_data.sim.interpolate import Interpolator
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import SimTables
from rehearsal_data.sim.termination import TerminationTree
from rehearsal_data.sim.uncertainty import Uncertainty

__all__ = ["END_REASONS", "SimDynamics", "StepBatch"]

#: Why an episode ended, by code (index): "" means it goes on.
END_REASONS = ("", "terminated", "halted", "dead_end", "horizon", "time_limit")
#: Candidate rows one pass of a segment layout (the Discrete lookup, eval-sim's cell-mean
#: baseline) may lay end to end; a batch whose cells hold more is split. Bounds the
#: temporaries to a few hundred MB however large the cells (4096 queries into cells of
#: 20k rows would otherwise be 8·10^7 rows of each temporary).
MAX_SEGMENT_ROWS = 1 << 21
#: The episode length assumed when neither a horizon nor a time limit bounds an episode
#: (HALT's "worst" reward; eval-sim's policy check ends its episodes there).
WORST_CASE_STEPS = 1000


def time_limit_of(tables: SimTables, config: SimEnvConfig) -> int | None:
    """The time limit ``config`` means: the artifact's episode limit for ``"artifact"``."""
    return tables.max_episode_steps if config.time_limit == "artifact" else config.time_limit


def episode_limit(tables: SimTables, config: SimEnvConfig) -> int | None:
    """Steps a simulated episode may last: the smaller of the horizon and the time limit,
    or None when neither bounds it."""
    limits = [n for n in (config.horizon, time_limit_of(tables, config)) if n is not None]
    return min(limits) if limits else None


def bounded_slices(lens: np.ndarray, max_rows: int) -> list[slice]:
    """Consecutive slices of ``lens`` whose sums stay within ``max_rows`` (a single
    element larger than that gets a slice of its own)."""
    ends = np.cumsum(lens)
    slices, start = [], 0
    while start < len(lens):
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + max_rows, side="right")), start + 1)
        slices.append(slice(start, stop))
        start = stop
    return slices


def cell_segments(tables: SimTables, cells: np.ndarray) -> tuple[np.ndarray, ...]:
    """The stored rows of each query's cell laid end to end, one segment per query.

    Returns:
        ``(lens, seg_start, seg, flat)``: rows per query, where each segment starts, the
        query each laid-out row belongs to, and the table row it is.
    """
    lens = tables.counts[cells]
    ends = np.cumsum(lens)
    seg_start = ends - lens
    seg = np.repeat(np.arange(len(cells)), lens)
    flat = (
        np.arange(ends[-1] if len(ends) else 0)
        - np.repeat(seg_start, lens)
        + np.repeat(tables.cell_offsets[cells], lens)
    )
    return lens, seg_start, seg, flat


_TERMINATED, _HALTED, _DEAD_END, _HORIZON, _TIME_LIMIT = 1, 2, 3, 4, 5


@dataclass(frozen=True)
class StepBatch:
    """What one batched step answers; every array has the batch as first axis.

    Attributes:
        rows: (n,) int64 rows of the artifact's table taken.
        next_obs: (n, obs_dim) float64 the next observations: the rows' stored ones, or
            the current ones moved by the rows' changes (``next_obs="delta"``).
        next_cells: (n,) int64 their cells.
        reward: (n,) float64 reward handed out (stored reward, minus the penalty or the
            HALT reward).
        terminated: (n,) bool stored termination or HALT.
        truncated: (n,) bool dead end, horizon or time limit.
        end_reason: (n,) int8 codes into :data:`END_REASONS`.
        action_distance: (n,) float64 scaled L2 distance between the proposed and the
            stored action.
        stitch_distance: (n,) float64 scaled L2 distance between the current observation
            and the stored transition's observation.
        uncertainty: (n,) float64 the uncertainty signal u(s, a).
        penalty: (n,) float64 what was subtracted from the stored reward.
        fallback: (n,) bool a Discrete action the cell never saw (nearest used instead).
        steps: (n,) int64 the episodes' step counts after this step.
    """

    rows: np.ndarray
    next_obs: np.ndarray
    next_cells: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    end_reason: np.ndarray
    action_distance: np.ndarray
    stitch_distance: np.ndarray
    uncertainty: np.ndarray
    penalty: np.ndarray
    fallback: np.ndarray
    steps: np.ndarray


class SimDynamics:
    """The batched transition rule over one artifact's tables and one config.

    Args:
        tables: the artifact's arrays (:class:`~rehearsal_data.sim.tables.SimTables`).
        config: the env's options.

    Raises:
        InputError: when the config cannot be served by this artifact (no episode starts,
            no start state in a covered cell, ...).
    """

    def __init__(self, tables: SimTables, config: SimEnvConfig) -> None:
        self.tables = tables
        self.config = config
        self.uncertainty = Uncertainty(tables, config.uncertainty_weights)
        self.discrete = tables.discrete
        #: The rule combining the k nearest (combine="weighted"/"linear", Box actions).
        self.interpolator = (
            None
            if config.combine == "draw" or self.discrete
            else Interpolator(
                tables,
                config.combine,
                config.k,
                config.lookup,
                config.joint_obs_weight,
                config.linear_ridge,
                config.linear_bound,
            )
        )
        #: A learned termination rule (terminate="tree"), asked at the next observation.
        self.termination = (
            TerminationTree.from_tables(tables) if config.terminate == "tree" else None
        )
        #: Whether each step consumes one uniform per episode.
        self.random_steps = self.discrete or (config.k > 1 and self.interpolator is None)
        self.time_limit = time_limit_of(tables, config)
        #: Steps an episode may last: the horizon or the time limit (HALT's "worst").
        self.episode_limit = episode_limit(tables, config) or WORST_CASE_STEPS
        #: The lowest stored reward (HALT's "min" and "worst").
        self.min_reward = float(tables.reward.min())
        self._start_rows, self._start_obs, self._start_cells = self._start_candidates()
        space = tables.observation_space
        # next_obs="delta" keeps the observations it makes inside the space's bounds.
        self._obs_low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        self._obs_high = np.asarray(space.high, dtype=np.float64).reshape(-1)

    # ------------------------------------------------------------------ starts
    def _start_candidates(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        t, cfg = self.tables, self.config
        if cfg.start == "states":
            states = np.asarray(cfg.start_states, dtype=np.float64)
            if states.shape[1] != t.obs_dim:
                raise InputError(
                    f"option start_states: expected observations of dimension {t.obs_dim}, got {states.shape[1]}"
                )
            cells = t.assign_cells(states)
            covered = t.counts[cells] > 0
            if not covered.any():
                raise InputError(
                    f"option start_states: none of the {len(states)} states falls in a cell with stored transitions"
                )
            if not covered.all():
                warnings.warn(
                    f"start_states: {int((~covered).sum())} of {len(states)} states fall in cells with no "
                    "stored transitions; they are not used as starts",
                    stacklevel=3,
                )
            return None, states[covered], cells[covered]
        if cfg.start == "episode_starts":
            # The first stored step of each episode: step 0 for data recorded from the
            # start, and still a real start for logs that begin mid-episode.
            order = np.lexsort((t.step, t.episode_id))
            ep = t.episode_id[order]
            rows = np.sort(order[np.r_[True, ep[1:] != ep[:-1]]])
        elif cfg.start == "any":
            rows = np.arange(t.n_rows)
        else:  # "recent": the latest episodes' rows, dataset order = (episode_id, step)
            order = np.lexsort((t.step, t.episode_id))
            rows = np.sort(order[-cfg.recent_n :])
        return rows, t.rows("obs", rows), t.cell[rows]

    @property
    def n_starts(self) -> int:
        """How many start candidates the start distribution draws from."""
        return len(self._start_cells)

    def start(self, uniforms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw start states, one per uniform.

        Args:
            uniforms: (n,) float64 in [0, 1).

        Returns:
            rows (n,) int64 (-1 for a start from ``start_states``), observations
            (n, obs_dim) float64, cells (n,) int64.
        """
        pick = np.minimum((uniforms * self.n_starts).astype(np.int64), self.n_starts - 1)
        rows = (
            np.full(len(pick), -1, dtype=np.int64)
            if self._start_rows is None
            else self._start_rows[pick]
        )
        return rows, self._start_obs[pick], self._start_cells[pick]

    # ------------------------------------------------------------------ lookup
    def lookup(
        self,
        cells: np.ndarray,
        scaled_obs: np.ndarray,
        actions: np.ndarray,
        uniforms: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The stored transition each (cell, observation, action) leads to.

        Args:
            cells: (n,) int64 current cells (each with stored transitions).
            scaled_obs: (n, obs_dim) float64 current observations, scaled
                (``tables.scale_obs``; used by ``lookup="joint"``).
            actions: (n, act_dim) float64 for Box, (n,) int64 for Discrete.
            uniforms: (n,) float64 in [0, 1), used by Discrete and ``k > 1``.

        Returns:
            rows (n,) int64, action distances (n,) float64 (scaled L2), fallback (n,) bool.
        """
        t, cfg = self.tables, self.config
        if self.discrete:
            query = np.asarray(actions, dtype=np.float64).reshape(-1, 1)
        else:
            query = np.asarray(actions, dtype=np.float64).reshape(len(cells), t.act_dim)
        scaled = t.scale_action(query)
        fallback = np.zeros(len(cells), dtype=bool)
        if self.interpolator is not None:
            found = self.interpolator.predict(cells, scaled_obs, scaled)
            return found.rows, found.action_distance, fallback
        if not self.discrete:
            if cfg.lookup == "action":
                found, _ = t.search(cells, scaled, cfg.k)
            else:
                found, _ = t.joint_search(cells, scaled, scaled_obs, cfg.joint_obs_weight, cfg.k)
            if cfg.k == 1:
                rows = found[:, 0].astype(np.int64)
            else:
                valid = (found >= 0).sum(axis=1)
                pick = np.minimum((uniforms * valid).astype(np.int64), valid - 1)
                rows = found[np.arange(len(cells)), pick].astype(np.int64)
        else:
            rows, fallback = self._bounded_discrete_lookup(cells, query, uniforms)
        distance = np.linalg.norm(t.rows("scaled_action", rows) - scaled, axis=1)
        return rows, distance, fallback

    def _bounded_discrete_lookup(
        self, cells: np.ndarray, query: np.ndarray, uniforms: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_discrete_lookup` over consecutive sub-batches of at most
        :data:`MAX_SEGMENT_ROWS` candidate rows each (a lone query may exceed it)."""
        if len(cells) == 1:
            return self._single_discrete_lookup(int(cells[0]), query, float(uniforms[0]))
        lens = self.tables.counts[cells]
        if lens.sum() <= MAX_SEGMENT_ROWS:
            return self._discrete_lookup(cells, query, uniforms)
        parts = [
            self._discrete_lookup(cells[p], query[p], uniforms[p])
            for p in bounded_slices(lens, MAX_SEGMENT_ROWS)
        ]
        return np.concatenate([r for r, _ in parts]), np.concatenate([f for _, f in parts])

    def _single_discrete_lookup(
        self, cell: int, query: np.ndarray, uniform: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_discrete_lookup` for one query, on a view of its cell's contiguous rows
        (a single sub-env's usual case; same answer, tie for tie)."""
        t = self.tables
        lo = int(t.cell_offsets[cell])
        d2 = (t.rows("action", slice(lo, lo + int(t.counts[cell])))[:, 0] - query[0, 0]) ** 2
        best = d2.min()
        tied = np.flatnonzero(d2 == best)
        pick = min(int(uniform * len(tied)), len(tied) - 1)
        return np.array([lo + tied[pick]], dtype=np.int64), np.array([best > 0])

    def _discrete_lookup(
        self, cells: np.ndarray, query: np.ndarray, uniforms: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Discrete actions: a uniform draw among the cell's rows with the proposed action,
        else (``fallback``) among those with the nearest one.

        All rows of all the batch's cells are laid end to end, one segment per query, so
        the whole batch is a few numpy passes instead of a Python loop: each segment's
        minimum, then the pick-th tied row (in row order) through a running count of
        ties — no sort.
        """
        t = self.tables
        _, seg_start, seg, flat = cell_segments(t, cells)
        d2 = (t.rows("action", flat)[:, 0] - query[seg, 0]) ** 2
        best = np.minimum.reduceat(d2, seg_start)
        is_best = d2 == best[seg]
        ties = np.add.reduceat(is_best.astype(np.int64), seg_start)
        pick = np.minimum((uniforms * ties).astype(np.int64), ties - 1)
        running = np.cumsum(is_best)
        before = running[seg_start] - is_best[seg_start]
        return flat[np.searchsorted(running, before + pick + 1)], best > 0

    def halt_rewards(self, steps_after: np.ndarray) -> np.ndarray:
        """The reward of HALT steps that leave episodes at ``steps_after`` steps."""
        cfg, r_min = self.config, self.min_reward
        if cfg.halt_reward == "min":
            return np.full(len(steps_after), r_min)
        if cfg.halt_reward == "worst":
            remaining = np.maximum(self.episode_limit - steps_after + 1, 1)
            return min(r_min, 0.0) * remaining.astype(np.float64)
        return np.full(len(steps_after), float(cfg.halt_reward))

    # ------------------------------------------------------------------ step
    def next_states(
        self, obs: np.ndarray, rows: np.ndarray, change: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where taking stored ``rows`` from observations ``obs`` leads (``next_obs``).

        ``change`` (n, obs_dim), for ``next_obs="delta"``: the change to apply instead of
        the rows' own (an interpolating lookup's prediction).

        Returns:
            next observations (n, obs_dim) float64, their cells (n,) int64, and whether
            each is a dead end (n,) bool: a cell with no stored transitions, or a stored
            row whose next observation has no cell.
        """
        t = self.tables
        if self.config.next_obs == "stored":
            return t.rows("next_obs", rows), t.next_cell[rows], t.dead_end[rows]
        if change is None:
            change = t.rows("next_obs", rows) - t.rows("obs", rows)
        moved = np.asarray(obs, dtype=np.float64) + change
        np.clip(moved, self._obs_low, self._obs_high, out=moved)
        cells = t.assign_cells(moved)
        stored_cell = t.next_cell[rows]
        dead_end = (stored_cell < 0) | (stored_cell >= t.n_cells) | (t.counts[cells] == 0)
        return moved, cells, dead_end

    def step(
        self,
        cells: np.ndarray,
        obs: np.ndarray,
        steps: np.ndarray,
        actions: np.ndarray,
        uniforms: np.ndarray,
    ) -> StepBatch:
        """One simulated step for a batch of episodes.

        The batch is the unit of work: one lookup, one cell assignment for the whole
        batch, so a caller steps thousands of episodes in one call (branched rollouts:
        ``tables.assign_cells`` on the start observations, then ``next_obs`` and
        ``next_cells`` of each step fed back; ``docs/benchmarks.md``, "Batched rollout
        speed").

        Args:
            cells: (n,) int64 current cells: each observation's own (``tables.assign_cells``
                for one from outside, ``next_cells`` after a step), holding stored
                transitions (``tables.counts[cells] > 0``).
            obs: (n, obs_dim) float64 current observations.
            steps: (n,) int64 steps taken so far in each episode.
            actions: (n, act_dim) float64 (Box) or (n,) int64 (Discrete).
            uniforms: (n,) float64 in [0, 1) (ignored unless :attr:`random_steps`).

        Returns:
            The batch's :class:`StepBatch`.
        """
        t, cfg = self.tables, self.config
        scaled_obs = t.scale_obs(obs)
        if self.interpolator is None:
            rows, distance, fallback = self.lookup(cells, scaled_obs, actions, uniforms)
            reward, stored_terminal = t.reward[rows].astype(np.float64), t.terminated[rows]
            change = None
        else:
            query = np.asarray(actions, dtype=np.float64).reshape(len(cells), t.act_dim)
            p = self.interpolator.predict(cells, scaled_obs, t.scale_action(query))
            rows, distance, fallback = p.rows, p.action_distance, np.zeros(len(cells), dtype=bool)
            reward, stored_terminal, change = p.reward, p.terminated, p.change
        stitch = np.linalg.norm(scaled_obs - t.rows("scaled_obs", rows), axis=1)
        u = self.uncertainty(cells, distance, stitch)
        penalty = np.zeros_like(reward)
        if cfg.pessimism == "penalty":
            penalty = cfg.penalty_coef * u
            reward = reward - penalty
        halted = (
            (u > cfg.halt_threshold) if cfg.pessimism == "halt" else np.zeros(len(rows), dtype=bool)
        )
        next_obs, next_cells, dead_end = self.next_states(obs, rows, change)
        if self.termination is not None:
            stored_terminal = self.termination(next_obs)
        new_steps = steps + 1

        # First reason wins: HALT distrusts the stored row altogether, a stored
        # termination is real, a dead end cannot go on, then the two step limits.
        reason = np.zeros(len(rows), dtype=np.int8)
        if self.time_limit is not None:
            reason[new_steps >= self.time_limit] = _TIME_LIMIT
        if cfg.horizon is not None:
            reason[new_steps >= cfg.horizon] = _HORIZON
        reason[dead_end] = _DEAD_END
        reason[stored_terminal] = _TERMINATED
        reason[halted] = _HALTED
        if halted.any():
            reward[halted] = self.halt_rewards(new_steps[halted])
        terminated = (reason == _TERMINATED) | (reason == _HALTED)
        truncated = reason >= _DEAD_END
        return StepBatch(
            rows=rows,
            next_obs=next_obs,
            next_cells=next_cells,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            end_reason=reason,
            action_distance=distance,
            stitch_distance=stitch,
            uncertainty=u,
            penalty=penalty,
            fallback=fallback,
            steps=new_steps,
        )
