"""The kill suite: a run killed at any of :mod:`rehearsal_data.killpoints`' points resumes to
the exact real budget, with no transition recorded twice or lost.

Each case kills a tiny run at one point, resumes it, and checks the finished run against
the same run never killed (:func:`_check_finished`). The in-process cases raise
:class:`~rehearsal_data.killpoints.SimulatedKill` at the point; the ``SIGKILL`` cases run
``rehearsal train`` in a subprocess with ``REHEARSAL_TEST_KILL_AT`` set, which is the
real thing (no ``finally`` runs: the journal is left as ``kill -9`` leaves it).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rehearsal_data import killpoints
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.run import RunFolder
from rehearsal_data.train.trainer import train
from tests.train.trainer_helpers import SHORT_PENDULUM, make_sim

REPO = Path(__file__).resolve().parents[2]

#: 3 real phases of 75 steps (each cuts a 50-step episode), 3 simulated ones; evaluations
#: at the start, before the third real phase and at the end.
PPO = {
    "env_id": SHORT_PENDULUM,
    "algo": "ppo",
    "real_budget": 225,
    "schedule": "real:75,sim:75",
    "hyperparams": {"n_steps": 25, "batch_size": 25, "n_epochs": 1},
    "policy_kwargs": {"net_arch": [16]},
    "eval_episodes": 1,
    "sim_eval_episodes": 1,
    "eval_every": 150,
}

#: SAC rehearsing through rollouts: 2 real phases of 75 steps, a round every 25; an
#: evaluation before each real phase and at the end.
SAC = {
    "env_id": SHORT_PENDULUM,
    "algo": "sac",
    "real_budget": 150,
    "schedule": "real:75",
    "hyperparams": {"learning_starts": 25, "batch_size": 16},
    "policy_kwargs": {"net_arch": [16]},
    "rollouts": {"every": 25, "count": 16, "horizon": "2", "ratio": 0.5},
    "eval_episodes": 1,
    "sim_eval_episodes": 1,
}

#: What the run never killed ends with (test_an_unkilled_run_counts_what_the_suite_expects).
#: With the rehearsal guard, PPO ends with its last real phase (S5 could not be judged)
#: and each rehearsal is judged once (kept: these phases have too few episodes to judge).
EXPECTED = {
    "ppo": {"phases": 6, "artifacts_compiled": 3, "sim_steps": 225, "eval_steps": 150},
    "sac": {"phases": 2, "artifacts_compiled": 2, "eval_steps": 150},
    "ppo-guard": {"phases": 5, "artifacts_compiled": 3, "sim_steps": 150, "judged": 2},
    "sac-guard": {"phases": 2, "artifacts_compiled": 2, "eval_steps": 150, "judged": 2},
    # The counterfactual guard (probe = 2) skips S3: phase 3 is its unrehearsed probe.
    "ppo-probe": {"phases": 4, "artifacts_compiled": 3, "sim_steps": 75, "judged": 1, "probes": 1},
    # The real-only twin (probe = 2) acts in the second real phase; no phase follows to
    # judge it.
    "sac-twin": {"phases": 2, "artifacts_compiled": 2, "eval_steps": 150, "probes": 1},
}
GUARD = {"guard": {"mode": "rollback"}}
PROBE = {"guard": {"mode": "counterfactual", "probe": 2}}
TWIN = {"guard": {"mode": "twin", "probe": 2}}
CONFIGS = {
    "ppo": PPO,
    "sac": SAC,
    "ppo-guard": {**PPO, **GUARD},
    "sac-guard": {**SAC, **GUARD},
    "ppo-probe": {**PPO, **PROBE},
    "sac-twin": {**SAC, **TWIN},
}
SUFFIX = {"off": "", "rollback": "-guard", "counterfactual": "-probe", "twin": "-twin"}


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A random-policy dataset and its artifact, copied by each case."""
    return make_sim(tmp_path_factory.mktemp("base"), env_id=SHORT_PENDULUM, steps=300, cells=20)


def _config(root: Path, base: tuple[Path, Path], values: dict[str, Any]) -> TrainConfig:
    data = root / "data"
    shutil.copytree(base[0], data)
    return TrainConfig(**values, sim=str(base[1]), dataset=str(data), out=str(root / "run"))


def _check_finished(summary: dict[str, Any], cfg: TrainConfig) -> None:
    """The resumed run is finished, spent the budget exactly, recorded each transition once,
    and its counters agree with its metrics, its folder and the run never killed."""
    run_id, data = summary["run_id"], Path(str(cfg.dataset))
    assert summary["real_steps"] == cfg.real_budget
    # The dataset: the run's rows, counted in the rows themselves and in the versions' records.
    store = TransitionStore.open(data)
    rows = store.read_numpy(columns=["episode_id", "step", "source"])
    mine = np.char.startswith(rows["source"].astype(str), f"train:{run_id}:")
    assert int(mine.sum()) == cfg.real_budget
    assert sum(v.added_transitions for v in store.history() if v.source.get("run") == run_id) == (
        cfg.real_budget
    )
    pairs = np.stack([rows["episode_id"], rows["step"]], axis=1)
    assert len(np.unique(pairs, axis=0)) == len(pairs), "a transition was recorded twice"
    assert store.count()[0] == len(pairs)
    assert not list((data / "_rehearsal" / "journal").glob("*.arrows")), "a journal was left"
    # The summary, the metrics and the folder.
    folder = RunFolder(Path(cfg.out))
    metrics = folder.read_metrics()
    phases = [r for r in metrics if r["kind"] != "eval"]
    assert [int(r["phase"]) for r in phases] == list(range(summary["phases"]))
    real = [int(r["phase_steps"]) for r in phases if r["kind"] == "real"]
    assert sum(real) == cfg.real_budget == int(phases[-1]["real_steps"])
    if cfg.algo == "ppo":
        assert (
            sum(int(r["phase_steps"]) for r in phases if r["kind"] == "sim")
            == (summary["sim_steps"])
        )
    assert summary["artifacts_compiled"] == len(real)
    assert SimArtifact.load(summary["artifact_path"]).artifact_id == summary["artifact_id"]
    assert summary["dataset_version"] == store.version
    leftovers = [p.name for p in [*folder.checkpoints.iterdir(), *folder.path.iterdir()]]
    assert not [n for n in leftovers if n.endswith((".tmp", ".old"))], leftovers
    assert (folder.best_path / "best.json").is_file()
    state, _ = folder.last_checkpoint() or pytest.fail("no checkpoint")
    assert (state.phases_done, state.real_steps) == (summary["phases"], cfg.real_budget)
    evals = [r for r in metrics if r["kind"] == "eval"]
    assert summary["eval_steps"] == summary["sim_eval_steps"] == 50 * len(evals)
    expected = dict(EXPECTED[cfg.algo + SUFFIX[cfg.guard.mode]])
    if "judged" in expected:
        assert summary["guard"]["kept"] + summary["guard"]["rolled_back"] == expected.pop("judged")
    if "probes" in expected:
        assert summary["guard"]["probes"] == expected.pop("probes")
    assert {k: summary[k] for k in expected} == expected


def _kill(cfg: TrainConfig, point: str, n: int, resume: bool = False) -> None:
    """Run (or resume) ``cfg`` and kill it at the ``n``-th passage of ``point``."""
    killpoints.arm(point, n)
    try:
        with pytest.raises(killpoints.SimulatedKill):
            _resume(cfg) if resume else train(cfg)
    finally:
        killpoints.disarm()


def _resume(cfg: TrainConfig) -> dict[str, Any]:
    return train(TrainConfig(env_id=cfg.env_id, out=cfg.out), resume=True)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_an_unkilled_run_counts_what_the_suite_expects(tmp_path, base, name) -> None:
    """The reference for every case, and resuming the finished run counts nothing again."""
    cfg = _config(tmp_path, base, CONFIGS[name])
    first = train(cfg)
    _check_finished(first, cfg)
    rows = RunFolder(Path(cfg.out)).read_metrics()
    again = _resume(cfg)
    for key in ("real_steps", "sim_steps", "eval_steps", "sim_eval_steps", "phases", "eval"):
        assert again[key] == first[key], key
    assert RunFolder(Path(cfg.out)).read_metrics() == rows


PPO_POINTS = [
    ("setup", 1),  # before the first checkpoint
    ("eval-real", 1),  # the first evaluation
    ("real-step", 60),  # the first real phase: one episode in the journal, one in progress
    ("recompile", 1),  # phase 0 committed, not compiled
    ("recompiled", 1),  # compiled, not checkpointed
    ("checkpoint-model", 2),  # phase 0's checkpoint half written
    ("checkpoint-pointer", 2),  # phase 0's checkpoint complete, not pointed at
    ("sim-step", 40),  # the first simulated phase
    ("eval-sim", 2),  # the evaluation before the third real phase, in the simulator
    ("eval-end", 2),  # that evaluation recorded (best/ kept), not checkpointed
    ("real-step", 200),  # the third real phase
    ("eval-sim", 3),  # the final evaluation
    ("checkpoint-swap", 8),  # the final checkpoint, rewriting the last phase's folder
    ("best-model", 1),  # the first kept policy half written
    ("best-swap", 1),  # the first kept policy written, not renamed into place
]


@pytest.mark.parametrize(("point", "n"), PPO_POINTS, ids=[f"{p}:{n}" for p, n in PPO_POINTS])
def test_ppo_killed_at_a_point_resumes_to_the_exact_budget(tmp_path, base, point, n) -> None:
    cfg = _config(tmp_path, base, PPO)
    _kill(cfg, point, n)
    _check_finished(_resume(cfg), cfg)


SAC_POINTS = [("rollout", 2), ("real-step", 100), ("recompiled", 2)]


@pytest.mark.parametrize(("point", "n"), SAC_POINTS, ids=[f"{p}:{n}" for p, n in SAC_POINTS])
def test_sac_killed_at_a_point_resumes_to_the_exact_budget(tmp_path, base, point, n) -> None:
    cfg = _config(tmp_path, base, SAC)
    _kill(cfg, point, n)
    _check_finished(_resume(cfg), cfg)


GUARD_POINTS = [
    ("ppo-guard", "sim-step", 40),  # the first rehearsal, its snapshot taken
    ("ppo-guard", "real-step", 100),  # the real phase judging it
    ("sac-guard", "real-step", 100),  # SAC's second rehearsing real phase (judged by itself)
    ("ppo-probe", "real-step", 170),  # the unrehearsed probe phase
    ("sac-twin", "real-step", 100),  # the phase the real-only twin acts in
]


@pytest.mark.parametrize(
    ("name", "point", "n"), GUARD_POINTS, ids=[f"{c}-{p}:{n}" for c, p, n in GUARD_POINTS]
)
def test_a_guarded_run_killed_mid_rehearsal_judges_it_once(tmp_path, base, name, point, n) -> None:
    cfg = _config(tmp_path, base, CONFIGS[name])
    _kill(cfg, point, n)
    _check_finished(_resume(cfg), cfg)


def test_a_run_killed_twice_in_a_row_still_resumes(tmp_path, base) -> None:
    """Killed in the first real phase, then again in the resumed run's recompile."""
    cfg = _config(tmp_path, base, PPO)
    _kill(cfg, "real-step", 60)
    _kill(cfg, "recompile", 1, resume=True)
    _check_finished(_resume(cfg), cfg)


def test_a_run_resumed_in_a_simulated_phase_starts_from_the_last_real_states(
    tmp_path, base
) -> None:
    """--sim-start states: killed in the last simulated phase, the resumed one starts from
    the states the last real phase visited, as the killed one did."""
    from rehearsal_data.train.trainer import Trainer

    cfg = _config(tmp_path, base, {**PPO, "sim_options": {"start": "states", "horizon": 10}})
    _kill(cfg, "sim-step", 190)  # the third simulated phase, after the last real one
    resumed = Trainer(TrainConfig(env_id=cfg.env_id, out=cfg.out), resume=True)
    summary = resumed.run()
    rows = TransitionStore.open(Path(str(cfg.dataset))).read_numpy(columns=["obs", "source"])
    visited = rows["obs"][rows["source"] == f"train:{summary['run_id']}:4"]
    assert resumed.sim is not None and len(visited) == 75
    np.testing.assert_array_equal(resumed.sim.start_states, visited)


# ---------------------------------------------------------------------- the real SIGKILL


def _cli_args(cfg: TrainConfig) -> list[str]:
    args = [
        "train", "--env", cfg.env_id, "--sim", str(cfg.sim), "--dataset", str(cfg.dataset),
        "--out", str(cfg.out), "--real-budget", str(cfg.real_budget), "--schedule", cfg.schedule,
        "--eval-episodes", str(cfg.eval_episodes), "--sim-eval-episodes", str(cfg.sim_eval_episodes),
        "--eval-every", str(cfg.eval_every), "--json",
    ]  # fmt: skip
    for key, value in cfg.hyperparams.items():
        args += ["--hp", f"{key}={value}"]
    return args


SIGKILL_POINTS = [
    # The first real phase, mid-episode: one finished episode of it in the journal.
    ("real-step", 60, "cli"),
    # Phase 0's version committed, its journal file not yet removed.
    ("journal-commit", 1, "library"),
    # The final checkpoint: the last phase's folder moved aside, its rewrite not renamed in.
    ("checkpoint-swap", 8, "library"),
]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("point", "n", "resume"), SIGKILL_POINTS, ids=[f"{p}:{n}" for p, n, _ in SIGKILL_POINTS]
)
def test_sigkill_at_a_point_then_resume(tmp_path, base, point, n, resume) -> None:
    cfg = _config(tmp_path, base, {**PPO, "policy_kwargs": {}})
    env = {**os.environ, "OMP_NUM_THREADS": "1", killpoints.ENV_VAR: f"{point}:{n}"}
    killed = subprocess.run(
        [sys.executable, "-m", "cli.main", *_cli_args(cfg)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    # What the kill left, as only a real kill leaves it.
    journals = list((Path(str(cfg.dataset)) / "_rehearsal" / "journal").glob("*.arrows"))
    assert len(journals) == (0 if point == "checkpoint-swap" else 1)
    if point == "checkpoint-swap":
        pointer = json.loads((Path(cfg.out) / "state.json").read_text())["checkpoint"]
        assert not (Path(cfg.out) / "checkpoints" / pointer).exists()
        assert (Path(cfg.out) / "checkpoints" / f"{pointer}.tmp" / "state.json").is_file()
    if resume == "cli":
        env.pop(killpoints.ENV_VAR)
        resumed = subprocess.run(
            [sys.executable, "-m", "cli.main", "train", "--out", str(cfg.out), "--resume", "--json"],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert resumed.returncode == 0, resumed.stderr[-2000:]
        summary = json.loads(resumed.stdout)
    else:
        summary = _resume(cfg)
    _check_finished(summary, cfg)
    history = TransitionStore.open(Path(str(cfg.dataset))).history()
    recovered = [
        v.added_transitions
        for v in history
        if v.source.get("run") == summary["run_id"] and v.source.get("recovered")
    ]
    # The journal's episode is committed once: by recovery, or by the killed commit itself.
    assert recovered == ([50] if point == "real-step" else [])


@pytest.mark.slow
def test_sigkill_with_several_envs_leaving_an_odd_count_resumes_exactly(tmp_path) -> None:
    """2 copies, variable-length episodes: the journal holds an odd number of transitions,
    so the resumed phase ends with one copy stepping alone (RealEnvs.top_up)."""
    data, out = tmp_path / "data", tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", killpoints.ENV_VAR: "real-step:85"}
    cmd = [
        sys.executable, "-m", "cli.main", "train", "--env", "CartPole-v1", "--n-envs", "2",
        "--schedule", "real-only:100", "--real-budget", "200", "--hp", "n_steps=16",
        "--hp", "batch_size=32", "--hp", "n_epochs=1", "--eval-episodes", "0",
        "--dataset", str(data), "--out", str(out), "--seed", "1", "--json",
    ]  # fmt: skip
    killed = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    summary = train(TrainConfig(env_id="CartPole-v1", out=str(out)), resume=True)
    store = TransitionStore.open(data)
    mine = [v for v in store.history() if v.source.get("run") == summary["run_id"]]
    recovered = [v.added_transitions for v in mine if v.source.get("recovered")]
    assert len(recovered) == 1 and recovered[0] % 2 == 1, recovered  # the case under test
    assert summary["real_steps"] == 200 == sum(v.added_transitions for v in mine)
    assert store.count()[0] == 200
