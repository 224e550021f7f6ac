"""Why off-policy rehearsal does (not) help: what the critic learns from simulated rollouts.

For a finished (or stopped) ``rehearsal train --algo sac --sim ...`` run on a MuJoCo env
whose observation is ``qpos[1:], qvel`` (Hopper, Walker2d, HalfCheetah), or on Reacher,
from the run's
last checkpoint (policy, critic, normalizer) and last artifact:

1. ``--starts`` start states are drawn from the run's most recent real transitions (as
   the rollouts draw them from the replay buffer).
2. From each, a branched rollout of ``--horizon`` steps runs through the simulator with
   the run's policy, exactly as the trainer's rollouts do; the same actions are then
   replayed on the real env put in the same start state
   (``env.unwrapped.set_state``: x = 0; Reacher: the target at rest).
3. Reported per rollout step h: the reward error ``|r_sim - r_real|``, the state error
   (L2 of the difference in units of the data's per-dimension std, over sqrt(obs_dim);
   and each dimension's mean absolute difference in those units), and the share of
   rollouts still alive in both.
4. The **Bellman target bias** the simulated transitions teach the critic: for the first
   step, ``y = r + γ (1 - done) (min Q(s', a') - α log π(a' | s'))`` with the run's own
   critic and policy, from the simulated outcome and from the real one; mean and std of
   ``y_sim - y_real`` (beside the mean Q(s, a), for scale).
5. The **action response**: at each start, the change of the reward and of the next state
   when the action moves by ``--delta`` along a random direction, in the simulator
   against the real env (Pearson correlation over starts and dimensions; 1: the simulator
   responds to the action as the system does, 0: not at all).
6. The **stitch distance** each step is answered at (how far the rollout's state is
   from the stored transition the step is fitted around, in units of the data's spread:
   what ``--rollout-max-distance`` cuts): its quantiles per step h, its correlation with
   the state error, and for each of ``--cuts`` the share of the rollouts' steps a cut
   there would keep (a rollout ends before its first step above the cut), to choose D.
7. With ``--critic-starts N``, the **critic's bias**: from N of the starts, Q(s, a) for
   an action the policy draws against the soft return that follows on the real env
   (``--critic-steps`` steps; :func:`critic_bias`).

Each figure is computed for the run's own simulator options and for each
``--lookup`` given beside (e.g. ``linear:32``: ``combine="linear", k=32``;
``ensemble:K``: ``learned_model.py``'s ensemble, fitted on the run's last artifact, its
answers clipped to the K nearest stored ones' range when K >= 2; ``preset:NAME``: the
model of ``SIM_PRESETS[NAME]``, e.g. ``preset:default`` beside a run that rehearsed in
stored next observations), on the same starts and actions, so the lever can be read off
directly.

Run (any SAC rehearsal run folder)::

    .venv/bin/python benchmarks/offpolicy_diagnose.py \\
        --run bench/offpolicy-hopper/runs/Hopper-v5/sac-rehearse/seed0/run \\
        --lookup weighted:8 --lookup linear:32 --out benchmarks/results/offpolicy-hopper/diagnose-seed0.json
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import SAC  # noqa: E402

from rehearsal_data.data.policy import MODEL_FILE, NORMALIZER_FILE  # noqa: E402
from rehearsal_data.data.store import TransitionStore  # noqa: E402
from rehearsal_data.errors import InputError  # noqa: E402
from rehearsal_data.sim.artifact import SimArtifact  # noqa: E402
from rehearsal_data.sim.dynamics import END_REASONS, SimDynamics  # noqa: E402
from rehearsal_data.sim.options import SIM_PRESETS  # noqa: E402
from rehearsal_data.sim.tables import SimTables, tables_of  # noqa: E402
from rehearsal_data.train.config import TrainConfig  # noqa: E402
from rehearsal_data.train.normalize import SharedNormalizer, policy_inputs  # noqa: E402
from rehearsal_data.train.run import RunFolder  # noqa: E402

torch.set_num_threads(1)
_DEAD_END = END_REASONS.index("dead_end")


def load_run(run: Path) -> dict[str, Any]:
    """The run's config, last checkpoint (model, normalizer) and last artifact."""
    folder = RunFolder(run)
    cfg = TrainConfig.load(folder.config_path)
    last = folder.last_checkpoint()
    if last is None:
        raise InputError(f"--run {run}: no checkpoint")
    state, directory = last
    model = SAC.load(directory / MODEL_FILE, device="cpu")
    normalizer = None
    if cfg.normalize:
        normalizer = SharedNormalizer(
            model.observation_space.shape,
            float(cfg.hyperparams.get("gamma", 0.99)),
            norm_reward=cfg.normalize_reward,
        )
        normalizer.load(directory / NORMALIZER_FILE)
    where = state.artifact_path or cfg.sim  # a real-only run has none: its critic alone
    return {
        "cfg": cfg,
        "state": state,
        "model": model,
        "normalizer": normalizer,
        "tables": tables_of(SimArtifact.load(Path(where))) if where else None,
    }


def recent_starts(
    cfg: TrainConfig, run_id: str, n: int, recent: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` observations drawn from the run's ``recent`` most recent real transitions."""
    store = TransitionStore.open(Path(cfg.dataset or ""))
    data = store.read_numpy(columns=["obs", "source"])
    mine = np.char.startswith(data["source"].astype(str), f"train:{run_id}:")
    obs = data["obs"][mine][-recent:]
    return obs[rng.integers(0, len(obs), size=n)].astype(np.float64)


def dynamics(tables: SimTables, cfg: TrainConfig, lookup: str | None) -> SimDynamics:
    """The rollouts' transition rule: the run's simulator options, or a lookup beside them."""
    options = dataclasses.replace(
        cfg.sim_options, horizon=None, time_limit=None, start="any", start_states=None
    )
    if lookup:
        combine, _, k = lookup.partition(":")
        if combine == "ensemble":  # learned_model.py's, as rollout_sources.py steps it
            from learned_model import ensemble_dynamics

            return ensemble_dynamics(tables, options, k=int(k or 1))
        if combine == "preset":  # a named preset's model, as --sim-eval-lookup takes it
            if k not in SIM_PRESETS:
                raise InputError(f"--lookup {lookup}: no such preset; one of {list(SIM_PRESETS)}")
            return SimDynamics(tables, options.with_model_of(SIM_PRESETS[k]))
        options = dataclasses.replace(options, combine=combine, k=int(k or options.k))
    return SimDynamics(tables, options)


def put_in_state(env: Any, obs: np.ndarray) -> bool:
    """Put a MuJoCo env in the state ``obs`` shows; False when it cannot.

    Observations ``qpos[1:], qvel`` (Hopper, Walker2d, HalfCheetah) are set with x = 0;
    Reacher's ``cos q, sin q, target, q', fingertip - target`` with the angles from their
    cosines and sines and the target at rest."""
    u = env.unwrapped
    nq = u.model.nq
    if type(u).__name__ == "ReacherEnv":
        angles = np.arctan2(obs[2:4], obs[0:2])
        u.set_state(np.r_[angles, obs[4:6]], np.r_[obs[6:8], 0.0, 0.0])
    else:
        u.set_state(np.r_[0.0, obs[: nq - 1]], obs[nq - 1 :])
    return bool(np.allclose(u._get_obs(), obs, atol=1e-6))


def real_step(env: Any, obs: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """One real step from ``obs`` (state set first); ``(next_obs, reward, terminated)``."""
    put_in_state(env, obs)
    nxt, reward, terminated, _, _ = env.step(action)
    return np.asarray(nxt, dtype=np.float64), float(reward), bool(terminated)


def target(
    model: SAC, normalizer: Any, reward: np.ndarray, nxt: np.ndarray, done: np.ndarray
) -> np.ndarray:
    """SAC's Bellman target with the run's critic and policy (raw reward scale)."""
    with torch.no_grad():
        x = torch.as_tensor(policy_inputs(normalizer, nxt))
        a, logp = model.actor.action_log_prob(x)
        q = torch.min(torch.cat(model.critic(x, a), dim=1), dim=1).values
        v = (q - entropy_coef(model) * logp.reshape(-1)).numpy()
    return reward * reward_scale(normalizer) + float(model.gamma) * (1.0 - done) * v


def entropy_coef(model: SAC) -> float:
    """SAC's entropy coefficient α as it stands (0 for a model without one)."""
    return float(torch.exp(model.log_ent_coef.detach())) if hasattr(model, "log_ent_coef") else 0.0


def reward_scale(normalizer: Any) -> float:
    """What the normalizer multiplies raw rewards by. The critic learned from rewards so
    scaled: its values are in those units, and so is every return set against them."""
    return normalizer.reward_scale() if normalizer is not None else 1.0


def q_values(
    model: SAC, normalizer: Any, obs: np.ndarray, scaled_actions: np.ndarray
) -> np.ndarray:
    with torch.no_grad():
        x = torch.as_tensor(policy_inputs(normalizer, obs))
        a = torch.as_tensor(scaled_actions, dtype=torch.float32)
        return torch.min(torch.cat(model.critic(x, a), dim=1), dim=1).values.numpy()


def diagnose(
    run: dict[str, Any], starts: np.ndarray, lookup: str | None, args: argparse.Namespace
) -> dict[str, Any]:
    cfg, model, normalizer, t = run["cfg"], run["model"], run["normalizer"], run["tables"]
    dyn = dynamics(t, cfg, lookup)
    env = gym.make(cfg.env_id)
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    std = np.maximum(t.obs.std(axis=0), 1e-8)
    cells = t.assign_cells(starts)
    alive_start = t.counts[cells] > 0
    obs_sim, obs_real = starts[alive_start], starts[alive_start].copy()
    cells = cells[alive_start]
    ok = np.array([put_in_state(env, o) for o in obs_real])
    obs_sim, obs_real, cells = obs_sim[ok], obs_real[ok], cells[ok]
    n = len(obs_sim)
    alive = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    per_h = []
    first: dict[str, np.ndarray] = {}
    farthest = np.zeros(n)  # each rollout's largest stitch distance so far
    reached: list[np.ndarray] = []  # per step taken, the farthest up to it
    torch.manual_seed(args.seed)
    for h in range(args.horizon):
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        actions, _ = model.policy.predict(
            policy_inputs(normalizer, obs_sim[idx]), deterministic=False
        )
        actions = np.asarray(actions, dtype=np.float64)
        b = dyn.step(cells[idx], obs_sim[idx], steps[idx], actions, rng.random(len(idx)))
        real = [real_step(env, obs_real[i], a) for i, a in zip(idx, actions, strict=True)]
        r_next = np.array([x[0] for x in real])
        r_rew = np.array([x[1] for x in real])
        r_term = np.array([x[2] for x in real])
        gap = np.abs(b.next_obs - r_next) / std
        err = np.linalg.norm(gap, axis=1) / np.sqrt(starts.shape[1])
        stitch = b.stitch_distance / dyn.uncertainty.obs_scale
        farthest[idx] = np.maximum(farthest[idx], stitch)
        reached.append(farthest[idx].copy())
        per_h.append({
            "h": h + 1, "alive": len(idx) / n,
            "reward_error": float(np.mean(np.abs(b.reward - r_rew))),
            "state_error": float(np.mean(err)),
            "state_error_by_dim": [round(float(x), 4) for x in gap.mean(axis=0)],
            "terminal_disagreement": float(np.mean(b.terminated != r_term)),
            "stitch_distance_quantiles": {
                str(q): float(np.quantile(stitch, q)) for q in (0.25, 0.5, 0.75, 0.9)
            },
            "stitch_state_error_corr": _corr(stitch, err),
        })  # fmt: skip
        if h == 0:
            first = {
                "obs": obs_sim[idx], "actions": actions, "sim_r": b.reward, "sim_next": b.next_obs,
                "sim_done": b.terminated.astype(float), "real_r": r_rew, "real_next": r_next,
                "real_done": r_term.astype(float),
            }  # fmt: skip
        go = ~b.terminated & ~r_term & (b.end_reason != _DEAD_END)
        obs_sim[idx], obs_real[idx] = b.next_obs, r_next
        cells[idx], steps[idx] = b.next_cells, b.steps
        alive[idx] = go
    y_sim = target(model, normalizer, first["sim_r"], first["sim_next"], first["sim_done"])
    y_real = target(model, normalizer, first["real_r"], first["real_next"], first["real_done"])
    q = q_values(model, normalizer, first["obs"], model.policy.scale_action(first["actions"]))
    bias = y_sim - y_real
    response = action_response(dyn, t, env, first["obs"], first["actions"], args.delta, rng)
    env.close()
    taken = np.concatenate(reached)
    return {
        "lookup": lookup or "the run's", "starts": n, "per_step": per_h,
        "kept_share_at_cut": {str(c): float(np.mean(taken <= c)) for c in args.cuts},
        "target_bias_mean": float(bias.mean()), "target_bias_std": float(bias.std()),
        "target_abs_error": float(np.abs(bias).mean()), "mean_q": float(q.mean()),
        **response,
    }  # fmt: skip


def action_response(
    dyn: SimDynamics,
    t: SimTables,
    env: Any,
    obs: np.ndarray,
    actions: np.ndarray,
    delta: float,
    rng: np.random.Generator,
) -> dict[str, float]:
    """Correlation of simulated and real changes of reward and next state under a nudge."""
    low, high = env.action_space.low, env.action_space.high
    direction = rng.normal(size=actions.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    nudged = np.clip(actions + delta * direction * (high - low) / 2, low, high)
    cells = t.assign_cells(obs)
    zeros = np.zeros(len(obs), dtype=np.int64)
    u = np.zeros(len(obs))
    a0, a1 = dyn.step(cells, obs, zeros, actions, u), dyn.step(cells, obs, zeros, nudged, u)
    real0 = [real_step(env, o, a) for o, a in zip(obs, actions, strict=True)]
    real1 = [real_step(env, o, a) for o, a in zip(obs, nudged, strict=True)]
    d_r_sim = a1.reward - a0.reward
    d_r_real = np.array([y[1] - x[1] for x, y in zip(real0, real1, strict=True)])
    d_s_sim = (a1.next_obs - a0.next_obs).ravel()
    d_s_real = np.concatenate([y[0] - x[0] for x, y in zip(real0, real1, strict=True)])

    return {
        "reward_response_corr": _corr(d_r_sim, d_r_real),
        "state_response_corr": _corr(d_s_sim, d_s_real),
        "reward_response_zero_share": float(np.mean(d_r_sim == 0)),
    }


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson's correlation; 0 when either side does not vary."""
    return float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else 0.0


def critic_bias(
    run: dict[str, Any], starts: np.ndarray, steps: int, seed: int
) -> dict[str, float | int]:
    """The critic's value against what the real env pays: from each start, Q(s, a) for an
    action a the policy draws, and the soft return that follows for real, ``r_0 +
    sum_t gamma^t (r_t - alpha log pi(a_t | s_t))`` over ``steps`` real steps (or to a
    termination), the quantity SAC's Q estimates; both in the critic's reward units.
    Positive bias: the critic overestimates."""
    cfg, model, normalizer = run["cfg"], run["model"], run["normalizer"]
    env = gym.make(cfg.env_id, max_episode_steps=steps + 1)
    env.reset(seed=seed)
    torch.manual_seed(seed)
    scale, alpha, gamma = reward_scale(normalizer), entropy_coef(model), float(model.gamma)

    def act(obs: np.ndarray) -> tuple[np.ndarray, float]:
        """A scaled action the policy draws at ``obs``, and its log-probability."""
        with torch.no_grad():
            a, logp = model.actor.action_log_prob(
                torch.as_tensor(policy_inputs(normalizer, obs[None]))
            )
        return a.numpy(), float(logp.reshape(-1)[0])

    q, paid = [], []
    for o in starts:
        if not put_in_state(env, o):
            continue
        a, _ = act(o)
        q.append(float(q_values(model, normalizer, o[None], a)[0]))
        ret, discount, logp = 0.0, 1.0, 0.0  # the first action's entropy is not in Q
        for _ in range(steps):
            obs, reward, terminated, _, _ = env.step(model.policy.unscale_action(a[0]))
            ret += discount * (float(reward) * scale - alpha * logp)
            discount *= gamma
            if terminated:
                break
            a, logp = act(np.asarray(obs, dtype=np.float64))
        paid.append(ret)
    env.close()
    bias = np.asarray(q) - np.asarray(paid)
    return {
        "starts": len(q), "steps": steps, "mean_q": float(np.mean(q)),
        "mean_real_soft_return": float(np.mean(paid)), "bias_mean": float(bias.mean()),
        "bias_std": float(bias.std()),
    }  # fmt: skip


def markdown(results: list[dict[str, Any]]) -> str:
    lines = [
        "| lookup | reward error h=1 / h=H | state error h=1 / h=H | alive at H | target bias (mean ± std) | mean Q | reward / state response corr. |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        a, z = r["per_step"][0], r["per_step"][-1]
        lines.append(
            f"| {r['lookup']} | {a['reward_error']:.3f} / {z['reward_error']:.3f} | "
            f"{a['state_error']:.3f} / {z['state_error']:.3f} | {z['alive']:.2f} | "
            f"{r['target_bias_mean']:+.2f} ± {r['target_bias_std']:.2f} | {r['mean_q']:.1f} | "
            f"{r['reward_response_corr']:.2f} / {r['state_response_corr']:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--run", type=Path, required=True, help="an off-policy rehearsal run folder"
    )
    parser.add_argument("--starts", type=int, default=500)
    parser.add_argument("--recent", type=int, default=20_000)
    parser.add_argument("--horizon", type=int, default=5)
    parser.add_argument(
        "--delta", type=float, default=0.1, help="action nudge, share of the half range"
    )
    parser.add_argument(
        "--lookup", action="append", default=[], help="COMBINE:K beside the run's, e.g. linear:32"
    )
    parser.add_argument(
        "--critic-starts",
        type=int,
        default=0,
        help="also measure the critic against the real soft return from this many starts",
    )
    parser.add_argument("--critic-steps", type=int, default=300)
    parser.add_argument(
        "--cuts",
        type=lambda text: [float(x) for x in text.split(",")],
        default=[0.1, 0.15, 0.2, 0.25, 0.4],
        help="stitch-distance cuts whose kept share of steps to report, e.g. 0.15,0.25",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if not (args.run / "config.json").is_file():
        parser.error(f"--run {args.run}: not a run folder (no config.json)")
    try:
        run = load_run(args.run)
    except InputError as exc:
        parser.error(str(exc))
    if run["tables"] is None and not args.critic_starts:
        parser.error(f"--run {args.run}: no simulator; only --critic-starts measures it")
    rng = np.random.default_rng(args.seed)
    starts = recent_starts(run["cfg"], run["state"].run_id, args.starts, args.recent, rng)
    lookups = [None, *args.lookup] if run["tables"] is not None else []
    try:
        results = [diagnose(run, starts, lookup, args) for lookup in lookups]
    except InputError as exc:
        parser.error(str(exc))
    report = {
        "run": str(args.run), "env_id": run["cfg"].env_id, "real_steps": run["state"].real_steps,
        "command": "benchmarks/offpolicy_diagnose.py " + " ".join(
            f"--lookup {x}" for x in args.lookup
        ) + f" --starts {args.starts} --horizon {args.horizon} --seed {args.seed}"
        + " --cuts " + ",".join(f"{c:g}" for c in args.cuts),
        "results": results,
    }  # fmt: skip
    if args.critic_starts:
        critic = critic_bias(run, starts[: args.critic_starts], args.critic_steps, args.seed)
        report["critic"] = critic
        report["command"] += (
            f" --critic-starts {args.critic_starts} --critic-steps {args.critic_steps}"
        )
        print(
            f"critic: mean Q {critic['mean_q']:.2f}, real soft return "
            f"{critic['mean_real_soft_return']:.2f}, bias {critic['bias_mean']:+.2f} ± "
            f"{critic['bias_std']:.2f} ({critic['starts']} starts, {critic['steps']} steps)"
        )
    print(markdown(results))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
