"""What a dataset holds, as the public JSON object of ``rehearsal datasets show``.

A library call, so a notebook gets the same figures as the command line::

    from rehearsal_data.data.summary import summarize
    summarize("data/hopper@3")["returns"]["mean"]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rehearsal_data.data.spaces import space_to_dict
from rehearsal_data.data.store import TransitionStore, parse_ref

__all__ = ["episode_returns", "summarize"]


def episode_returns(store: TransitionStore, version: int) -> dict[str, Any]:
    """Return statistics over the complete episodes of ``version``, streaming the table.

    An episode is complete when it starts at step 0 and one of its transitions is
    terminated or truncated. A collection cut by its budget ends truncated, so it counts;
    the later piece of an episode a recorder cut (it starts past step 0) does not.

    Returns:
        ``complete_episodes``, and ``mean``/``std``/``min``/``max`` of their returns
        (None when there is no complete episode).
    """
    _, episodes = store.count(version)
    totals = np.zeros(episodes, dtype=np.float64)
    starts = np.zeros(episodes, dtype=bool)
    ends = np.zeros(episodes, dtype=bool)
    columns = ["episode_id", "step", "reward", "terminated", "truncated"]
    for batch in store.scan(version, columns=columns):
        col = {name: batch.column(name).to_numpy(zero_copy_only=False) for name in columns}
        ep = col["episode_id"]
        if ep.size and ep.max() >= totals.size:  # the store numbers episodes 0..E-1; be safe
            grow = int(ep.max()) + 1 - totals.size
            totals, starts, ends = (
                np.r_[a, np.zeros(grow, a.dtype)] for a in (totals, starts, ends)
            )
        # Episodes are numbered densely, so per-episode sums are one bincount per batch.
        totals += np.bincount(ep, weights=col["reward"], minlength=totals.size)
        starts[ep[col["step"] == 0]] = True
        ends[ep[col["terminated"] | col["truncated"]]] = True
    returns = totals[starts & ends]
    if returns.size == 0:
        return {"complete_episodes": 0, "mean": None, "std": None, "min": None, "max": None}
    return {
        "complete_episodes": int(returns.size),
        "mean": float(returns.mean()),
        "std": float(returns.std()),
        "min": float(returns.min()),
        "max": float(returns.max()),
    }


def summarize(ref: str) -> dict[str, Any]:
    """Everything ``datasets show`` reports about ``PATH[@VERSION]``, as the public JSON object.

    Without ``@VERSION`` it shows the latest version rehearsal wrote: later commits by
    another Delta writer (e.g. polars' ``write_delta``) are listed, marked ``foreign``,
    but not read, as rehearsal neither counts nor appends to them.

    Raises:
        InputError: no dataset at PATH, an unknown version, or one another writer made.
        CorruptDatasetError: a file of the version is missing, truncated or altered.
    """
    path, requested = parse_ref(ref)
    store = TransitionStore.open(path)
    history = store.history()
    own = [v.version for v in history if not v.foreign]
    version = max(own) if requested is None and own else store.resolve(requested)
    transitions, episodes = store.count(version)
    # Hashes the version's files (the scan for the returns then reads them unhashed).
    integrity = store.ensure_intact(version).to_dict()
    del integrity["problems"]
    return {
        "dataset": str(path),
        "version": version,
        "latest_version": store.version,
        "transitions": transitions,
        "episodes": episodes,
        "env_id": store.env_id,
        "observation_space": space_to_dict(store.observation_space),
        "action_space": space_to_dict(store.action_space),
        "spaces_inferred": store.spaces_inferred,
        "versions": [
            v.to_dict()
            for v in history
            if v.version <= version or (v.foreign and requested is None)
        ],
        "returns": episode_returns(store, version),
        "integrity": integrity,
    }
