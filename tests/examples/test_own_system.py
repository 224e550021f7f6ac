"""The worked example of docs/own-system.md, run end to end as the guide runs it.

``examples/own_system/walkthrough.sh`` holds the guide's commands; this test runs that
script with a small real budget and checks what each step left behind.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from examples.own_system.rig_env import EPISODE_TICKS, RigEnv, make_rig
from rehearsal_data.data.store import TransitionStore
from tests.examples.shims import ROOT, script_env

SCRIPT = ROOT / "examples" / "own_system" / "walkthrough.sh"
GUIDE = ROOT / "docs" / "own-system.md"


def test_the_rig_is_a_plain_gymnasium_env() -> None:
    check_env(RigEnv(), skip_render_check=True)
    env = make_rig()
    obs, _ = env.reset(seed=1)
    again, _ = make_rig().reset(seed=1)
    np.testing.assert_array_equal(obs, again)
    ticks, done = 0, False
    while not done:
        obs, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        done, ticks = terminated or truncated, ticks + 1
    assert ticks == EPISODE_TICKS and truncated and not terminated  # at rest it never hits


def test_the_guide_shows_the_scripts_commands() -> None:
    guide = GUIDE.read_text()
    for line in SCRIPT.read_text().splitlines():
        command = line.strip().rstrip("\\").strip()
        if command.startswith(("rehearsal ", "python -m ", "--")):
            # The guide writes the script's folder and env as rig/ and the class's name.
            shown = command.replace('"$RIG_DIR', '"rig').replace('"$ENV"', ENV_SHOWN)
            shown = shown.replace("$((BUDGET / 2))", "1024").replace("$((BUDGET * 2))", "4096")
            shown = shown.replace('"', "").replace("$BUDGET", "2048")
            assert shown in guide, shown


ENV_SHOWN = "examples.own_system.rig_env:RigEnv"


@pytest.mark.slow
def test_the_walkthrough_from_logs_to_a_deployed_policy(tmp_path: Path) -> None:
    # `rehearsal` and `python` as the guide types them, running the code under test.
    env = script_env(tmp_path, RIG_DIR=str(tmp_path / "rig"), RIG_BUDGET="256")
    done = subprocess.run(
        ["bash", str(SCRIPT)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800
    )
    assert done.returncode == 0, done.stderr[-3000:]
    rig = tmp_path / "rig"
    store = TransitionStore.open(rig / "data")
    history = store.history()
    logs, *trained, deployed = history[1:]
    assert logs.added_transitions == 20 * EPISODE_TICKS and logs.source["kind"] == "file"
    assert sum(v.added_transitions for v in trained) == 256  # every real training step
    assert all(v.source.get("run") for v in trained)
    assert deployed.source["kind"] == "run" and deployed.added_episodes == 5
    shown = re.search(r"recorded: \S+ version (\d+) \(\+(\d+) transitions", done.stdout)
    assert shown and int(shown.group(1)) == deployed.version
    assert int(shown.group(2)) == deployed.added_transitions
    assert store.env_id == ENV_SHOWN
    assert (rig / "run" / "best" / "model.zip").is_file()
    assert re.search(r"mean return -?\d+\.\d\d ± \d+\.\d\d over 5 deterministic episodes",
                     done.stdout)  # fmt: skip
