"""Run a shell script of the project as a user types it, against the code under test."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def script_env(tmp_path: Path, **variables: str) -> dict[str, str]:
    """The environment for a script that calls ``rehearsal`` and ``python``: both shims in
    ``tmp_path/bin`` running this interpreter on the checkout, plus ``variables``."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name, command in (("rehearsal", "-m cli.main "), ("python", "")):
        shim = bin_dir / name
        shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" {command}"$@"\n')
        shim.chmod(0o755)
    return {
        **os.environ,
        "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
        "PYTHONPATH": str(ROOT),
        **variables,
    }
