"""Does a policy exploit the simulator? Its rollouts in the simulator beside the real env.

A policy rehearsing in a model of its data learns to exploit the model's errors: it finds
the states and actions where the simulator is wrong in its favour. Two things show it:

- **return**: the policy does far better in the simulator than in the real env;
- **uncertainty**: along its simulated rollouts the simulator's own uncertainty signal u
  (:mod:`rehearsal_data.sim.uncertainty`, ``info["uncertainty"]`` of every step) is high,
  because the policy steers into thin data.

:func:`check_policy` runs ``episodes`` deterministic episodes of the policy in the
artifact's :class:`~rehearsal_data.sim.env.RehearsalEnv` (episode ``k`` reset with seed
``seed + k``) and, given a real env, as many in the real env (also reset with ``seed +
k``). For every real step it asks the simulator what u it *would* assign to that real
(observation, action): the observation's cell, the lookup and the uncertainty signal of
:class:`~rehearsal_data.sim.dynamics.SimDynamics` — the code path of a simulated step, not
a copy of it. Both parts report returns, lengths and the distribution of u (median, 90th
and 99th percentile, max), the share of steps (and of episodes) with u above a few HALT
thresholds, and the mean action distance. A real observation in a cell with no stored
transition has no u (the simulator cannot take a step there); such steps are counted as
``uncovered``.

Example::

    check = policy_check(tables, "runs/hopper", env_id="Hopper-v5", episodes=5)
    check.sim.returns, check.real.uncertainty        # arrays
    check.to_dict()["sim"]["uncertainty"]["p90"]     # 1.16
    check.verdict()                                  # "simulated return 1912 vs real 172: ..."
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from rehearsal_data.data.spaces import check_same_spaces
from rehearsal_data.errors import InputError
from rehearsal_data.sim.dynamics import (
    END_REASONS,
    WORST_CASE_STEPS,
    SimDynamics,
    episode_limit,
)
from rehearsal_data.sim.env import RehearsalEnv, check_actions
from rehearsal_data.sim.options import SimEnvConfig
from rehearsal_data.sim.tables import SimTables, load_tables

__all__ = [
    "DEFAULT_EPISODES",
    "DEFAULT_MAX_STEPS",
    "THRESHOLDS",
    "PolicyCheck",
    "Rollouts",
    "check_policy",
    "policy_check",
    "real_uncertainty",
]

#: Episodes run in each of the simulator and the real env when not told otherwise.
DEFAULT_EPISODES = 5
#: The HALT thresholds whose exceedance shares are reported.
THRESHOLDS = (0.5, 0.7, 1.0)
#: Episode limit when neither the artifact (source env's ``max_episode_steps``) nor a
#: horizon gives one: an exploiting policy may never make a simulated episode end.
DEFAULT_MAX_STEPS = WORST_CASE_STEPS
#: Relative return gaps (``(sim - real) / max(|sim|, |real|)``) the verdict names.
_SAME, _FAR = 0.1, 0.5

Policy = Callable[[np.ndarray], Any]


@dataclass(frozen=True)
class Rollouts:
    """The episodes of one policy in one env (the simulator or the real env).

    Attributes:
        returns: (episodes,) float64 undiscounted return of each episode.
        lengths: (episodes,) int64 steps of each episode.
        uncertainty: (steps,) float64 u of every step with one, episode after episode:
            every simulated step; every real step whose observation lies in a covered cell.
        action_distance: (steps,) float64 scaled L2 from the proposed to the stored action
            the lookup took, aligned with ``uncertainty``.
        stitch_distance: (steps,) float64 scaled L2 from the current observation to the
            stored transition's (how far the simulator glued it), aligned with
            ``uncertainty``; empty when not measured.
        episode_of: (steps,) int64 the episode of each entry of ``uncertainty``.
        step_of: (steps,) int64 its step within the episode (0-based).
        uncovered: real steps whose observation lies in a cell with no stored transition
            (no u); always 0 in the simulator.
        fallbacks: steps whose Discrete action the cell never saw (nearest value used).
        end_reasons: how many episodes ended for each reason (the simulator's
            ``info["end_reason"]``; ``"terminated"``/``"truncated"``/``"max_steps"`` for
            the real env).
    """

    returns: np.ndarray
    lengths: np.ndarray
    uncertainty: np.ndarray
    action_distance: np.ndarray
    episode_of: np.ndarray
    step_of: np.ndarray
    stitch_distance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    uncovered: int = 0
    fallbacks: int = 0
    end_reasons: dict[str, int] = field(default_factory=dict)

    def summary(self, thresholds: Sequence[float] = THRESHOLDS) -> dict[str, Any]:
        """The figures as plain JSON types.

        ``above[τ]`` is the share of steps with ``u > τ`` (HALT's test), ``episodes_above[τ]``
        the share of episodes with at least one, and ``first_above[τ]`` the median 1-based
        step at which those episodes first exceed τ (where HALT at τ would have ended them),
        or None. Percentiles interpolate linearly (numpy's default).
        """
        u = self.uncertainty
        steps = int(self.lengths.sum())
        out: dict[str, Any] = {
            "episodes": len(self.returns),
            "steps": steps,
            "return": _stats(self.returns),
            "length": _stats(self.lengths),
            "uncertainty": None,
            "above": {},
            "episodes_above": {},
            "first_above": {},
            "action_distance": {"mean": float(self.action_distance.mean()) if u.size else None},
            "stitch_distance": _stitch(self.stitch_distance),
            "uncovered_steps": int(self.uncovered),
            "uncovered_share": float(self.uncovered / steps) if steps else 0.0,
            "action_fallbacks": int(self.fallbacks),
            "end_reasons": dict(self.end_reasons),
        }
        if u.size:
            out["uncertainty"] = {
                "mean": float(u.mean()),
                "median": float(np.median(u)),
                "p90": float(np.percentile(u, 90)),
                "p99": float(np.percentile(u, 99)),
                "max": float(u.max()),
            }
        for tau in thresholds:
            key = f"{tau:g}"
            over = u > tau
            out["above"][key] = float(over.mean()) if u.size else None
            firsts = [
                int(self.step_of[(self.episode_of == e) & over].min()) + 1
                for e in np.unique(self.episode_of[over])
            ]
            out["episodes_above"][key] = len(firsts) / len(self.returns)
            out["first_above"][key] = float(np.median(firsts)) if firsts else None
        return out


@dataclass(frozen=True)
class PolicyCheck:
    """A policy's rollouts in the simulator and (optionally) the real env.

    Attributes:
        artifact_id: the simulator's artifact.
        policy: the policy's description (what ``load_policy`` returned, or given).
        config: the simulator options the simulated episodes ran with.
        seed: episode ``k`` of each part was reset with ``seed + k``.
        max_steps: the longest episode of either part.
        thresholds: the HALT thresholds reported.
        sim: the simulated episodes.
        real: the real episodes, or None without a real env.
        env_id: the real env's id, or None.
    """

    artifact_id: str
    policy: dict[str, Any]
    config: SimEnvConfig
    seed: int
    max_steps: int
    thresholds: tuple[float, ...]
    sim: Rollouts
    real: Rollouts | None = None
    env_id: str | None = None

    def verdict(self) -> str:
        """One plain-language line comparing the simulated and the real returns."""
        sim = self.sim.summary(self.thresholds)
        u = sim["uncertainty"]
        top = f"{max(self.thresholds):g}"
        seen = (
            f"median u {u['median']:.2f}, {100 * sim['above'][top]:.0f}% of steps above {top}"
            if u is not None
            else "no u"
        )
        if self.real is None:
            return (
                f"simulated return {_fmt(sim['return']['mean'])} over "
                f"{sim['length']['mean']:.0f} steps ({seen}); give --env to compare with "
                "the real env"
            )
        s, r = float(self.sim.returns.mean()), float(self.real.returns.mean())
        scale = max(abs(s), abs(r))
        gap = (s - r) / scale if scale > 0 else 0.0
        if gap > _FAR:
            judged = "the policy does far better in the simulator than in reality (exploits it?)"
        elif gap > _SAME:
            judged = "the policy does better in the simulator than in reality"
        elif gap >= -_SAME:
            judged = "about the same in both"
        else:
            judged = "the policy does better in reality than in the simulator"
        return (
            f"simulated return {_fmt(s)} vs real {_fmt(r)} "
            f"(episodes of {self.sim.lengths.mean():.0f} vs {self.real.lengths.mean():.0f} "
            f"steps): {judged}"
        )

    def to_dict(self) -> dict[str, Any]:
        """The report as plain JSON types: ``source`` (the policy's description), the
        options, ``sim``, ``real`` (or None; each :meth:`Rollouts.summary`) and ``verdict``."""
        return {
            "artifact_id": self.artifact_id,
            "source": self.policy,
            "env_id": self.env_id,
            "episodes": len(self.sim.returns),
            "seed": self.seed,
            "max_steps": self.max_steps,
            "lookup": self.config.lookup,
            "next_obs": self.config.next_obs,
            "k": self.config.k,
            "start": self.config.start,
            "horizon_steps": self.config.horizon,
            "thresholds": list(self.thresholds),
            "sim": self.sim.summary(self.thresholds),
            "real": None if self.real is None else self.real.summary(self.thresholds),
            "verdict": self.verdict(),
        }


def policy_check(
    tables: SimTables | Any,
    policy: str,
    env_id: str | None = None,
    episodes: int = DEFAULT_EPISODES,
    config: SimEnvConfig | None = None,
    seed: int = 0,
    algo: str | None = None,
    vecnormalize: str | None = None,
    thresholds: Sequence[float] = THRESHOLDS,
) -> PolicyCheck:
    """Load ``policy`` and, given ``env_id``, the real env; then :func:`check_policy`.

    Args:
        tables: the artifact's tables (or the artifact, or its path).
        policy: what ``rehearsal ingest --policy`` takes: ``"random"``, an SB3 model zip, a
            checkpoint folder or a ``rehearsal train`` run folder (its normalizer is
            applied). A model acts deterministically.
        env_id: the real Gymnasium env (its spaces must be the artifact's), or None for
            the simulated part only.
        episodes, config, seed, thresholds: as for :func:`check_policy`.
        algo, vecnormalize: as for ``ingest`` (the SB3 class; a VecNormalize pickle).

    Raises:
        InputError: an unknown env, an env whose spaces are not the artifact's, a policy
            that cannot be loaded or was made for other spaces, ``episodes < 1``.
    """
    from rehearsal_data.data.env_spec import make_env
    from rehearsal_data.data.policy import load_policy

    _check_episodes(episodes)
    tables, _ = load_tables(tables)
    real_env = None if env_id is None else make_env(env_id, flag="--env ")
    try:
        if real_env is not None:
            check_env_spaces(tables, real_env, f"--env {env_id}")
        # load_policy checks the model's spaces against an env's; the simulator's are the
        # source env's, so it serves when no real env is given.
        spaces_env = real_env if real_env is not None else RehearsalEnv(tables, config=config)
        act, description = load_policy(
            policy,
            spaces_env,
            algo=algo,
            deterministic=policy != "random",
            seed=seed,
            vecnormalize=vecnormalize,
        )
        return check_policy(
            tables,
            act,
            episodes=episodes,
            config=config,
            real_env=real_env,
            seed=seed,
            thresholds=thresholds,
            policy_info=description,
            env_id=env_id,
        )
    finally:
        if real_env is not None:
            real_env.close()


def check_env_spaces(tables: SimTables, env: gym.Env[Any, Any], what: str) -> None:
    """Refuse a real env whose spaces are not the artifact's, naming both.

    Raises:
        InputError: the observation or action spaces differ.
    """
    check_same_spaces(
        (tables.observation_space, tables.action_space),
        (env.observation_space, env.action_space),
        lambda name, mine, theirs: (
            f"{what}: the env's {name} space {theirs} is not the artifact's {mine}"
        ),
    )


def check_policy(
    tables: SimTables | Any,
    act: Policy,
    episodes: int = DEFAULT_EPISODES,
    config: SimEnvConfig | None = None,
    real_env: gym.Env[Any, Any] | None = None,
    seed: int = 0,
    thresholds: Sequence[float] = THRESHOLDS,
    policy_info: dict[str, Any] | None = None,
    env_id: str | None = None,
) -> PolicyCheck:
    """Run a policy in the simulator (and the real env) and measure what it sees.

    Args:
        tables: the artifact's tables (or the artifact, or its path).
        act: the policy: one observation (the env's shape) → one action.
        episodes: episodes in each env (>= 1); episode ``k`` is reset with ``seed + k``.
        config: the simulator's options (lookup, k, start, horizon, time limit; default
            the paper's). With no episode limit from the artifact and no horizon, episodes
            end after :data:`DEFAULT_MAX_STEPS`. Pessimism is switched off: u is measured,
            not acted on.
        real_env: the real env (spaces as the artifact's), or None. Its episodes end at
            its own end or after as many steps as a simulated one may take.
        seed: the seed of the first episode.
        thresholds: HALT thresholds whose exceedance shares are reported.
        policy_info: the policy's description, recorded in the report.
        env_id: the real env's id, recorded in the report.

    Returns:
        The :class:`PolicyCheck`.

    Raises:
        InputError: ``episodes < 1``, a real env with other spaces, an action the
            simulator cannot take.
    """
    _check_episodes(episodes)
    tables, _ = load_tables(tables)
    cfg = dataclasses.replace(config or SimEnvConfig(), pessimism="none")
    max_steps = episode_limit(tables, cfg)
    if max_steps is None:
        cfg = dataclasses.replace(cfg, time_limit=DEFAULT_MAX_STEPS)
        max_steps = DEFAULT_MAX_STEPS
    sim = _simulate(tables, act, episodes, cfg, seed)
    real = None
    if real_env is not None:
        check_env_spaces(tables, real_env, f"--env {env_id}" if env_id else "real env")
        real = _real(tables, act, episodes, cfg, real_env, seed, max_steps)
    return PolicyCheck(
        artifact_id=tables.artifact_id,
        policy=policy_info or {},
        config=cfg,
        seed=seed,
        max_steps=int(max_steps),
        thresholds=tuple(float(t) for t in thresholds),
        sim=sim,
        real=real,
        env_id=env_id,
    )


def real_uncertainty(
    dynamics: SimDynamics, obs: np.ndarray, actions: Any, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The u the simulator would assign to real (observation, action) pairs.

    Each pair goes through the simulator's own step: the observation's cell, the lookup of
    the action in that cell, the uncertainty signal (:meth:`SimDynamics.step`).

    Args:
        dynamics: the simulator's transition rule (its lookup and uncertainty weights).
        obs: (n, obs_dim) real observations.
        actions: (n, *action_shape) the actions taken there.
        seed: seeds the draws among tied stored transitions (Discrete, ``k > 1``), which
            do not change u.

    Returns:
        ``(covered, u, action_distance, fallback, stitch_distance)``: (n,) bool whether
        the observation's cell holds stored transitions, and for the covered pairs only,
        (m,) u, (m,) action distances, (m,) Discrete fallbacks and (m,) stitch distances.
    """
    t = dynamics.tables
    obs = np.asarray(obs, dtype=np.float64).reshape(-1, t.obs_dim)
    acts = check_actions(t, actions, batch=len(obs))
    cells = t.assign_cells(obs)
    covered = t.counts[cells] > 0
    idx = np.flatnonzero(covered)
    if idx.size == 0:
        empty = np.zeros(0)
        return covered, empty, empty, np.zeros(0, dtype=bool), empty
    b = dynamics.step(
        cells[idx],
        obs[idx],
        np.zeros(idx.size, dtype=np.int64),
        acts[idx],
        np.random.default_rng(seed).random(idx.size),
    )
    return covered, b.uncertainty, b.action_distance, b.fallback, b.stitch_distance


# ---------------------------------------------------------------------------- rollouts
def _simulate(
    tables: SimTables, act: Policy, episodes: int, cfg: SimEnvConfig, seed: int
) -> Rollouts:
    env = RehearsalEnv(tables, config=cfg)
    returns, lengths, u, dist, ep_of, step_of, stitch = [], [], [], [], [], [], []
    reasons = dict.fromkeys(END_REASONS[1:], 0)
    fallbacks = 0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += reward
            u.append(info["uncertainty"])
            dist.append(info["action_distance"])
            stitch.append(info["stitch_distance"])
            ep_of.append(k)
            step_of.append(steps)
            fallbacks += bool(info["action_fallback"])
            steps += 1
            done = terminated or truncated
        reasons[info["end_reason"]] += 1
        returns.append(total)
        lengths.append(steps)
    return Rollouts(
        returns=np.asarray(returns, dtype=np.float64),
        lengths=np.asarray(lengths, dtype=np.int64),
        uncertainty=np.asarray(u, dtype=np.float64),
        action_distance=np.asarray(dist, dtype=np.float64),
        episode_of=np.asarray(ep_of, dtype=np.int64),
        step_of=np.asarray(step_of, dtype=np.int64),
        stitch_distance=np.asarray(stitch, dtype=np.float64),
        fallbacks=fallbacks,
        end_reasons={r: n for r, n in reasons.items() if n},
    )


def _real(
    tables: SimTables,
    act: Policy,
    episodes: int,
    cfg: SimEnvConfig,
    env: gym.Env[Any, Any],
    seed: int,
    max_steps: int,
) -> Rollouts:
    # The simulator's own rule, without its episode limits (only u is asked of it).
    dynamics = SimDynamics(tables, dataclasses.replace(cfg, time_limit=None, horizon=None))
    returns, lengths, u, dist, ep_of, step_of, stitch = [], [], [], [], [], [], []
    reasons = {"terminated": 0, "truncated": 0, "max_steps": 0}
    uncovered = fallbacks = 0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        seen: list[np.ndarray] = []
        taken: list[np.ndarray] = []
        total, terminated, truncated = 0.0, False, False
        while not (terminated or truncated) and len(taken) < max_steps:
            action = act(obs)
            seen.append(np.asarray(obs, dtype=np.float64).reshape(-1))
            taken.append(np.asarray(action))
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
        reasons["terminated" if terminated else "truncated" if truncated else "max_steps"] += 1
        covered, u_k, d_k, fb_k, g_k = real_uncertainty(
            dynamics, np.stack(seen), np.stack(taken), seed=seed + k
        )
        uncovered += int((~covered).sum())
        fallbacks += int(fb_k.sum())
        u.append(u_k)
        dist.append(d_k)
        stitch.append(g_k)
        ep_of.append(np.full(u_k.size, k, dtype=np.int64))
        step_of.append(np.flatnonzero(covered))
        returns.append(total)
        lengths.append(len(taken))
    return Rollouts(
        returns=np.asarray(returns, dtype=np.float64),
        lengths=np.asarray(lengths, dtype=np.int64),
        uncertainty=np.concatenate(u).astype(np.float64),
        action_distance=np.concatenate(dist).astype(np.float64),
        episode_of=np.concatenate(ep_of),
        step_of=np.concatenate(step_of).astype(np.int64),
        stitch_distance=np.concatenate(stitch).astype(np.float64),
        uncovered=uncovered,
        fallbacks=fallbacks,
        end_reasons={r: n for r, n in reasons.items() if n},
    )


def _check_episodes(episodes: int) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, int | np.integer) or episodes < 1:
        raise InputError(f"--episodes: expected an integer >= 1, got {episodes!r}")


def _stitch(g: np.ndarray) -> dict[str, float | None]:
    if not g.size:
        return {"median": None, "p90": None}
    return {"median": float(np.median(g)), "p90": float(np.percentile(g, 90))}


def _stats(x: np.ndarray) -> dict[str, Any]:
    return {
        "mean": float(np.mean(x)),
        "min": float(np.min(x)),
        "max": float(np.max(x)),
        "per_episode": [float(v) for v in x],
    }


def _fmt(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"
