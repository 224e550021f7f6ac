"""Per-tick logs: the store fields a log does not hold as columns, derived by stated rules.

A rig's log is often one row per control tick — the observation, the action sent, the
reward, and one ``done`` flag — rather than the store's transitions. Two rules turn such
rows into transitions, each chosen by the user, none guessed:

**next_obs from the next row** (``next_obs="next-row"`` / ``"next-row-final"``). Within an
episode (rows ordered by step), row t's ``next_obs`` is row t+1's ``obs``. The last row of
an episode has no next row, so:

- ``next-row``: the last row is a step whose outcome was not logged; it is **dropped**,
  with its flags (the episode then ends without a flag, as a log that stopped does). The
  ingest notes how many rows were dropped and how many of them carried a flag.
- ``next-row-final``: the last row is the **state the episode ended in**, logged after
  the last step; it is not a step itself (its action and reward are not used, and may
  be empty in the log). It becomes
  the previous row's ``next_obs`` and gives that transition its flags.

**A single done column** (Gymnasium's old ``done = terminated or truncated``), resolved by
``done_means``:

- ``terminated``: every done is a terminal state (the episode cannot go on);
- ``truncated``: every done is a cut (time limit, operator stop): bootstrap from it;
- ``auto``: a done on the step that reaches ``max_episode_steps`` (the step numbered
  ``max_episode_steps - 1`` counting from the reset's 0, as Gymnasium's ``TimeLimit``
  counts) is truncated, any earlier done is terminated. A step past the limit is refused:
  the stated limit is then not the log's.

The done rule is applied to the transitions after the next_obs rule, so in
``next-row-final`` the done a final-state row carried is judged at the step that led
into it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehearsal_data.errors import InputError

__all__ = [
    "DONE_MEANINGS",
    "NEXT_OBS_RULES",
    "NextObs",
    "check_limit",
    "episode_last_rows",
    "next_obs_from_rows",
    "resolve_done",
]

#: What a single done column can mean (``--done-means``).
DONE_MEANINGS = ("terminated", "truncated", "auto")
#: Where next_obs comes from (``--next-obs``): a column, or the next row.
NEXT_OBS_RULES = ("column", "next-row", "next-row-final")


def episode_last_rows(episode: np.ndarray) -> np.ndarray:
    """(n,) bool: the row is the last of its episode (rows grouped by episode)."""
    return np.r_[episode[1:] != episode[:-1], True] if len(episode) else np.zeros(0, bool)


@dataclass(frozen=True)
class NextObs:
    """The result of deriving next_obs from the next row.

    Attributes:
        next_obs: (kept, obs_dim) the next observation of each kept row.
        keep: (n,) bool the rows that stay transitions.
        flags_from: (kept,) int64 the row whose flags each kept transition takes (itself,
            or in ``next-row-final`` the final-state row after it).
        dropped: rows that are not transitions (one per episode).
        dropped_flagged: of those, how many carried a flag (``next-row`` loses them).
        episodes_lost: episodes of a single row, left with no transition at all.
    """

    next_obs: np.ndarray
    keep: np.ndarray
    flags_from: np.ndarray
    dropped: int
    dropped_flagged: int
    episodes_lost: int


def next_obs_from_rows(
    episode: np.ndarray, obs: np.ndarray, flagged: np.ndarray, rule: str
) -> NextObs:
    """Row t's next_obs = row t+1's obs within an episode; the last row per ``rule``.

    Args:
        episode: (n,) int64 episode keys, rows grouped by episode and ordered by step.
        obs: (n, obs_dim) observations.
        flagged: (n,) bool whether the row carries any end flag (done, terminated, truncated).
        rule: ``"next-row"`` or ``"next-row-final"`` (see the module's docstring).

    Raises:
        InputError: an unknown rule, or no row left as a transition.
    """
    if rule not in NEXT_OBS_RULES[1:]:
        raise InputError(
            f"next_obs: unknown rule {rule!r}; expected one of {', '.join(NEXT_OBS_RULES)}"
        )
    last = episode_last_rows(episode)
    keep = ~last
    rows = np.flatnonzero(keep)
    next_obs = obs[rows + 1]
    flags_from = rows.copy()
    if rule == "next-row-final":
        # The row before a final state is the episode's last transition: it takes the
        # final row's flags (its own, on a row that is not the last, would be a
        # contradiction the caller's step checks already refuse).
        into_final = last[rows + 1]
        flags_from[into_final] = rows[into_final] + 1
    first = np.r_[True, episode[1:] != episode[:-1]] if len(episode) else np.zeros(0, bool)
    single = first & last
    if not keep.any():
        raise InputError(
            "next_obs from the next row: every episode has a single row, so no row has a "
            "next observation (nothing left to store)"
        )
    return NextObs(
        next_obs=next_obs,
        keep=keep,
        flags_from=flags_from,
        dropped=int(last.sum()),
        dropped_flagged=int((last & flagged).sum()) if rule == "next-row" else 0,
        episodes_lost=int(single.sum()),
    )


def check_limit(step: np.ndarray, max_episode_steps: int, where: str) -> None:
    """Refuse a step past the stated episode limit (the limit is then not the log's).

    Args:
        step: (n,) the steps taken (every row that is a step: in ``next-row`` the dropped
            last rows too, since their action was sent; not a final-state row).
    """
    past = step >= max_episode_steps
    if past.any():
        row = int(np.argmax(past))
        raise InputError(
            f"{where}: --done-means auto with --max-episode-steps {max_episode_steps}: a step "
            f"numbered {int(step[row])} is past the limit (steps count from 0, the last "
            f"allowed is {max_episode_steps - 1}); the limit is not this log's"
        )


def resolve_done(
    done: np.ndarray, step: np.ndarray, means: str, max_episode_steps: int | None, where: str
) -> tuple[np.ndarray, np.ndarray]:
    """(terminated, truncated) from one done flag per transition.

    Args:
        done: (n,) bool.
        step: (n,) int64 each transition's step, counted from the episode's reset (0).
        means: ``"terminated"``, ``"truncated"`` or ``"auto"``.
        max_episode_steps: the episode limit ``auto`` judges by (required for it).
        where: the file, for messages.

    Raises:
        InputError: an unknown meaning, ``auto`` without a limit, or a step past the limit.
    """
    if means == "terminated":
        return done.copy(), np.zeros_like(done)
    if means == "truncated":
        return np.zeros_like(done), done.copy()
    if means != "auto":
        raise InputError(f"--done-means {means!r}: expected one of {', '.join(DONE_MEANINGS)}")
    if max_episode_steps is None:
        raise InputError(
            "--done-means auto needs --max-episode-steps N (the episode limit a done at "
            "step N-1 is the truncation of)"
        )
    check_limit(step, max_episode_steps, where)
    at_limit = step == max_episode_steps - 1
    return done & ~at_limit, done & at_limit
