"""Shared fixtures: every test runs in its own temporary folder, with no network."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

# One thread per test process: the suite runs in two xdist workers on two cores, and two
# workers with two torch threads each make an SAC gradient step ~8x slower (they wait on
# each other's cores). Set before any test builds a model (the env var alone is read only
# when torch starts).
os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Each test gets its own working folder and Minari data folder; nothing reaches a hub.
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
