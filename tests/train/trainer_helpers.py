"""Small datasets, artifacts and configs for the trainer's tests (seeded, seconds to build)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.compiler import CompileConfig, compile_sim
from rehearsal_data.train.config import TrainConfig

#: Tiny on-policy settings so a phase of a few hundred steps trains at least once.
TINY_PPO = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}


def make_sim(
    root: Path, env_id: str = "Pendulum-v1", steps: int = 1500, cells: int = 40
) -> tuple[Path, Path]:
    """Collect ``steps`` random transitions on ``env_id`` and compile them.

    Returns:
        ``(dataset_path, artifact_path)``.
    """
    data, sim = root / "data", root / "sim0"
    ingest(f"gym:{env_id}", data, IngestOptions(steps=steps, seed=0))
    compile_sim(TransitionStore.open(data), None, sim, CompileConfig(cells=cells, seed=0))
    return data, sim


def tiny_config(
    out: Path, env_id: str = "Pendulum-v1", sim: Path | None = None, **overrides: Any
) -> TrainConfig:
    """A config that trains in seconds."""
    values: dict[str, Any] = {
        "env_id": env_id,
        "out": str(out),
        "sim": str(sim) if sim else None,
        "algo": "ppo",  # TINY_PPO's; a Box artifact would pick SAC (algo="auto")
        "real_budget": 600,
        "schedule": "real:200,sim:400" if sim else "real-only:200",
        "hyperparams": dict(TINY_PPO),
        "eval_episodes": 1,
        # Enough for every evaluation of these short runs (tests of the budget give theirs).
        "eval_budget": 10_000,
        "sim_eval_episodes": 1,
    }
    values.update(overrides)
    return TrainConfig(**values)


def run_transitions(dataset: Path, run_id: str) -> list[int]:
    """Transitions added by each version the run ``run_id`` wrote."""
    store = TransitionStore.open(dataset)
    return [v.added_transitions for v in store.history() if v.source.get("run") == run_id]


def parent_chain(artifact: Path) -> list[str]:
    """The artifact's id followed by its parents' ids, as recorded in the manifests."""
    loaded = SimArtifact.load(artifact)
    return [loaded.artifact_id, *([loaded.parent_id] if loaded.parent_id else [])]


#: Pendulum with episodes of 50 steps: a run's evaluations cost a quarter of Pendulum-v1's.
#: Importable by id in any process (``gym.make`` imports this module first).
SHORT_PENDULUM = "tests.train.trainer_helpers:ShortPendulum-v0"
if "ShortPendulum-v0" not in gym.registry:
    gym.register(
        "ShortPendulum-v0", "gymnasium.envs.classic_control:PendulumEnv", max_episode_steps=50
    )


def train_own_env(root: Path, env_id: str = "tests.own_envs:Drift") -> tuple[Path, dict[str, Any]]:
    """A real-only PPO run of 128 steps on a user's own env class (seconds).

    Returns:
        ``(run_dir, the run's summary)``.
    """
    from rehearsal_data.train.trainer import Trainer

    out = root / "run"
    cfg = tiny_config(out, env_id=env_id, real_budget=128, schedule="real-only:128")
    return out, Trainer(cfg).run()


def crash_in_recompile(monkeypatch: Any, cfg: TrainConfig, n: int = 2, seen: Any = None) -> None:
    """Train ``cfg`` until the process "dies" in its ``n``-th recompile (only the disk
    survives), calling ``seen(trainer)`` at each recompile first; the trainer is restored
    after."""
    import pytest

    from rehearsal_data.train.trainer import Trainer, train

    calls = {"n": 0}
    original = Trainer._after_real_phase

    def crash(self: Trainer) -> None:
        calls["n"] += 1
        if seen is not None:
            seen(self)
        if calls["n"] == n:
            raise KeyboardInterrupt
        original(self)

    monkeypatch.setattr(Trainer, "_after_real_phase", crash)
    with pytest.raises(KeyboardInterrupt):
        train(cfg)
    monkeypatch.setattr(Trainer, "_after_real_phase", original)
