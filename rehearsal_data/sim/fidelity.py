"""How faithful is the simulator? Its error on held-out real transitions.

Every figure stands beside the same figure for a trivial baseline, so it means something:

- one-step next-observation error (scaled L2) — baseline "the next observation is this
  observation";
- reward error (mean absolute) — baseline "the reward is the stored mean reward";
- termination agreement (share of steps where the simulator's ``terminated`` equals the
  real one) — baseline "always the stored majority";
- nearest-action distance (scaled L2 from the held-out action to the stored action the
  lookup used) — baseline "the mean distance to the cell's stored actions" (what a lookup
  that ignored the action would get);
- whether the uncertainty u(s, a) that pessimism acts on ranks the one-step errors: the
  Spearman rank correlation of u, and of each of its parts, with the next-observation
  error and the reward error of the held-out steps (1: the larger u, the larger the
  error, always; 0: u says nothing about the error);
- open-loop divergence: each held-out episode's actions replayed from its real start, the
  scaled distance between simulated and real observations after ``h`` steps, and the
  error of the ``h``-step return — baselines "the observation stays at the start" and
  "``h`` × the mean reward". An episode the simulator ends early (terminated, dead end)
  keeps its last observation.

Held-out transitions whose observation falls in a cell with no stored transition cannot be
simulated; they are counted (``uncovered``) and left out of the one-step figures.

Example::

    report = evaluate_fidelity(tables, store.read_numpy(version))
    report["one_step"]["next_obs_error"]   # {"sim": 0.21, "baseline": 0.35, ...}
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rehearsal_data.errors import InputError
from rehearsal_data.sim import dynamics
from rehearsal_data.sim.dynamics import SimDynamics, bounded_slices, cell_segments
from rehearsal_data.sim.options import MODEL_OPTIONS, SimEnvConfig
from rehearsal_data.sim.tables import SimTables

__all__ = ["DEFAULT_HORIZONS", "HOLDOUT_COLUMNS", "evaluate_fidelity", "fidelity_from_store"]

DEFAULT_HORIZONS = (1, 5, 10, 25, 50, 100, 250, 1000)
HOLDOUT_COLUMNS = ("episode_id", "step", "obs", "action", "reward", "next_obs", "terminated")
_CHUNK = 4096  # queries per one-step lookup batch (the lookup bounds its own rows)


def fidelity_from_store(
    tables: SimTables,
    holdout_ref: str | Path,
    horizon: int = 100,
    config: SimEnvConfig | None = None,
    seed: int = 0,
    compiled_from: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Open ``PATH[@VERSION]``, check its spaces against the artifact's, evaluate.

    Args:
        tables: the artifact's tables.
        holdout_ref: the held-out dataset, ``PATH[@VERSION]`` (default: latest version).
        horizon, config, seed: as for :func:`evaluate_fidelity`.
        compiled_from: the artifact's ``manifest["dataset"]`` (``path``, ``version``). When
            the holdout is that same dataset, only the transitions added after the
            compiled version are held out (the others are the simulator's own data);
            ``holdout.after_version`` says so in the report.

    Raises:
        InputError: a missing/unknown dataset or version, spaces that differ, no data, or
            the artifact's own dataset with nothing added since it was compiled.
    """
    from rehearsal_data.data.store import TransitionStore, parse_ref

    path, version = parse_ref(str(holdout_ref))
    store = TransitionStore.open(path)
    # The store's own check names both spaces: "<dataset>: the artifact has ... space X,
    # the dataset has Y".
    store.check_spaces(
        tables.observation_space, tables.action_space, what=f"artifact {tables.artifact_id[:12]}"
    )
    version = store.resolve(version)
    data = store.read_numpy(version, columns=list(HOLDOUT_COLUMNS))
    after: int | None = None
    if compiled_from and Path(str(compiled_from.get("path", ""))).resolve() == Path(path).resolve():
        after = int(compiled_from["version"])
        if version <= after:
            raise InputError(
                f"--holdout {holdout_ref}: this is the artifact's own dataset, compiled at version "
                f"{after}; pass a later version (transitions added since) or another dataset"
            )
        # Episode ids are dense and grow with each append, so the rows the artifact never
        # saw are exactly the episodes numbered from its version's episode count on.
        _, seen_episodes = store.count(after)
        keep = data["episode_id"] >= seen_episodes
        data = {name: column[keep] for name, column in data.items()}
    report = evaluate_fidelity(tables, data, horizon=horizon, config=config, seed=seed)
    report["holdout"] = {
        "path": str(path),
        "version": version,
        "after_version": after,
        **report["holdout"],
    }
    return report


def evaluate_fidelity(
    tables: SimTables,
    holdout: dict[str, np.ndarray],
    horizon: int = 100,
    horizons: Sequence[int] = DEFAULT_HORIZONS,
    config: SimEnvConfig | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Fidelity figures of the simulator on held-out real transitions.

    Args:
        tables: the artifact's tables.
        holdout: columns ``episode_id, step, obs (n, obs_dim), action (n, act_dim),
            reward, next_obs, terminated`` as numpy arrays.
        horizon: the longest open-loop horizon; the reported horizons are those of
            ``horizons`` up to it (and ``horizon`` itself).
        horizons: candidate open-loop horizons.
        config: its model is used (:meth:`SimEnvConfig.model`: the lookup, the
            combination, terminations and the weights of u); start, limits and
            pessimism are not. Default: the paper's lookup.
        seed: seeds the draws among tied Discrete transitions or ``k`` nearest.

    Returns:
        ``{"artifact_id", "options": {each of MODEL_OPTIONS},
        "holdout": {...}, "one_step": {..., "uncertainty": {...}}, "open_loop": {...}}``.

    Raises:
        InputError: an empty holdout or a non-positive horizon.
    """
    n = len(holdout["reward"])
    if n == 0:
        raise InputError("--holdout: the held-out dataset holds no transitions")
    if horizon < 1:
        raise InputError(f"--horizon: expected an integer >= 1, got {horizon}")
    base = config or SimEnvConfig()
    cfg = base.model()
    dyn = SimDynamics(tables, cfg)
    rng = np.random.default_rng(seed)
    obs = np.asarray(holdout["obs"], dtype=np.float64).reshape(n, -1)
    action = np.asarray(holdout["action"], dtype=np.float64).reshape(n, -1)
    if obs.shape[1] != tables.obs_dim or action.shape[1] != tables.act_dim:
        raise InputError(
            f"--holdout: expected obs/action widths {tables.obs_dim}/{tables.act_dim}, got {obs.shape[1]}/{action.shape[1]}"
        )
    episodes = np.unique(holdout["episode_id"]).size
    report: dict[str, Any] = {
        "artifact_id": tables.artifact_id,
        "options": {name: cfg.to_dict()[name] for name in MODEL_OPTIONS},
        "holdout": {"transitions": int(n), "episodes": int(episodes)},
    }
    report["one_step"] = _one_step(tables, dyn, holdout, obs, action, rng)
    report["open_loop"] = _open_loop(tables, dyn, holdout, obs, action, horizon, horizons, rng)
    return report


def _pair(sim: np.ndarray, baseline: np.ndarray, baseline_name: str) -> dict[str, Any]:
    if sim.size == 0:
        return {"sim": None, "baseline": None, "baseline_name": baseline_name}
    return {
        "sim": float(np.mean(sim)),
        "baseline": float(np.mean(baseline)),
        "sim_median": float(np.median(sim)),
        "baseline_median": float(np.median(baseline)),
        "baseline_name": baseline_name,
    }


def _actions_for(tables: SimTables, action: np.ndarray) -> np.ndarray:
    return action[:, 0].astype(np.int64) if tables.discrete else action


def _one_step(
    tables: SimTables,
    dyn: SimDynamics,
    h: dict[str, np.ndarray],
    obs: np.ndarray,
    action: np.ndarray,
    rng: np.random.Generator,
) -> dict[str, Any]:
    cells = tables.assign_cells(obs)
    covered = tables.counts[cells] > 0
    idx = np.flatnonzero(covered)
    out: dict[str, Any] = {
        "transitions": int(idx.size),
        "uncovered": int((~covered).sum()),
        "covered_share": float(covered.mean()),
    }
    if idx.size == 0:
        return out
    uniforms = rng.random(idx.size)
    acts = _actions_for(tables, action[idx])
    scaled_now = tables.scale_obs(obs[idx])
    # The simulator's own step (no pessimism, no limits in this config), so that a lookup
    # that combines several stored transitions is scored on what it predicts.
    steps = [
        dyn.step(
            cells[idx[lo : lo + _CHUNK]],
            obs[idx[lo : lo + _CHUNK]],
            np.zeros(min(_CHUNK, idx.size - lo), dtype=np.int64),
            acts[lo : lo + _CHUNK],
            uniforms[lo : lo + _CHUNK],
        )
        for lo in range(0, idx.size, _CHUNK)
    ]
    rows, distance, fallback, predicted, sim_reward, sim_terminal = (
        np.concatenate([getattr(b, name) for b in steps])
        for name in ("rows", "action_distance", "fallback", "next_obs", "reward", "terminated")
    )
    true_next = tables.scale_obs(
        np.asarray(h["next_obs"], dtype=np.float64).reshape(len(obs), -1)[idx]
    )
    sim_err = np.linalg.norm(tables.scale_obs(predicted) - true_next, axis=1)
    stay_err = np.linalg.norm(scaled_now - true_next, axis=1)
    reward = np.asarray(h["reward"], dtype=np.float64)[idx]
    term = np.asarray(h["terminated"], dtype=bool)[idx]
    majority = bool(tables.terminated.mean() > 0.5)
    out["next_obs_error"] = _pair(sim_err, stay_err, "next obs = this obs")
    out["reward_mae"] = _pair(
        np.abs(sim_reward - reward), np.abs(tables.reward.mean() - reward), "mean reward"
    )
    out["termination_agreement"] = _pair(
        (sim_terminal == term).astype(np.float64),
        (term == majority).astype(np.float64),
        "majority",
    )
    # Terminations are rare: agreement is near 1 for a sim that never ends an episode.
    out["terminations"] = {
        "real": int(term.sum()),
        "caught": float(sim_terminal[term].mean()) if term.any() else None,
        "false_alarms": float(sim_terminal[~term].mean()) if (~term).any() else None,
    }
    out["action_distance"] = _pair(
        distance,
        _mean_cell_distance(tables, cells[idx], tables.scale_action(action[idx])),
        "mean over the cell's actions",
    )
    out["discrete_fallbacks"] = int(fallback.sum())
    stitch = np.linalg.norm(scaled_now - tables.rows("scaled_obs", rows), axis=1)
    out["uncertainty"] = _uncertainty_ranks(
        dyn, cells[idx], distance, stitch, sim_err, np.abs(sim_reward - reward)
    )
    return out


def _uncertainty_ranks(
    dyn: SimDynamics,
    cells: np.ndarray,
    distance: np.ndarray,
    stitch: np.ndarray,
    obs_error: np.ndarray,
    reward_error: np.ndarray,
) -> dict[str, Any]:
    """u on the held-out steps, and how well it and each part rank their errors."""
    from scipy.stats import spearmanr

    def constant(x: np.ndarray) -> bool:  # up to float rounding
        return bool(np.ptp(x) <= 1e-9 * max(1.0, float(np.abs(x).max())))

    def rank(x: np.ndarray, err: np.ndarray) -> float | None:
        if x.size < 3 or constant(x) or constant(err):
            return None  # a constant says nothing, and Spearman is undefined for it
        return float(spearmanr(x, err).statistic)

    u = dyn.uncertainty(cells, distance, stitch)
    figures = {"u": u, **dyn.uncertainty.parts(cells, distance, stitch)}
    return {
        "weights": list(dyn.uncertainty.weights),
        "u": {
            "mean": float(u.mean()),
            "median": float(np.median(u)),
            "p90": float(np.percentile(u, 90)),
        },
        "rank_correlation": {
            name: {"next_obs_error": rank(x, obs_error), "reward_error": rank(x, reward_error)}
            for name, x in figures.items()
        },
    }


def _mean_cell_distance(tables: SimTables, cells: np.ndarray, scaled: np.ndarray) -> np.ndarray:
    """(m,) mean scaled distance from each query action to every stored action of its cell."""
    out = np.empty(len(cells))
    # Passes of at most MAX_SEGMENT_ROWS candidate rows: big cells would blow up memory.
    for part in bounded_slices(tables.counts[cells], dynamics.MAX_SEGMENT_ROWS):
        c, q = cells[part], scaled[part]
        lens, _, seg, flat = cell_segments(tables, c)
        d = np.linalg.norm(tables.rows("scaled_action", flat) - q[seg], axis=1)
        out[part] = np.bincount(seg, weights=d, minlength=len(c)) / lens
    return out


def _open_loop(
    tables: SimTables,
    dyn: SimDynamics,
    h: dict[str, np.ndarray],
    obs: np.ndarray,
    action: np.ndarray,
    horizon: int,
    horizons: Sequence[int],
    rng: np.random.Generator,
) -> dict[str, Any]:
    order = np.lexsort((np.asarray(h["step"]), np.asarray(h["episode_id"])))
    ep = np.asarray(h["episode_id"])[order]
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    lengths = np.diff(np.r_[starts, len(ep)])
    real_next = tables.scale_obs(
        np.asarray(h["next_obs"], dtype=np.float64).reshape(len(obs), -1)[order]
    )
    reward = np.asarray(h["reward"], dtype=np.float64)[order]
    acts = _actions_for(tables, action[order])
    start_obs = obs[order][starts]
    cells = tables.assign_cells(start_obs)
    alive = tables.counts[cells] > 0
    report: dict[str, Any] = {
        "episodes": len(starts),
        "uncovered_starts": int((~alive).sum()),
        "horizons": [],
    }
    wanted = sorted({x for x in horizons if x <= horizon} | {horizon})
    sim_episodes = np.flatnonzero(alive)
    if sim_episodes.size == 0:
        return report
    scaled_start = tables.scale_obs(start_obs[sim_episodes])
    cur_cells, cur_obs = cells[sim_episodes], start_obs[sim_episodes].copy()
    sim_scaled = scaled_start.copy()
    running = np.ones(len(sim_episodes), dtype=bool)
    sim_return = np.zeros(len(sim_episodes))
    real_return = np.zeros(len(sim_episodes))
    ep_start, ep_len = starts[sim_episodes], lengths[sim_episodes]
    mean_reward = float(tables.reward.mean())
    for t in range(1, wanted[-1] + 1):
        has_step = ep_len >= t  # the real episode is still going at step t
        if not has_step.any():
            break
        real_rows = ep_start[has_step] + t - 1
        real_return[has_step] += reward[real_rows]
        step_now = np.flatnonzero(running & has_step)
        if step_now.size:
            b = dyn.step(
                cur_cells[step_now],
                cur_obs[step_now],
                np.zeros(step_now.size, dtype=np.int64),
                acts[ep_start[step_now] + t - 1],
                rng.random(step_now.size),
            )
            cur_cells[step_now], cur_obs[step_now] = b.next_cells, b.next_obs
            sim_scaled[step_now] = tables.scale_obs(b.next_obs)
            sim_return[step_now] += b.reward
            running[step_now] = ~(b.terminated | b.truncated)
        if t in wanted:
            sel = np.flatnonzero(has_step)
            target = real_next[ep_start[sel] + t - 1]
            report["horizons"].append(
                {
                    "h": t,
                    "episodes": int(sel.size),
                    "sim_running": float(running[sel].mean()),
                    "obs_error": _pair(
                        np.linalg.norm(sim_scaled[sel] - target, axis=1),
                        np.linalg.norm(scaled_start[sel] - target, axis=1),
                        "obs stays at the start",
                    ),
                    "return_error": _pair(
                        np.abs(sim_return[sel] - real_return[sel]),
                        np.abs(t * mean_reward - real_return[sel]),
                        "h x mean reward",
                    ),
                }
            )
    return report
