"""Datasets to export: Pendulum (Box, with infos), CartPole (Discrete), and files (no env)."""

from __future__ import annotations

from pathlib import Path

import pytest

from rehearsal_data.data.sources import IngestOptions, ingest
from tests.data.export.helpers import write_log
from tests.data.helpers import episodes


@pytest.fixture
def pendulum(tmp_path: Path) -> Path:
    """Pendulum-v1: version 1 has 450 steps (3 episodes of 200, the last cut), version 2 +100."""
    path = tmp_path / "pendulum"
    ingest("gym:Pendulum-v1", path, IngestOptions(steps=450, seed=0, keep_info=True))
    ingest("gym:Pendulum-v1", path, IngestOptions(steps=100, seed=1))
    return path


@pytest.fixture
def cartpole(tmp_path: Path) -> Path:
    path = tmp_path / "cartpole"
    ingest("gym:CartPole-v1", path, IngestOptions(episodes=4, seed=0))
    return path


@pytest.fixture
def from_files(tmp_path: Path) -> Path:
    """No env id, inferred spaces; episode 0's observations jump between steps 3 and 4."""
    log = episodes(3, 6, seed=0)
    log["next_obs"][:-1] = log["obs"][1:]  # observations follow on within each episode...
    log["next_obs"][3] += 0.5  # ...except at one step of episode 0
    for end in (5, 11, 17):
        log["next_obs"][end] = log["obs"][end] + 0.1
    path = tmp_path / "files"
    ingest(str(write_log(tmp_path / "log.parquet", log)), path)
    return path
