"""Tiny grids (Pendulum, two configs) and the file a grid is read from: :data:`GRID` to
load and plan, :data:`TINY` to run (a run of it takes seconds)."""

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


#: One seed, 200 real steps a run, small PPO batches, one real evaluation episode.
TINY = """
name = "tiny"
seeds = [0]
budgets = [100]

[envs."Pendulum-v1"]
real_budget = 200
initial_steps = 200

[compile]
cells = 10

[configs.real]
schedule = "real-only"
hp = ["n_steps=100", "batch_size=50", "n_epochs=1"]
eval_episodes = 1
sim_eval_episodes = 0

[configs.rehearse]
algo = "ppo"
schedule = "real:100,sim:200"
hp = ["n_steps=100", "batch_size=50", "n_epochs=1"]
sim_horizon = 10
eval_episodes = 1
sim_eval_episodes = 0

[configs.rehearse.compile]
cells = 4
"""


MORE = '[configs.more]\nschedule = "real:100,sim:400"\n'


def grid_file(tmp_path: Path, text: str = GRID) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path
