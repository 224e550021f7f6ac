"""The compiler: exact cells and order on hand-made data, determinism, warm start, refusals."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from rehearsal_data.sim.compiler import CompileConfig, compile_arrays, compile_sim

OBS = spaces.Box(-np.inf, np.inf, (1,), np.float64)
ACT = spaces.Box(-1.0, 1.0, (1,), np.float32)

# Two clumps on a line, around 0 (cell "A") and around 10 (cell "B"):
#        obs   action reward next_obs terminated
ROWS = [
    (0.0, -1.0, 1.0, 10.0, False),
    (10.0, 0.5, 2.0, 0.1, False),
    (0.1, 1.0, 3.0, 10.1, False),
    (10.1, 0.5, 4.0, 0.0, True),
    (0.0, 1.0, 5.0, 0.1, False),
]


def columns(rows: list[tuple[float, float, float, float, bool]] = ROWS) -> dict[str, Any]:
    arr = np.array(rows, dtype=np.float64)
    return {
        "obs": arr[:, 0:1],
        "action": arr[:, 1:2],
        "reward": arr[:, 2],
        "next_obs": arr[:, 3:4],
        "terminated": arr[:, 4].astype(bool),
        "episode_id": np.zeros(len(rows), dtype=np.int64),
        "step": np.arange(len(rows)),
    }


def compile_clumps(out: Path, **config: Any) -> Any:
    cfg = CompileConfig(**{"cells": 2, "scaling": "none", **config})
    return compile_arrays(columns(), out, cfg, observation_space=OBS, action_space=ACT)


def test_cells_order_and_lookup_are_exact(tmp_path: Path) -> None:
    art = compile_clumps(tmp_path / "sim")
    a = int(art.assign_cells(np.array([[0.0]]))[0])
    b = 1 - a
    assert art.n_cells == 2 and art.n_transitions == 5
    # Rows sorted by cell, dataset order kept within a cell (stable sort).
    order = [0, 2, 4, 1, 3] if a == 0 else [1, 3, 0, 2, 4]
    np.testing.assert_array_equal(art.step, order)
    np.testing.assert_array_equal(art.obs[:, 0], np.array([r[0] for r in ROWS], np.float32)[order])
    np.testing.assert_array_equal(art.cell, [0, 0, 0, 1, 1] if a == 0 else [0, 0, 1, 1, 1])
    expected_next = {0: b, 1: a, 2: b, 3: a, 4: a}
    np.testing.assert_array_equal(art.next_cell, [expected_next[i] for i in order])
    np.testing.assert_array_equal(art.cell_offsets, [0, 3, 5] if a == 0 else [0, 2, 5])
    # Nearest stored action to 0.8 in cell A is the first "1.0" (dataset row 2); distance 0.2.
    rows, dist = art.search(np.array([a, b]), art.scale_action(np.array([[0.8], [-1.0]])))
    assert art.step[rows[0, 0]] == 2 and dist[0, 0] == pytest.approx(0.2, rel=1e-5)
    assert art.step[rows[1, 0]] == 1 and dist[1, 0] == pytest.approx(1.5, rel=1e-5)


def test_coverage_arrays_are_exact(tmp_path: Path) -> None:
    art = compile_clumps(tmp_path / "sim")
    a = int(art.assign_cells(np.array([[0.0]]))[0])
    cov = {k: v[[a, 1 - a]] for k, v in art.coverage.items()}
    np.testing.assert_array_equal(cov["transitions"], [3, 2])
    np.testing.assert_array_equal(cov["distinct_actions"], [2, 1])
    np.testing.assert_array_equal(cov["terminals"], [0, 1])
    np.testing.assert_array_equal(cov["dead_ends"], [0, 0])
    np.testing.assert_allclose(cov["mean_reward"], [3.0, 3.0])
    np.testing.assert_allclose(cov["radius"], [0.1 - 0.1 / 3, 0.05], rtol=1e-5)


def test_same_inputs_give_the_same_id_and_files(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 3000
    obs = rng.standard_normal((n, 3))
    act = rng.uniform(-1, 1, (n, 2))
    cols = {
        "obs": obs,
        "action": act,
        "reward": obs[:, 0],
        "next_obs": obs + 0.1,
        "terminated": np.zeros(n, bool),
    }
    kw = {
        "observation_space": spaces.Box(-np.inf, np.inf, (3,)),
        "action_space": spaces.Box(-1, 1, (2,)),
    }
    for discretizer, cells in (("kmeans", 30), ("grid", "auto")):
        cfg = CompileConfig(discretizer=discretizer, cells=cells, seed=3)
        one = compile_arrays(cols, tmp_path / f"{discretizer}1", cfg, **kw)
        two = compile_arrays(cols, tmp_path / f"{discretizer}2", cfg, **kw)
        assert one.artifact_id == two.artifact_id
        assert one.manifest["files"] == two.manifest["files"]  # byte-identical files
        other = compile_arrays(
            cols,
            tmp_path / f"{discretizer}3",
            CompileConfig(discretizer=discretizer, cells=cells, seed=4),
            **kw,
        )
        assert other.artifact_id != one.artifact_id


def test_discrete_actions_are_stored_as_one_integer_column(tmp_path: Path) -> None:
    n = 40
    obs = np.linspace(-1, 1, n)[:, None]
    action = np.arange(n) % 3
    cols = {
        "obs": obs,
        "action": action,
        "reward": np.ones(n),
        "next_obs": obs,
        "terminated": np.zeros(n, bool),
    }
    art = compile_arrays(
        cols,
        tmp_path / "sim",
        CompileConfig(cells=2),
        observation_space=OBS,
        action_space=spaces.Discrete(3),
    )
    assert art.action.shape == (n, 1)
    assert set(np.unique(art.action).tolist()) == {0.0, 1.0, 2.0}
    # Discrete actions are not scaled: asking for action 2 finds a stored 2 at distance 0.
    rows, dist = art.search(np.array([0]), art.scale_action(np.array([[2.0]])))
    assert art.action[rows[0, 0], 0] == 2.0 and dist[0, 0] == 0.0
    assert art.coverage["distinct_actions"].tolist() == [3, 3]


def test_warm_start_reuses_the_parent_and_records_it(tmp_path: Path) -> None:
    parent = compile_clumps(tmp_path / "parent")
    # New data only around 0, leading into the "10" cell that now holds no transitions.
    rows = [(0.0, 1.0, 1.0, 10.0, False), (0.1, -1.0, 1.0, 0.0, False)]
    with pytest.warns(UserWarning, match="1 of 2 cells hold no transitions"):
        child = compile_arrays(
            columns(rows),
            tmp_path / "child",
            CompileConfig(cells=7, scaling="standard"),
            observation_space=OBS,
            action_space=ACT,
            parent=tmp_path / "parent",
        )
    assert child.parent_id == parent.artifact_id and child.manifest["parent"] == parent.artifact_id
    assert (
        child.manifest["config"] == parent.manifest["config"]
    )  # the parent's options, not the flags
    np.testing.assert_array_equal(child.discretizer.cell_centers_, parent.discretizer.cell_centers_)
    a = int(child.assign_cells(np.array([[0.0]]))[0])
    assert child.coverage["transitions"][1 - a] == 0
    assert child.coverage["dead_ends"][a] == 1  # 0.0 -> 10.0 leads into the empty cell


def test_warm_start_refuses_other_spaces(tmp_path: Path) -> None:
    compile_clumps(tmp_path / "parent")
    with pytest.raises(
        InputError, match=r"--parent .*: its action space .* differs from the dataset's"
    ):
        compile_arrays(
            columns(),
            tmp_path / "child",
            observation_space=OBS,
            action_space=spaces.Box(-2.0, 2.0, (1,)),
            parent=tmp_path / "parent",
        )


def test_refuses_empty_data_and_too_many_cells(tmp_path: Path) -> None:
    empty = {k: v[:0] for k, v in columns().items()}
    with pytest.raises(InputError, match="holds no transitions"):
        compile_arrays(empty, tmp_path / "a", observation_space=OBS, action_space=ACT)
    with pytest.raises(InputError, match="--cells 6 exceeds the 5 transitions in the dataset"):
        compile_arrays(
            columns(),
            tmp_path / "b",
            CompileConfig(cells=6),
            observation_space=OBS,
            action_space=ACT,
        )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_refuses_nan_and_bad_shapes(tmp_path: Path) -> None:
    cols = columns()
    cols["reward"] = cols["reward"].copy()
    cols["reward"][3] = np.nan
    with pytest.raises(InputError, match="column reward holds NaN or inf \\(first at row 3\\)"):
        compile_arrays(cols, tmp_path / "a", observation_space=OBS, action_space=ACT)
    with pytest.raises(InputError, match=r"column obs must have shape \(5, 2\)"):
        compile_arrays(
            columns(), tmp_path / "a", observation_space=spaces.Box(-1, 1, (2,)), action_space=ACT
        )


def test_out_dir_is_never_overwritten(tmp_path: Path) -> None:
    first = compile_clumps(tmp_path / "sim")
    stamp = (tmp_path / "sim" / "manifest.json").stat().st_mtime_ns
    again = compile_clumps(tmp_path / "sim")  # the same artifact: returned, not rewritten
    assert again.artifact_id == first.artifact_id
    assert (tmp_path / "sim" / "manifest.json").stat().st_mtime_ns == stamp
    with pytest.raises(InputError, match=r"--out .*sim: not empty and not this artifact"):
        compile_clumps(tmp_path / "sim", seed=1)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty and not this artifact"):
        compile_clumps(tmp_path / "other")
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"
    (tmp_path / "empty").mkdir()
    assert compile_clumps(tmp_path / "empty").n_cells == 2
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary directory left behind


def test_config_validation_names_the_flag() -> None:
    with pytest.raises(InputError, match="--discretizer must be one of"):
        CompileConfig(discretizer="tree")
    with pytest.raises(InputError, match="--cells must be a positive integer or 'auto', got 0"):
        CompileConfig(cells=0)
    with pytest.raises(InputError, match="--scaling must be one of"):
        CompileConfig(scaling="minmax")
    assert CompileConfig(cells="12").cells == 12
    assert CompileConfig.from_dict(CompileConfig(cells=5).to_dict()) == CompileConfig(cells=5)
    with pytest.raises(InputError, match="unknown field"):
        CompileConfig.from_dict({"cels": 5})


def uniform_columns(n: int = 20_000) -> dict[str, Any]:
    """n transitions with 2-D observations uniform in the unit square, continuous actions."""
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 1, (n, 2))
    return {
        "obs": obs,
        "action": rng.uniform(-1, 1, (n, 1)),
        "reward": np.zeros(n),
        "next_obs": obs,
        "terminated": np.zeros(n, bool),
    }


def test_subsampled_fit_weights_cells_by_real_transitions(tmp_path: Path) -> None:
    cols = uniform_columns()
    cfg = CompileConfig(discretizer="grid", cells="auto", fit_sample=2000, min_transitions=20)
    art = compile_arrays(
        cols, tmp_path / "sim", cfg, observation_space=spaces.Box(0, 1, (2,)), action_space=ACT
    )
    # About 20 transitions a cell of the full data, though the grid saw only 2000 rows.
    assert 20_000 / 20 * 0.9 <= art.n_cells <= 20_000 / 20
    assert 10 <= np.median(art.coverage["transitions"]) <= 40


def test_auto_rule_counts_distinct_actions_on_all_rows_not_the_fit_sample(
    tmp_path: Path,
) -> None:
    # 20,000 transitions, the discretizer fitted on 2,000: the 2,000-cell candidate holds
    # one sampled row a cell but ~10 transitions, so it is kept (scored on the sample, it
    # read 0% and the rule fell back to 1,000 cells).
    n = 20_000
    cols = uniform_columns(n)
    cfg = CompileConfig(discretizer="grid", cells="auto", fit_sample=2000)
    box = spaces.Box(0, 1, (2,))
    art = compile_arrays(cols, tmp_path / "sim", cfg, observation_space=box, action_space=ACT)
    search = art.discretizer.search_
    assert art.n_cells == 2000 and [s["cells"] for s in search] == [2000]
    counts, distinct = art.coverage["transitions"], art.coverage["distinct_actions"]
    assert 5 <= np.median(counts) <= 15
    # The rule's share is the artifact's own coverage figure on all 20,000 rows.
    assert search[0]["share"] == pytest.approx(counts[distinct >= 2].sum() / n)
    # The obs cells kept from the scoring pass are the discretizer's cells.
    np.testing.assert_array_equal(art.cell, art.assign_cells(art.obs))
    # Deterministic: the same inputs give the same id and the same files.
    again = compile_arrays(cols, tmp_path / "again", cfg, observation_space=box, action_space=ACT)
    assert again.artifact_id == art.artifact_id
    assert again.manifest["files"] == art.manifest["files"]


def test_auto_rule_on_discrete_actions_with_a_small_fit_sample(tmp_path: Path) -> None:
    # A near-deterministic policy: the action is a function of the observation's band
    # (100 bands of 200 transitions). Cells of ~10 transitions hold one action; the rule
    # must coarsen until half the transitions lie in cells straddling two bands.
    n = 20_000
    obs = np.linspace(0, 1, n)[:, None]
    cols = {
        "obs": obs,
        "action": np.minimum(np.floor(obs[:, 0] * 100), 99) % 3,
        "reward": np.zeros(n),
        "next_obs": obs,
        "terminated": np.zeros(n, bool),
    }
    cfg = CompileConfig(discretizer="grid", cells="auto", fit_sample=2000)
    art = compile_arrays(
        cols,
        tmp_path / "sim",
        cfg,
        observation_space=spaces.Box(0, 1, (1,)),
        action_space=spaces.Discrete(3),
    )
    search = art.discretizer.search_
    assert search[0]["share"] < 0.5 <= search[-1]["share"]
    counts, distinct = art.coverage["transitions"], art.coverage["distinct_actions"]
    assert search[-1]["share"] == pytest.approx(counts[distinct >= 2].sum() / n)


def test_compile_sim_streams_a_store(tmp_path: Path) -> None:
    store = TransitionStore.create(
        tmp_path / "data",
        spaces.Box(-8.0, 8.0, (3,), np.float32),
        spaces.Box(-2.0, 2.0, (1,), np.float32),
        env_id="Pendulum-v1",
    )
    rng = np.random.default_rng(0)
    for _ in range(2):
        n = 500
        obs = rng.uniform(-1, 1, (n, 3))
        store.append(
            {
                "episode_id": np.repeat(np.arange(5), 100),
                "step": np.tile(np.arange(100), 5),
                "obs": obs,
                "action": rng.uniform(-2, 2, (n, 1)),
                "reward": -obs[:, 0],
                "next_obs": obs * 0.9,
                "terminated": np.zeros(n, bool),
                "truncated": np.tile(np.arange(100) == 99, 5),
            },
            source={"kind": "test"},
        )
    v1 = compile_sim(store, 1, tmp_path / "v1", CompileConfig(cells=20), batch_size=128)
    v2 = compile_sim(store, None, tmp_path / "v2", CompileConfig(cells=20), batch_size=128)
    assert (v1.n_transitions, v2.n_transitions) == (500, 1000)
    assert v1.manifest["dataset"] == {"path": str((tmp_path / "data").resolve()), "version": 1}
    assert v2.manifest["dataset"]["version"] == 2 and v1.artifact_id != v2.artifact_id
    assert v2.env_id == "Pendulum-v1" and v2.max_episode_steps == 200
    assert v2.coverage["truncations"].sum() == 10
    # Same data read whole matches what was streamed in batches of 128.
    data = store.read_numpy(2)
    np.testing.assert_array_equal(np.sort(v2.reward), np.sort(data["reward"]))
    assert json.loads((tmp_path / "v2" / "manifest.json").read_text())["transitions"] == 1000
