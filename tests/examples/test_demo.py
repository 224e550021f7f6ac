"""``make demo`` (scripts/demo.sh), run end to end with a small real budget: both runs
spend the same real steps, every one recorded, and the comparison is printed and plotted."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from rehearsal_data.data.store import TransitionStore
from tests.examples.shims import ROOT, script_env

SCRIPT = ROOT / "scripts" / "demo.sh"
BUDGET = 2048


@pytest.mark.slow
def test_the_demo_trains_real_only_and_rehearsing_side_by_side(tmp_path: Path) -> None:
    demo = tmp_path / "demo"
    env = script_env(tmp_path, DEMO_DIR=str(demo), DEMO_BUDGET=str(BUDGET))
    done = subprocess.run(
        ["bash", str(SCRIPT)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stderr[-3000:]
    runs = {n: json.loads((demo / f"{n}.json").read_text()) for n in ("real-only", "rehearsing")}
    assert runs["real-only"]["real_steps"] == runs["rehearsing"]["real_steps"] == BUDGET
    assert runs["real-only"]["sim_steps"] == 0 < runs["rehearsing"]["sim_steps"]
    for name, data in (("real-only", "data-real-only"), ("rehearsing", "data")):
        history = TransitionStore.open(demo / data).history()
        collected, *trained = history[1:]  # version 0 creates the dataset
        assert collected.added_transitions == 2000  # the random policy's
        assert sum(v.added_transitions for v in trained) == BUDGET, name
    # The table: one row per evaluation, both columns filled at 0 and at the budget.
    for steps in ("0", f"{BUDGET:,}"):
        assert re.search(rf"^\s+{steps}\s+-?\d+\.\d\s+-?\d+\.\d$", done.stdout, re.M), steps
    final = re.search(r"^final real return\s+(-?\d+\.\d)\s+(-?\d+\.\d)$", done.stdout, re.M)
    assert final is not None
    assert float(final.group(1)) == pytest.approx(
        runs["real-only"]["eval"]["mean_return"], abs=0.06
    )
    assert (demo / "curves.png").stat().st_size > 10_000
