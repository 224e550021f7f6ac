"""Fixtures of the CLI tests."""

from __future__ import annotations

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
