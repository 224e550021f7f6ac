"""The training loop end to end on cheap envs: exact budgets, recording, recompiles, resume."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rehearsal_data.data.integrity import CorruptDatasetError
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.run import RunFolder
from rehearsal_data.train.trainer import Trainer, train
from tests.data.helpers import damage, snapshot
from tests.train.trainer_helpers import make_sim, run_transitions, tiny_config


def test_budget_is_spent_exactly_and_every_real_step_is_recorded(tmp_path) -> None:
    data, sim = make_sim(tmp_path)
    before = TransitionStore.open(data).count()[0]
    cfg = tiny_config(tmp_path / "run", sim=sim, real_budget=1000, schedule="real:300,sim:200")
    summary = train(cfg)
    assert summary["real_steps"] == 1000
    assert run_transitions(data, summary["run_id"]) == [300, 300, 300, 100]
    store = TransitionStore.open(data)
    assert store.count()[0] == before + 1000
    assert summary["dataset_version"] == store.version
    # Pendulum episodes last 200 steps: the episode cut by a phase's end is recorded truncated.
    rows = store.read_numpy(columns=["source", "truncated", "step"])
    first_phase = rows["source"] == f"train:{summary['run_id']}:0"
    assert first_phase.sum() == 300
    assert rows["truncated"][first_phase].sum() == 2  # the time limit at 200, the cut at 300
    assert summary["sim_steps"] == 4 * 200  # the rehearsal after the last real phase runs too
    assert summary["eval_steps"] > 0 and summary["eval"]["episodes"] == 1


def test_recompiles_chain_parents_and_the_next_rehearsal_uses_the_new_artifact(tmp_path) -> None:
    data, sim = make_sim(tmp_path)
    summary = train(
        tiny_config(tmp_path / "run", sim=sim, real_budget=400, schedule="real:200,sim:100")
    )
    assert summary["artifacts_compiled"] == 2
    first, second = (
        SimArtifact.load(tmp_path / "run/artifacts/0001"),
        SimArtifact.load(summary["artifact_path"]),
    )
    assert first.parent_id == summary["initial_artifact_id"]
    assert second.artifact_id == summary["artifact_id"] and second.parent_id == first.artifact_id
    assert len(second.reward) == TransitionStore.open(data).count()[0]
    rows = RunFolder(tmp_path / "run").read_metrics()
    sims = [r for r in rows if r["kind"] == "sim"]
    assert [r["artifact_id"] for r in sims] == [first.artifact_id, second.artifact_id]
    assert all(0.0 <= float(r["well_covered_share"]) <= 1.0 for r in sims)
    assert all(float(r["mean_action_distance"]) >= 0.0 for r in sims)
    evals = [r for r in rows if r["kind"] == "eval"]
    assert [int(r["real_steps"]) for r in evals] == [0, 200, 400]
    assert all(r["sim_real_gap"] != "" for r in evals)
    assert (tmp_path / "run/learning_curve.png").stat().st_size > 1000


def test_two_envs_discrete_actions_with_a2c(tmp_path) -> None:
    data, sim = make_sim(tmp_path, env_id="CartPole-v1", steps=1200, cells=30)
    cfg = tiny_config(
        tmp_path / "run",
        env_id="CartPole-v1",
        sim=sim,
        algo="a2c",
        n_envs=2,
        hyperparams={"n_steps": 8},
        real_budget=400,
        schedule="sim:100,real:200",
    )
    summary = train(cfg)
    assert summary["real_steps"] == 400
    assert run_transitions(data, summary["run_id"]) == [200, 200]


def test_real_only_without_an_artifact_records_into_the_run_folder(tmp_path) -> None:
    summary = train(tiny_config(tmp_path / "run", real_budget=300, schedule="real-only:128"))
    assert summary["artifact_id"] is None and summary["sim_steps"] == 0
    assert summary["dataset"] == str(tmp_path / "run" / "real-data")
    assert run_transitions(tmp_path / "run" / "real-data", summary["run_id"]) == [128, 128, 44]


def test_sac_real_only_baseline_and_its_replay_buffer_on_resume(tmp_path) -> None:
    cfg = tiny_config(
        tmp_path / "run",
        algo="sac",
        hyperparams={"learning_starts": 50, "batch_size": 32},
        real_budget=150,
        schedule="real-only:100",
    )
    assert train(cfg)["real_steps"] == 150
    resumed = Trainer(cfg, resume=True)
    resumed.run()
    buffer = resumed.model.replay_buffer
    assert buffer.pos == 150  # rebuilt from the dataset: the checkpoint holds no buffer
    rows = TransitionStore.open(tmp_path / "run" / "real-data").read_numpy(
        columns=["obs", "reward"]
    )
    np.testing.assert_allclose(buffer.observations[:150, 0], rows["obs"], rtol=1e-6)
    np.testing.assert_allclose(buffer.rewards[:150, 0], rows["reward"], rtol=1e-6)


def test_states_start_uses_the_last_real_phase(tmp_path) -> None:
    data, sim = make_sim(tmp_path)
    cfg = tiny_config(
        tmp_path / "run",
        sim=sim,
        real_budget=200,
        schedule="real:200,sim:64",
        sim_options={"start": "states", "horizon": 10},
    )
    trainer = Trainer(cfg)
    summary = trainer.run()
    rows = TransitionStore.open(data).read_numpy(columns=["obs", "source"])
    visited = rows["obs"][rows["source"] == f"train:{summary['run_id']}:0"]
    np.testing.assert_array_equal(trainer.sim.start_states, visited)
    assert trainer.sim.sim_config().start == "states"


def test_bc_init_and_adaptive_schedule(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    cfg = tiny_config(
        tmp_path / "run",
        sim=sim,
        bc_init=True,
        bc_epochs=2,
        real_budget=200,
        schedule="adaptive:real=200,chunk=64,max-sim=128",
    )
    summary = train(cfg)
    assert summary["bc_init"]["transitions"] == 1500
    assert summary["real_steps"] == 200
    kinds = [r["kind"] for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] != "eval"]
    assert kinds[:3] == ["sim", "sim", "real"]


def test_resuming_a_finished_run_records_nothing_more(tmp_path) -> None:
    data, sim = make_sim(tmp_path)
    cfg = tiny_config(tmp_path / "run", sim=sim, real_budget=200, schedule="real:200,sim:64")
    first = train(cfg)
    again = train(cfg, resume=True)
    assert again["real_steps"] == 200 and again["run_id"] == first["run_id"]
    assert run_transitions(data, first["run_id"]) == [200]


def test_bad_input(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    with pytest.raises(
        InputError,
        match=r"--sim .*sim0: its observation space Box\(3,\).* does not match "
        r"--env MountainCarContinuous-v0's Box\(2,\)",
    ):
        train(tiny_config(tmp_path / "a", env_id="MountainCarContinuous-v0", sim=sim))
    assert not (tmp_path / "a").exists()  # refused before the run folder is made
    train(tiny_config(tmp_path / "b", real_budget=64, schedule="real-only:64", eval_episodes=0))
    with pytest.raises(InputError, match="already holds a run; pass --resume"):
        train(tiny_config(tmp_path / "b", real_budget=64, schedule="real-only:64"))
    with pytest.raises(InputError, match=r"--resume: .*holds no run"):
        train(tiny_config(tmp_path / "c"), resume=True)
    with pytest.raises(
        InputError, match="`sim`: schedule 'real:200,sim:400' rehearses in a simulator"
    ):
        train(tiny_config(tmp_path / "d", schedule="real:200,sim:400"))
    with pytest.raises(InputError, match="`real_budget`: expected a multiple of `n_envs` 2"):
        train(tiny_config(tmp_path / "e", n_envs=2, real_budget=601, schedule="real-only:200"))


@pytest.mark.parametrize("how", ["part_cut_in_half", "part_byte_flipped"])
def test_a_damaged_dataset_is_refused_before_a_real_step(tmp_path, how: str) -> None:
    data, sim = make_sim(tmp_path)
    hit = damage(data, how)
    before = snapshot(data)
    with pytest.raises(CorruptDatasetError, match=re.escape(str(data / hit))):
        train(tiny_config(tmp_path / "run", sim=sim))
    assert not (tmp_path / "run").exists()  # refused before the run folder is made
    assert snapshot(data) == before  # no real phase recorded


def test_halt_terminations_are_counted_per_sim_phase(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    cfg = tiny_config(
        tmp_path / "run",
        sim=sim,
        real_budget=64,
        schedule="sim:64,real:64",
        eval_episodes=0,
        sim_options={"pessimism": "halt", "halt_threshold": -1.0},  # every step is "unknown"
    )
    train(cfg)
    sims = [r for r in RunFolder(tmp_path / "run").read_metrics() if r["kind"] == "sim"]
    assert [int(r["halts"]) for r in sims] == [64, 64]  # one-step episodes, each one a HALT
    assert all(float(r["train_return"]) <= 0.0 for r in sims)


def test_refit_growth_refits_the_cells_once_the_data_outgrows_them(tmp_path) -> None:
    _, sim = make_sim(tmp_path)  # 1500 transitions
    cfg = tiny_config(
        tmp_path / "run",
        sim=sim,
        real_budget=400,
        schedule="real:200,sim:64",
        refit_growth=1.2,
    )
    train(cfg)
    first, second = (
        SimArtifact.load(tmp_path / "run" / "artifacts" / name) for name in ("0001", "0002")
    )
    # 1700 < 1.2 × 1500: warm start, the first artifact's cells kept.
    assert (first.manifest["refit"], first.manifest["fit_transitions"]) == (False, 1500)
    assert first.manifest["cells"] == SimArtifact.load(sim).manifest["cells"]
    # 1900 ≥ 1.2 × 1500: fitted anew on all 1900, and still the child of the last.
    assert (second.manifest["refit"], second.manifest["fit_transitions"]) == (True, 1900)
    assert second.manifest["parent"] == first.artifact_id


def test_refit_growth_is_checked() -> None:
    with pytest.raises(
        InputError, match="`refit_growth`: expected 0 \\(never\\) or a finite factor > 1"
    ):
        TrainConfig(env_id="Pendulum-v1", out="r", sim="s", refit_growth=0.5).validate()


def test_metrics_of_an_older_version_are_rewritten_with_this_versions_columns(tmp_path) -> None:
    from rehearsal_data.train.run import METRIC_COLUMNS

    folder = RunFolder(tmp_path)
    old_columns = [c for c in METRIC_COLUMNS if c != "mean_uncertainty"]
    folder.metrics_path.write_text(
        ",".join(old_columns)
        + "\n"
        + ",".join("1" if c == "phase" else "" for c in old_columns)
        + "\n"
    )
    folder.truncate_metrics(phases_done=2)  # what a resume does first
    folder.append_metrics({"phase": 2, "kind": "sim", "mean_uncertainty": 0.3})
    rows = folder.read_metrics()
    assert list(rows[0]) == list(METRIC_COLUMNS)
    assert [r["phase"] for r in rows] == ["1", "2"]
    assert [r["mean_uncertainty"] for r in rows] == ["", "0.3"]


def test_the_recorded_env_is_read_from_the_artifact_else_the_dataset(tmp_path) -> None:
    import pyarrow as pa

    from rehearsal_data.sim.compiler import CompileConfig, compile_sim
    from rehearsal_data.train.envs import recorded_env_id

    data, sim = make_sim(tmp_path, env_id="CartPole-v1", steps=300, cells=5)
    assert recorded_env_id(str(sim), None) == ("CartPole-v1", f"--sim {sim}")
    assert recorded_env_id(None, f"{data}@1") == ("CartPole-v1", f"--dataset {data}@1")
    assert recorded_env_id(None, str(tmp_path / "nowhere")) is None
    # Data from files, with no env named: nothing to fall back on.
    store = TransitionStore.open(data)
    columns = store.read_numpy()
    bare = TransitionStore.create(tmp_path / "bare", store.observation_space, store.action_space)
    bare.append(pa.table({k: list(v) for k, v in columns.items()}), {"kind": "file"})
    compile_sim(bare, None, tmp_path / "bare-sim", CompileConfig(cells=5, seed=0))
    assert recorded_env_id(str(tmp_path / "bare-sim"), str(tmp_path / "bare")) is None


def test_an_env_of_matrix_observations_by_module_id(tmp_path) -> None:
    """A user's env, made as "module:Id", with (2, 3) observations: the store keeps them
    flat, and the normalizer, behaviour cloning and both evaluations take them shaped."""
    from tests.shaped_env import ENV_ID, MAX_STEPS

    _, sim = make_sim(tmp_path, env_id=ENV_ID, steps=400, cells=10)
    # The artifact knows the registered limit, so its evaluation episodes end there.
    assert SimArtifact.load(sim).max_episode_steps == MAX_STEPS
    cfg = tiny_config(
        tmp_path / "run", env_id=ENV_ID, sim=sim, bc_init=True, bc_epochs=1, real_budget=200,
        schedule="real:200,sim:128", sim_eval_episodes=2,
    )  # fmt: skip
    summary = train(cfg)
    assert summary["real_steps"] == 200 and summary["bc_init"]["transitions"] == 400
    state = RunFolder(tmp_path / "run").last_checkpoint()[0]
    assert 0 < state.sim_eval_steps <= 2 * 2 * MAX_STEPS  # two evaluations of two episodes


def test_simulated_evaluation_is_bounded_where_the_artifact_knows_no_time_limit(tmp_path) -> None:
    from rehearsal_data.sim.dynamics import WORST_CASE_STEPS
    from rehearsal_data.train.simulator import Simulator

    _, sim = make_sim(tmp_path, env_id="Pendulum-v1", steps=300, cells=5)
    cfg = tiny_config(tmp_path / "run", sim=sim)
    artifact = SimArtifact.load(sim)
    assert Simulator(artifact, cfg).eval_episode_limit() == 200  # Pendulum's registered limit
    artifact.max_episode_steps = None  # as for logs of a system that has no env
    artifact._rehearsal_sim_tables = None  # tables are cached per artifact object
    assert Simulator(artifact, cfg).eval_episode_limit() == WORST_CASE_STEPS


def test_simulated_evaluation_answers_with_the_named_presets_lookup(tmp_path) -> None:
    import dataclasses

    from rehearsal_data.sim.options import SIM_PRESETS
    from rehearsal_data.train.simulator import Simulator

    _, sim = make_sim(tmp_path, env_id="Pendulum-v1", steps=300, cells=5)
    stored = {"combine": "draw", "k": 1, "next_obs": "stored", "horizon": 5}
    artifact = SimArtifact.load(sim)
    same = Simulator(artifact, tiny_config(tmp_path / "a", sim=sim, sim_options=stored))
    judged = Simulator(
        artifact,
        tiny_config(tmp_path / "b", sim=sim, sim_options=stored, sim_eval_lookup="default"),
    )
    # Training's simulator is the same; only the evaluation's answer to a step changes.
    assert same.sim_config() == judged.sim_config()
    assert same.eval_config().next_obs == "stored"
    default = SIM_PRESETS["default"]
    want = dataclasses.replace(same.eval_config(), lookup=default.lookup, next_obs="delta")
    assert judged.eval_config() == want
    assert judged.eval_config().horizon is None  # full episodes, as every evaluation
    env = judged.eval_env()
    try:
        assert env.unwrapped.config.next_obs == "delta"
    finally:
        env.close()


def _evals(run: Path) -> list[dict[str, str]]:
    return [r for r in RunFolder(run).read_metrics() if r["kind"] == "eval"]


def test_the_best_evaluated_policy_is_kept_by_its_simulated_return(tmp_path) -> None:
    _, sim = make_sim(tmp_path)
    cfg = tiny_config(
        tmp_path / "run", sim=sim, real_budget=400, schedule="real:200,sim:100", keep_best="sim"
    )
    summary = train(cfg)
    evals = _evals(tmp_path / "run")
    assert len(evals) == 3
    sims = [float(r["sim_eval_return"]) for r in evals]
    pick = evals[len(sims) - 1 - int(np.argmax(sims[::-1]))]  # the last of equal bests
    best = summary["best"]
    assert best["by"] == "sim" and best["score"] == pytest.approx(max(sims))
    assert best["real_steps"] == int(pick["real_steps"])
    assert best["eval_return"] == pytest.approx(float(pick["eval_return"]))
    assert best["path"] == str(tmp_path / "run" / "best")
    assert RunFolder(tmp_path / "run").read_best() == {k: v for k, v in best.items() if k != "path"}
    # The kept policy is a policy like a checkpoint: it loads and acts on the env.
    import gymnasium as gym

    from rehearsal_data.data.policy import load_policy

    env = gym.make("Pendulum-v1")
    act, described = load_policy(best["path"], env, None, True, 0)
    assert described["normalizer"]["kind"] == "rehearsal"  # its normalizer.json came along
    assert env.action_space.contains(np.asarray(act(env.reset(seed=0)[0]), dtype=np.float32))


def test_a_tie_with_the_kept_score_keeps_the_later_policy() -> None:
    # A capped return (InvertedPendulum's 1000) cannot rank the policies that reach it:
    # the later one, trained on more real data, replaces the kept one; a lower one does not.
    from types import SimpleNamespace

    from rehearsal_data.train.evaluate import EvalResult

    written: list[int] = []
    fake = SimpleNamespace(
        config=SimpleNamespace(best_by=lambda: "sim"),
        state=SimpleNamespace(best=None, real_steps=0, phases_done=0),
        folder=SimpleNamespace(
            write_best=lambda record, save, norm: written.append(record["real_steps"])
        ),
        model=SimpleNamespace(save=None),
        _save_normalizer=None,
    )
    for steps, score in [(2048, 999.9), (4096, 1000.0), (6144, 1000.0), (8192, 990.0)]:
        fake.state.real_steps = steps
        Trainer._keep_best(
            fake,  # type: ignore[arg-type]
            None,
            EvalResult(score, 0.0, 1, 1, (score,), None),
        )
    assert written == [2048, 4096, 6144]
    assert fake.state.best["real_steps"] == 6144 and fake.state.best["score"] == 1000.0


def test_a_real_only_run_keeps_its_best_by_the_real_evaluation_and_off_keeps_none(
    tmp_path,
) -> None:
    summary = train(tiny_config(tmp_path / "a", real_budget=400))
    reals = [float(r["eval_return"]) for r in _evals(tmp_path / "a")]
    assert summary["best"]["by"] == "real"
    assert summary["best"]["score"] == pytest.approx(max(reals))
    assert summary["best"]["sim_eval_return"] is None
    # A rehearsing run that evaluates for real keeps by those paid-for evaluations too
    # (auto), though it also evaluates in its simulator.
    _, sim = make_sim(tmp_path)
    rehearsed = train(
        tiny_config(tmp_path / "s", sim=sim, real_budget=400, schedule="real:200,sim:100")
    )
    evals = _evals(tmp_path / "s")
    reals = [float(r["eval_return"]) for r in evals]
    assert all(r["sim_eval_return"] for r in evals)
    assert rehearsed["best"]["by"] == "real"
    assert rehearsed["best"]["score"] == pytest.approx(max(reals))
    pick = evals[len(reals) - 1 - int(np.argmax(reals[::-1]))]  # the last of equal bests
    assert rehearsed["best"]["real_steps"] == int(pick["real_steps"])
    off = train(tiny_config(tmp_path / "b", real_budget=200, keep_best="off"))
    assert off["best"] is None and not (tmp_path / "b" / "best").exists()


def test_keep_best_is_checked(tmp_path) -> None:
    with pytest.raises(InputError, match=r"`keep_best`: expected one of \['auto', 'sim'"):
        tiny_config(tmp_path / "a", keep_best="last").validate()
    with pytest.raises(InputError, match="`keep_best` 'sim': needs `sim` \\(an artifact\\)"):
        tiny_config(tmp_path / "b", keep_best="sim").validate()
    with pytest.raises(InputError, match="`keep_best` 'real': needs `eval_episodes` > 0"):
        tiny_config(tmp_path / "c", keep_best="real", eval_episodes=0).validate()


def test_a_kill_during_the_swap_of_best_leaves_the_new_policy(tmp_path) -> None:
    folder = RunFolder(tmp_path / "run")
    folder.path.mkdir()
    assert folder.read_best() is None

    def save(path: Path) -> None:
        path.write_text("policy\n")

    folder.write_best({"score": 1.0}, save, save)
    folder.write_best({"score": 2.0}, save, save)
    assert folder.read_best() == {"score": 2.0}
    # The swap removes best/ and renames best.tmp: a kill between the two is finished on read.
    (tmp_path / "run" / "best").rename(tmp_path / "run" / "best.tmp")
    assert folder.read_best() == {"score": 2.0} and (tmp_path / "run" / "best").is_dir()
