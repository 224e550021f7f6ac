"""The run folder: the simulator a run trained in, found from any path into the run."""

from __future__ import annotations

import json
from pathlib import Path

from rehearsal_data.sim.options import SIM_PRESETS
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.run import RunFolder, RunState, judged_sim_options, trained_sim_options


def test_the_simulator_a_run_trained_in_is_its_config_s(tmp_path: Path) -> None:
    run = tmp_path / "run"
    checkpoint = run / "checkpoints" / "phase-0001"
    checkpoint.mkdir(parents=True)
    (checkpoint / "model.zip").write_bytes(b"zip")
    config = TrainConfig(env_id="Pendulum-v1", out=str(run), sim_options={"horizon": 30})
    config.save(run / "config.json")
    for path in (run, checkpoint, checkpoint / "model.zip"):
        assert trained_sim_options(path) == config.sim_options
    assert trained_sim_options(tmp_path / "model.zip") is None  # a model outside any run
    (run / "config.json").unlink()
    assert trained_sim_options(run) is None  # checkpoints but no config: no run to read


def test_a_run_is_judged_in_its_sim_eval_lookup_s_model_and_trained_in_its_own(
    tmp_path: Path,
) -> None:
    run = tmp_path / "run"
    (run / "checkpoints" / "phase-0001").mkdir(parents=True)  # a run has checkpoints
    for lookup in ("same", "default"):
        # SAC rehearses in the "offpolicy" preset's model, which is not "default"'s.
        config = TrainConfig(
            env_id="Pendulum-v1",
            out=str(run),
            sim="art",
            algo="sac",
            sim_options={"horizon": 30},
            sim_eval_lookup=lookup,
        )
        config.save(run / "config.json")
        assert trained_sim_options(run) == config.sim_options
        judged = judged_sim_options(run)
        assert judged is not None and judged.horizon == 30  # its own starts and horizon stay
        if lookup == "same":
            assert judged == config.sim_options
        else:
            assert judged == config.sim_options.with_model_of(SIM_PRESETS[lookup])
            assert judged != config.sim_options
    assert judged_sim_options(tmp_path / "elsewhere") is None


def test_last_checkpoint_reads_the_pointer_the_checkpoint_wrote(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run")
    folder.path.mkdir()
    assert folder.last_checkpoint() is None
    state = RunState(run_id="r1", phases_done=3, real_steps=300)
    written = folder.write_checkpoint(
        state, lambda p: Path(p).write_bytes(b"zip"), lambda p: Path(p).write_text("null")
    )
    read, directory = folder.last_checkpoint()
    assert directory == written and read.phases_done == 3 and read.real_steps == 300
    assert json.loads(folder.state_path.read_text())["checkpoint"] == written.name
