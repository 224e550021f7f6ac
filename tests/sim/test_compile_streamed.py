"""The streamed compile: the same artifact as the in-memory one, file for file, from disk."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from rehearsal_data.sim import compiler
from rehearsal_data.sim.action_index import ActionIndex
from rehearsal_data.sim.artifact import SimArtifact, cell_slices
from rehearsal_data.sim.compile_streamed import NpyRows
from rehearsal_data.sim.compiler import CompileConfig, compile_arrays, compile_sim


def make_store(path: Path, discrete: bool = False, n: int = 3_000) -> TransitionStore:
    """Two commits of a drifting 3-D walk, 100-step episodes (some cut short by a terminal)."""
    act_space = spaces.Discrete(3) if discrete else spaces.Box(-1.0, 1.0, (2,), np.float32)
    store = TransitionStore.create(
        path, spaces.Box(-np.inf, np.inf, (3,), np.float64), act_space, env_id="Pendulum-v1"
    )
    rng = np.random.default_rng(0)
    for part in range(2):
        walk = np.cumsum(rng.standard_normal((n + 1, 3)) * 0.2, axis=0) * [1.0, 3.0, 0.3]
        action = rng.integers(0, 3, n) if discrete else rng.uniform(-1, 1, (n, 2)).round(1)
        store.append(
            {
                "episode_id": part * 1000 + np.arange(n) // 100,
                "step": np.arange(n) % 100,
                "obs": walk[:-1],
                "action": action,
                "reward": walk[:-1, 0] - 0.1 * np.abs(walk[1:, 1]),
                "next_obs": walk[1:],
                "terminated": rng.random(n) < 0.005,
                "truncated": np.arange(n) % 100 == 99,
            },
            source={"kind": "test"},
        )
    return store


def both(
    store: TransitionStore, tmp_path: Path, config: CompileConfig, **kw: Any
) -> tuple[Any, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # empty cells on the grid: not what is tested here
        kw.setdefault("batch_size", 700)  # store batches unaligned with the compile's blocks
        memory = compile_sim(store, None, tmp_path / "memory", config, streamed=False, **kw)
        streamed = compile_sim(store, None, tmp_path / "streamed", config, streamed=True, **kw)
    return memory, streamed


def assert_same(memory: SimArtifact, streamed: SimArtifact) -> None:
    assert streamed.artifact_id == memory.artifact_id
    # Every file's sha256 (transitions, offsets, scaling, discretizer, index, coverage).
    assert streamed.manifest == memory.manifest
    assert (streamed.path / "manifest.json").read_bytes() == (
        memory.path / "manifest.json"
    ).read_bytes()


@pytest.mark.parametrize(
    "config",
    [
        CompileConfig(cells=40, fit_sample=2_500),  # k-means on a subsample, weighted
        CompileConfig(cells="auto", max_cells=300, fit_sample=4_000),  # every candidate scored
        CompileConfig(discretizer="grid", cells="auto"),
        CompileConfig(discretizer="auto", scaling="none", min_transitions=30),
    ],
    ids=["kmeans-subsample", "kmeans-auto", "grid-auto", "auto-grid-unscaled"],
)
def test_streamed_compile_equals_in_memory_compile(tmp_path: Path, config: CompileConfig) -> None:
    store = make_store(tmp_path / "data")
    memory, streamed = both(store, tmp_path, config)
    assert_same(memory, streamed)
    assert streamed.n_transitions == 6_000 and streamed.n_cells > 1


def test_streamed_compile_equals_in_memory_on_discrete_actions(tmp_path: Path) -> None:
    store = make_store(tmp_path / "data", discrete=True)
    config = CompileConfig(discretizer="grid", cells="auto", min_transitions=1.5)
    memory, streamed = both(store, tmp_path, config)
    assert_same(memory, streamed)
    # Three actions in cells of ~1.5 rows: the rule coarsens once (4000 → 2000 cells),
    # so the cells kept from scoring the second candidate are the ones checked here.
    assert [s["cells"] for s in streamed.discretizer.search_] == [4000, 2000]


def test_streamed_warm_start_equals_in_memory_warm_start(tmp_path: Path) -> None:
    store = make_store(tmp_path / "data")
    parent = compile_sim(store, 1, tmp_path / "parent", CompileConfig(cells=30))
    memory, streamed = both(store, tmp_path, CompileConfig(), parent=parent)
    assert_same(memory, streamed)
    assert streamed.parent_id == parent.artifact_id
    refit_m = compile_sim(store, None, tmp_path / "rm", parent=parent, refit=True, streamed=False)
    refit_s = compile_sim(store, None, tmp_path / "rs", parent=parent, refit=True, streamed=True)
    assert_same(refit_m, refit_s)


def test_compile_arrays_streamed_leaves_no_scratch_behind(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    obs = rng.standard_normal((500, 2))
    cols = {
        "obs": obs,
        "action": rng.uniform(-1, 1, (500, 1)),
        "reward": obs[:, 0],
        "next_obs": obs * 0.9,
        "terminated": np.zeros(500, bool),
    }
    kw: dict[str, Any] = {
        "observation_space": spaces.Box(-np.inf, np.inf, (2,)),
        "action_space": spaces.Box(-1.0, 1.0, (1,)),
    }
    a = compile_arrays(cols, tmp_path / "out" / "a", CompileConfig(cells=7), streamed=False, **kw)
    b = compile_arrays(cols, tmp_path / "out" / "b", CompileConfig(cells=7), streamed=True, **kw)
    assert_same(a, b)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a", "b"]


def test_a_source_shorter_than_its_count_is_refused_and_nothing_is_left(tmp_path: Path) -> None:
    store = make_store(tmp_path / "data", n=400)
    real_count = store.count
    store.count = lambda version=None: (real_count(version)[0] + 5, 0)  # type: ignore[method-assign]
    with pytest.raises(InputError, match="read 800 rows, its count says 805"):
        compile_sim(store, None, tmp_path / "out" / "sim", CompileConfig(cells=4), streamed=True)
    assert list((tmp_path / "out").iterdir()) == []


def test_the_compile_is_streamed_when_memory_is_short(tmp_path: Path, monkeypatch: Any) -> None:
    store = make_store(tmp_path / "data", n=300)
    calls: list[int] = []
    real = compiler.build_streamed

    def spy(*args: Any, **kw: Any) -> Any:
        calls.append(args[1])
        return real(*args, **kw)

    monkeypatch.setattr(compiler, "build_streamed", spy)
    monkeypatch.setattr(compiler, "_available_memory", lambda: 10**12)
    compile_sim(store, None, tmp_path / "roomy", CompileConfig(cells=5))
    assert calls == []
    # 600 rows of 3-D obs and 2-D actions: 1.75 × 74 bytes a row ≈ 77.7 kB in memory.
    assert compiler.in_memory_estimate(600, 3, 2) == int(1.75 * 74 * 600)
    monkeypatch.setattr(compiler, "_available_memory", lambda: 2 * 77_000)
    compile_sim(store, None, tmp_path / "short", CompileConfig(cells=5))
    assert calls == [600]


def test_npy_rows_reads_slices_of_the_file(tmp_path: Path) -> None:
    arr = np.arange(60, dtype=np.float32).reshape(20, 3)
    np.save(tmp_path / "a.npy", arr)
    rows = NpyRows(tmp_path / "a.npy")
    assert len(rows) == 20 and rows.shape == (20, 3) and rows.dtype == np.float32
    np.testing.assert_array_equal(rows[3:7], arr[3:7])
    np.testing.assert_array_equal(rows[18:40], arr[18:])
    assert rows[5:5].shape == (0, 3)
    with pytest.raises(IndexError, match="contiguous slices only"):
        rows[::2]


def test_cell_slices_cover_every_cell_in_whole_cells() -> None:
    offsets = np.array([0, 0, 5, 5, 6, 30, 31, 31, 40, 40])
    got = list(cell_slices(offsets, 8))
    # rows 0-6, a 24-row cell alone, 30-31, a 9-row cell alone, a trailing empty cell
    assert got == [(0, 4), (4, 5), (5, 7), (7, 8), (8, 9)]
    assert list(cell_slices(np.array([0, 0, 0]), 4)) == [(0, 2)]


def test_index_built_from_blocks_equals_the_index_built_whole(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    offsets = np.array([0, 4, 4, 9, 15, 15])
    x = rng.standard_normal((15, 2)).astype(np.float32)
    whole = ActionIndex.build(x, offsets)
    blocks = ActionIndex.build_from([x[:4], x[4:9], x[9:]], offsets, 2)
    whole.save(tmp_path / "a.faiss")
    blocks.save(tmp_path / "b.faiss")
    assert (tmp_path / "a.faiss").read_bytes() == (tmp_path / "b.faiss").read_bytes()
    with pytest.raises(InputError, match="does not end on a cell boundary"):
        ActionIndex.build_from([x[:5], x[5:]], offsets, 2)
    with pytest.raises(InputError, match="9 rows given, cell_offsets end at 15"):
        ActionIndex.build_from([x[:9]], offsets, 2)
