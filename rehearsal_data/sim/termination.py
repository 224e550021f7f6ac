"""When a simulated step ends the episode: a rule learned from the stored next states.

By default a step ends the episode when the stored transition it takes did (with ``k > 1``
combines, when the terminating neighbours hold more than half the weight). Terminations
are rare — one step per episode at most — and most envs' (a robot that fell, a pole past
its angle, a rig past a safety limit) are a sharp function of the state reached. A
neighbour's flag answers for a transition that started nearby, not for where this step
lands, and a vote of many neighbours is almost never won by the one or two that
terminated: on held-out Hopper-v5 steps of a SAC run, a vote of 32 neighbours caught
none of 47 real terminations, the nearest neighbour's flag 30% with 3% false alarms.

``terminate="tree"`` instead fits a shallow decision tree (scikit-learn's CART) on the
stored transitions' next observations and termination flags, and asks it at the
simulated next observation. Thresholds on a few coordinates is exactly what such rules
are made of; on the same held-out steps the tree caught 94% of the terminations from the
simulated next states (100% from the real ones), with 0.08% false alarms, fitted in 0.1 s
on 17k transitions. See docs/simulator.md, "When an episode ends".

Example::

    model = TerminationTree.from_tables(tables)   # or .fit(next_obs, terminated)
    ended = model(next_obs)                       # (n,) bool
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["MAX_DEPTH", "MAX_FIT_ROWS", "TerminationTree"]

#: Depth of the tree: up to 2⁸ leaves, room for a few thresholds on each of several
#: coordinates, shallow enough not to memorize single transitions.
MAX_DEPTH = 8
#: A leaf holds at least this many stored transitions.
MIN_LEAF = 5
#: Above this many stored transitions the tree is fitted on a sample: every terminal one
#: (up to half the rows) and the others, each kept row weighted up to stand for its class.
MAX_FIT_ROWS = 500_000


class TerminationTree:
    """A decision tree from next observation to "the episode ended there".

    Build it with :meth:`fit`; call it on a batch of next observations.
    """

    def __init__(self, tree: Any | None, constant: bool) -> None:
        self._tree = tree
        self._constant = constant

    @classmethod
    def fit(cls, next_obs: np.ndarray, terminated: np.ndarray, seed: int = 0) -> TerminationTree:
        """Fit on stored ``next_obs`` (n, obs_dim) and their ``terminated`` (n,) flags.

        Deterministic for a given ``seed`` (the sample above :data:`MAX_FIT_ROWS` and the
        tree's tie-breaking). With no terminal transition (or only terminal ones) there is
        nothing to learn: the tree answers that constant.
        """
        return cls._fit(lambda rows: np.asarray(next_obs)[rows], terminated, seed)

    @classmethod
    def from_tables(cls, tables: Any, seed: int = 0) -> TerminationTree:
        """Fit on a simulator's tables (:class:`~rehearsal_data.sim.tables.SimTables`),
        reading only the rows it fits on (the tables may be an artifact's mapped pages)."""
        return cls._fit(lambda rows: tables.rows("next_obs", rows), tables.terminated, seed)

    @classmethod
    def _fit(
        cls, read: Callable[[np.ndarray | slice], np.ndarray], terminated: np.ndarray, seed: int
    ) -> TerminationTree:
        from sklearn.tree import DecisionTreeClassifier

        flags = np.asarray(terminated, dtype=bool)
        if flags.all() or not flags.any():
            return cls(None, bool(flags.any()))
        keep: np.ndarray | slice = slice(None)  # every row, read without an index copy
        weight = None
        if len(flags) > MAX_FIT_ROWS:
            # Every end if they fill at most half the rows, the rest from the others; each
            # kept row weighted by how many of its class it stands for.
            rng = np.random.default_rng(seed)
            ends, others = np.flatnonzero(flags), np.flatnonzero(~flags)
            n_ends = min(len(ends), MAX_FIT_ROWS // 2)
            n_others = min(len(others), MAX_FIT_ROWS - n_ends)
            keep = np.concatenate(
                [
                    np.sort(rng.choice(rows, size=n, replace=False))
                    for rows, n in ((ends, n_ends), (others, n_others))
                ]
            )
            weight = np.concatenate(
                [np.full(n, len(rows) / n) for rows, n in ((ends, n_ends), (others, n_others))]
            )
        x = np.asarray(read(keep), dtype=np.float32)
        tree = DecisionTreeClassifier(
            max_depth=MAX_DEPTH, min_samples_leaf=MIN_LEAF, random_state=seed
        )
        tree.fit(x, flags[keep], sample_weight=weight)
        return cls(tree, False)

    def __call__(self, next_obs: np.ndarray) -> np.ndarray:
        """(n,) bool: whether each next observation ends the episode."""
        x = np.asarray(next_obs, dtype=np.float32).reshape(len(next_obs), -1)
        if self._tree is None:
            return np.full(len(x), self._constant, dtype=bool)
        return np.asarray(self._tree.predict(x), dtype=bool)
