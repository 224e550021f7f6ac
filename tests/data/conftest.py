"""Fixtures shared by the data wing's tests."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture
def minari_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private Minari data folder, and a socket that fails the test on any connection."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))

    def no_network(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the Minari code tried to reach the network")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    return root
