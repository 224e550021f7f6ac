"""A tiny grid (Pendulum, two configs, three seeds) and the file it is read from."""

from __future__ import annotations

from pathlib import Path

GRID = """
name = "tiny"
seeds = [0, 1, 2]
budgets = [100, 200]

[envs."Pendulum-v1"]
real_budget = 300
initial_steps = 200
plateau = -500

[compile]
cells = 8

[configs.real]
schedule = "real-only"

[configs.rehearse]
schedule = "real:100,sim:400"
sim_horizon = 20
bc_init = true
"""


MORE = '[configs.more]\nschedule = "real:100,sim:400"\n'


def grid_file(tmp_path: Path, text: str = GRID) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path
