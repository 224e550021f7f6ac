"""kill -9 in the middle of a real phase loses no recorded transition; --resume finishes the budget."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.trainer import train
from tests.train.trainer_helpers import run_transitions

REPO = Path(__file__).resolve().parents[2]


def _journal_sizes(data: Path) -> dict[str, int]:
    journal = data / "_rehearsal" / "journal"
    if not journal.is_dir():
        return {}
    return {p.name: p.stat().st_size for p in journal.glob("*.arrows")}


def _phases_done(out: Path) -> int:
    try:
        return int(json.loads((out / "state.json").read_text())["phases_done"])
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return -1


def _kill_inside_phase_1(cmd: list[str], data: Path, out: Path) -> None:
    """Run ``cmd``; SIGKILL it once phase 0 is checkpointed and phase 1's journal has grown."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        first_seen: dict[str, int] = {}
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if _phases_done(out) >= 1:
                sizes = _journal_sizes(data)
                for name, size in sizes.items():
                    first_seen.setdefault(name, size)
                if any(size > first_seen[name] + 3000 for name, size in sizes.items()):
                    break
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
        if proc.stderr:
            proc.stderr.close()


@pytest.mark.slow
def test_sigkill_mid_phase_then_resume_spends_the_budget_exactly(tmp_path: Path) -> None:
    data, out = tmp_path / "data", tmp_path / "run"
    cmd = [
        sys.executable, "-m", "cli.main", "train", "--env", "CartPole-v1", "--schedule", "real-only:1000",
        "--real-budget", "2400", "--hp", "n_steps=64", "--hp", "batch_size=64", "--hp", "n_epochs=1", "--eval-episodes", "0",
        "--dataset", str(data), "--out", str(out), "--seed", "3", "--json",
    ]  # fmt: skip
    _kill_inside_phase_1(cmd, data, out)
    assert _phases_done(out) == 1  # killed inside phase 1
    run_id = json.loads((out / "state.json").read_text())["run_id"]
    assert run_transitions(data, run_id) == [
        1000
    ]  # the killed phase's episodes are still in the journal

    summary = train(TrainConfig(env_id="CartPole-v1", out=str(out)), resume=True)
    assert summary["real_steps"] == 2400 and summary["run_id"] == run_id
    store = TransitionStore.open(data)
    mine = [v for v in store.history() if v.source.get("run") == run_id]
    recovered = [v for v in mine if v.source.get("recovered")]
    assert len(recovered) == 1 and 0 < recovered[0].added_transitions < 1000
    assert sum(v.added_transitions for v in mine) == 2400 == store.count()[0]
    # The recovered episodes and the rest of phase 1 together make exactly the phase's 1000.
    phase1 = [v.added_transitions for v in mine if v.source.get("phase") == 1]
    assert sum(phase1) == 1000 and len(phase1) == 2


@pytest.mark.parametrize("schedule", ["real:300,sim:200", "real-only:300"])
def test_a_run_killed_in_its_first_real_phase_resumes(tmp_path, monkeypatch, schedule) -> None:
    from rehearsal_data.train.trainer import Trainer
    from tests.train.trainer_helpers import make_sim, tiny_config

    data, sim = make_sim(tmp_path)
    cfg = tiny_config(tmp_path / "run", sim=sim, real_budget=600, schedule=schedule)
    original = Trainer._after_real_phase

    def die(self):  # the first real phase is recorded; its checkpoint never written
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "_after_real_phase", die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg)
    monkeypatch.setattr(Trainer, "_after_real_phase", original)
    assert _phases_done(tmp_path / "run") == 0
    summary = train(TrainConfig(env_id="Pendulum-v1", out=str(tmp_path / "run")), resume=True)
    assert summary["real_steps"] == 600
    assert sum(run_transitions(data, summary["run_id"])) == 600


@pytest.mark.slow
def test_sigkill_mid_phase_of_off_policy_rehearsal_then_resume(tmp_path: Path) -> None:
    """SAC rehearsing through rollouts: the real buffer is rebuilt from the dataset, the
    simulated one regenerated, and the budget is spent exactly."""
    from tests.train.trainer_helpers import make_sim

    data, sim = make_sim(tmp_path)
    out = tmp_path / "run"
    before = TransitionStore.open(data).count()[0]
    cmd = [
        sys.executable, "-m", "cli.main", "train", "--env", "Pendulum-v1", "--sim", str(sim),
        "--algo", "sac", "--schedule", "real:600", "--real-budget", "1400", "--hp", "learning_starts=100",
        "--hp", "batch_size=32", "--rollout-every", "100", "--rollout-count", "64", "--rollout-horizon", "3", "--rollout-ratio", "0.5",
        "--eval-episodes", "0", "--sim-eval-episodes", "1", "--dataset", str(data), "--out", str(out),
        "--seed", "2", "--json",
    ]  # fmt: skip
    _kill_inside_phase_1(cmd, data, out)
    assert _phases_done(out) == 1
    from rehearsal_data.train.trainer import Trainer

    resumed = Trainer(TrainConfig(env_id="Pendulum-v1", out=str(out)), resume=True)
    summary = resumed.run()
    assert summary["real_steps"] == 1400
    assert sum(run_transitions(data, summary["run_id"])) == 1400
    assert TransitionStore.open(data).count()[0] == before + 1400
    buffer = resumed.model.replay_buffer
    assert buffer.pos == 1400 and buffer.simulated.size() > 0
    assert summary["sim_sampled"] > 0
