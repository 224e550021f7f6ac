"""Tiny simulators with known dynamics for the env, coverage and fidelity tests.

:func:`line_tables` builds :class:`SimTables` by hand on a "line world": the observation
is a position on a line, its cell is the position rounded (so every cell is known
exactly), scaling is the identity and the action index is the real FAISS one. With it
the tests can name the row each step must take.

:func:`compiled` goes the product's way instead: a real Gymnasium env → the store →
``compile_sim`` → a loaded artifact.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rehearsal_data.sim.action_index import ActionIndex
from rehearsal_data.sim.tables import SimTables

OBS_SPACE = spaces.Box(-10.0, 10.0, (1,), np.float64)
ACT_SPACE = spaces.Box(-1.0, 1.0, (1,), np.float32)

Transition = tuple[
    float, float, float, float, bool, int, int
]  # obs, action, reward, next_obs, terminated, episode, step


def line_tables(
    transitions: list[Transition],
    n_cells: int | None = None,
    action_space: spaces.Space[Any] = ACT_SPACE,
    max_episode_steps: int | None = None,
) -> SimTables:
    """Hand-made tables: cell = round(obs); rows sorted by cell, stable in the given order.

    Args:
        transitions: ``(obs, action, reward, next_obs, terminated, episode_id, step)``.
        n_cells: number of cells (default: enough for every obs and next_obs).
        action_space: Box(-1, 1, (1,)) or a Discrete space.
        max_episode_steps: the "source env's" episode limit.
    """
    arr = np.array(transitions, dtype=np.float64)
    obs, action, reward, next_obs = arr[:, 0:1], arr[:, 1:2], arr[:, 2], arr[:, 3:4]
    cell = np.round(obs[:, 0]).astype(np.int64)
    next_cell = np.round(next_obs[:, 0]).astype(np.int64)
    n_cells = n_cells or int(max(cell.max(), next_cell.max())) + 1
    order = np.argsort(cell, kind="stable")
    offsets = np.concatenate([[0], np.cumsum(np.bincount(cell, minlength=n_cells))]).astype(
        np.int64
    )
    index = ActionIndex.build(action[order].astype(np.float32), offsets)
    return SimTables(
        obs=obs[order],
        action=action[order],
        reward=reward[order],
        next_obs=next_obs[order],
        terminated=arr[order, 4].astype(bool),
        episode_id=arr[order, 5].astype(np.int64),
        step=arr[order, 6].astype(np.int64),
        cell=cell[order],
        next_cell=next_cell[order],
        cell_offsets=offsets,
        scale_obs=lambda x: x,
        scale_action=lambda a: a,
        assign_cells=lambda x: np.clip(np.round(x[:, 0]), 0, n_cells - 1).astype(np.int64),
        search=index.search,
        observation_space=OBS_SPACE,
        action_space=action_space,
        max_episode_steps=max_episode_steps,
        artifact_id="line-world",
    )


def walk(start: int, actions: list[float], episode: int, goal: int = 4) -> list[Transition]:
    """One recorded episode on the line: move by sign(action), reward 10·x + a, end at ``goal``."""
    out: list[Transition] = []
    x = start
    for step, a in enumerate(actions):
        nx = int(np.clip(x + np.sign(a), 0, goal))
        out.append((float(x), a, 10.0 * x + a, float(nx), nx == goal, episode, step))
        x = nx
        if nx == goal:
            break
    return out


def compiled(
    tmp_path: Path,
    env_id: str = "Pendulum-v1",
    steps: int = 2000,
    cells: int = 50,
    seed: int = 0,
    name: str = "sim",
) -> Any:
    """Collect ``steps`` random transitions of ``env_id``, compile them, load the artifact."""
    from rehearsal_data.data.sources.base import IngestOptions
    from rehearsal_data.data.sources.gym import collect
    from rehearsal_data.data.store import TransitionStore
    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    dataset = tmp_path / f"{name}-data"
    collect(env_id, dataset, IngestOptions(steps=steps, seed=seed))
    store = TransitionStore.open(dataset)
    return compile_sim(store, None, tmp_path / name, CompileConfig(cells=cells, seed=seed))
