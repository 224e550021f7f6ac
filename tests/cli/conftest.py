"""Fixtures of the CLI tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest


@pytest.fixture
def trained_configs(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Replace the trainer by one that records its config and trains nothing.

    ``rehearsal train`` then exits 0 right after building the config, so a test can check
    what the flags made of it without a run.
    """
    configs: list[Any] = []

    class NoRun:
        def __init__(self, config: Any, **_: object) -> None:
            configs.append(config)

        def run(self) -> None:
            raise SystemExit(0)

    monkeypatch.setattr("rehearsal_data.train.trainer.Trainer", NoRun)
    return configs


@pytest.fixture(scope="session")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A Pendulum artifact of 1000 transitions in 20 cells, a Pendulum holdout and a
    CartPole one (other spaces), for ``inspect`` and ``eval-sim``."""
    from rehearsal_data.data.sources.base import IngestOptions
    from rehearsal_data.data.sources.gym import collect
    from tests.sim.simenv_helpers import compiled

    root = tmp_path_factory.mktemp("cli-sim")
    artifact = compiled(root, "Pendulum-v1", steps=1000, cells=20)
    collect("Pendulum-v1", root / "holdout", IngestOptions(steps=400, seed=9))
    collect("CartPole-v1", root / "cartpole", IngestOptions(steps=100, seed=9))
    return {"artifact": artifact.path, "holdout": root / "holdout", "cartpole": root / "cartpole"}
