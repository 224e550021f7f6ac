from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from gymnasium import spaces

from rehearsal_data.data.store import TransitionStore, parse_ref
from rehearsal_data.errors import InputError
from tests.data.helpers import ACT_SPACE, OBS_SPACE, episodes


@pytest.fixture
def store(tmp_path: Path) -> TransitionStore:
    return TransitionStore.create(tmp_path / "ds", OBS_SPACE, ACT_SPACE, env_id="Point-v0")


def test_create_is_version_zero_and_empty(store: TransitionStore) -> None:
    assert store.version == 0
    assert store.count() == (0, 0)
    assert store.read_numpy()["obs"].shape == (0, 2)
    reopened = TransitionStore.open(store.path)
    assert reopened.env_id == "Point-v0"
    assert reopened.observation_space == OBS_SPACE
    assert reopened.action_space == ACT_SPACE


def test_append_versions_and_time_travel(store: TransitionStore) -> None:
    v1 = store.append(episodes(3, 5, seed=1), source={"kind": "file", "path": "a.parquet"})
    v2 = store.append(episodes(2, 4, seed=2), source={"kind": "file", "path": "b.parquet"})
    assert (v1, v2) == (1, 2)
    assert store.count(1) == (15, 3)
    assert store.count() == (23, 5)
    old = store.read_numpy(version=1)
    assert old["obs"].shape == (15, 2)
    np.testing.assert_allclose(old["obs"], episodes(3, 5, seed=1)["obs"])
    new = store.read_numpy()
    # The second append's episodes got fresh ids after the first's.
    assert sorted(set(new["episode_id"].tolist())) == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(new["obs"][15:], episodes(2, 4, seed=2)["obs"])
    history = store.history()
    assert [h.version for h in history] == [0, 1, 2]
    assert history[2].source == {"kind": "file", "path": "b.parquet"}
    assert history[2].added_transitions == 8 and history[2].added_episodes == 2
    assert set(new["source"].tolist()) == {"file:a.parquet", "file:b.parquet"}


def test_scan_streams_fixed_size_lists(store: TransitionStore) -> None:
    store.append(episodes(10, 10), source={"kind": "test"})
    batches = list(store.scan(columns=["obs", "action", "reward"], batch_size=32))
    assert sum(b.num_rows for b in batches) == 100
    assert len(batches) >= 3
    assert batches[0].schema.field("obs").type == pa.list_(pa.float64(), 2)
    assert batches[0].schema.field("action").type == pa.list_(pa.float64(), 1)


def test_episodes_are_grouped_in_order_of_first_appearance(store: TransitionStore) -> None:
    cols = episodes(2, 3)
    interleave = np.array([0, 3, 1, 4, 2, 5])
    mixed = {k: v[interleave] for k, v in cols.items()}
    store.append(mixed, source={"kind": "test"})
    back = store.read_numpy()
    assert back["episode_id"].tolist() == [0, 0, 0, 1, 1, 1]
    assert back["step"].tolist() == [0, 1, 2, 0, 1, 2]
    np.testing.assert_allclose(back["obs"], cols["obs"])


def test_fingerprint_is_per_version(store: TransitionStore) -> None:
    f0 = store.fingerprint()
    store.append(episodes(1, 3), source={"kind": "test"})
    assert store.fingerprint() != f0
    assert store.fingerprint(0) == f0


def test_copies_appended_apart_have_different_fingerprints(store: TransitionStore) -> None:
    import shutil

    store.append(episodes(1, 3, seed=0), source={"kind": "test"})
    copy_path = store.path.with_name("copy")
    shutil.copytree(store.path, copy_path)
    copy = TransitionStore.open(copy_path)
    assert copy.fingerprint() == store.fingerprint()  # the same data so far
    store.append(episodes(1, 3, seed=1), source={"kind": "test"})
    copy.append(episodes(1, 3, seed=2), source={"kind": "test"})
    assert copy.version == store.version == 2
    assert copy.fingerprint() != store.fingerprint()  # same table id and version, other rows
    assert copy.fingerprint(1) == store.fingerprint(1)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda c: c["obs"].__setitem__((2, 0), np.nan),
            "column 'obs' holds NaN or inf (first at row 2",
        ),
        (lambda c: c["reward"].__setitem__(1, np.inf), "column 'reward' holds NaN or inf"),
        (
            lambda c: c["action"].__setitem__((0, 0), 1.5),
            "column 'action' row 0 is [1.5], outside the space's bounds",
        ),
        (lambda c: c["next_obs"].__setitem__((4, 1), 11.0), "column 'next_obs' row 4 is"),
        (
            lambda c: c.__setitem__("obs", np.zeros((10, 3))),
            "column 'obs' must have width 2, got 3",
        ),
        (lambda c: c.pop("reward"), "missing column(s) reward"),
        (
            lambda c: c.__setitem__("terminated", np.full(10, 2)),
            "column 'terminated' must hold booleans",
        ),
        (lambda c: c.__setitem__("step", np.zeros(10)), "episode 0 has step 0 more than once"),
        (
            lambda c: c.__setitem__("obs", np.array([["a", "b"]] * 10)),
            "column 'obs' must hold numbers",
        ),
    ],
)
def test_bad_input_is_refused_and_nothing_is_written(
    store: TransitionStore, change, message: str
) -> None:
    cols = episodes(2, 5)
    change(cols)
    with pytest.raises(InputError, match=re.escape(message)):
        store.append(cols, source={"kind": "test"})
    assert store.version == 0
    assert TransitionStore.open(store.path).count() == (0, 0)


def test_empty_input_is_refused(store: TransitionStore) -> None:
    with pytest.raises(InputError, match="no transitions to store"):
        store.append({k: v[:0] for k, v in episodes(1, 3).items()}, source={"kind": "test"})


def test_discrete_actions(tmp_path: Path) -> None:
    store = TransitionStore.create(tmp_path / "d", OBS_SPACE, spaces.Discrete(3))
    cols = episodes(1, 4)
    cols["action"] = np.array([0, 2, 1, 2])
    store.append(cols, source={"kind": "test"})
    assert store.read_numpy()["action"].tolist() == [[0.0], [2.0], [1.0], [2.0]]
    cols["action"] = np.array([0, 3, 1, 2])
    with pytest.raises(
        InputError, match=re.escape("row 1 is 3, not a valid action of Discrete(3)")
    ):
        store.append(cols, source={"kind": "test"})


def test_open_refuses_what_is_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no dataset there"):
        TransitionStore.open(tmp_path / "missing")
    from deltalake import write_deltalake

    write_deltalake(tmp_path / "foreign", pa.table({"x": [1, 2]}))
    with pytest.raises(InputError, match="a Delta table, but not a rehearsal dataset"):
        TransitionStore.open(tmp_path / "foreign")


def test_create_refuses_existing(store: TransitionStore, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="a dataset already exists there"):
        TransitionStore.create(store.path, OBS_SPACE, ACT_SPACE)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x.txt").write_text("mine")
    with pytest.raises(InputError, match="exists and is not empty"):
        TransitionStore.create(tmp_path / "busy", OBS_SPACE, ACT_SPACE)


def test_open_or_create_checks_spaces(store: TransitionStore) -> None:
    with pytest.raises(InputError, match=re.escape("has observation space Box(3,)")):
        TransitionStore.open_or_create(store.path, spaces.Box(-10, 10, (3,)), ACT_SPACE, "Other-v0")
    assert TransitionStore.open_or_create(store.path, OBS_SPACE, ACT_SPACE).version == 0


def test_unknown_version(store: TransitionStore) -> None:
    with pytest.raises(InputError, match=re.escape("unknown version 7; versions are 0..0")):
        store.read_numpy(version=7)


def test_parse_ref() -> None:
    assert parse_ref("data/x@3") == (Path("data/x"), 3)
    assert parse_ref("data/x") == (Path("data/x"), None)
    with pytest.raises(InputError, match="must be a whole number, got 'latest'"):
        parse_ref("data/x@latest")


def test_crash_during_commit_leaves_last_version(store: TransitionStore, monkeypatch) -> None:
    store.append(episodes(1, 3), source={"kind": "test"})
    import rehearsal_data.data.store as store_module

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(store_module, "write_deltalake", boom)
    with pytest.raises(OSError):
        store.append(episodes(1, 3, seed=5), source={"kind": "test"})
    monkeypatch.undo()
    reopened = TransitionStore.open(store.path)
    assert reopened.version == 1 and reopened.count() == (3, 1)


def test_already_grouped_ids_keep_their_order() -> None:
    """Rows grouped already (a journal's) are not reordered, and get the same dense ids."""
    from rehearsal_data.data.store import _group_by_episode

    rng = np.random.default_rng(0)
    for ids in (np.array([0, 0, 1, 1, 1, 5, 9, 9]), np.sort(rng.integers(0, 50, 300)), [7]):
        ids = np.asarray(ids)
        order, dense, n = _group_by_episode(ids)
        assert order is None
        # Sorted ids: first appearance is sorted order, so the dense ids are np.unique's.
        assert dense.tolist() == np.unique(ids, return_inverse=True)[1].tolist()
        assert n == len(np.unique(ids))
    order, dense, n = _group_by_episode(np.array([3, 1, 3, 2]))  # the general path
    assert order.tolist() == [0, 2, 1, 3] and dense.tolist() == [0, 0, 1, 2] and n == 3


def test_concurrent_first_ingests_into_one_new_folder_both_land(tmp_path: Path) -> None:
    """Two ``ingest gym:`` at once into a folder that does not exist yet: one makes the
    dataset, the other waits for it under the dataset's lock and appends; both land."""
    import threading

    from rehearsal_data.data.sources.base import IngestOptions
    from rehearsal_data.data.sources.gym import collect

    for attempt in range(6):  # on the code before the lock, 2 of 6 failed
        target = tmp_path / f"ds{attempt}"
        barrier = threading.Barrier(2)
        errors: list[BaseException] = []

        def ingest(
            seed: int,
            target: Path = target,
            barrier: threading.Barrier = barrier,
            errors: list[BaseException] = errors,
        ) -> None:
            barrier.wait()
            try:
                collect("Pendulum-v1", target, IngestOptions(steps=50 + seed, seed=seed))
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=ingest, args=(seed,)) for seed in (0, 1)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert errors == []
        store = TransitionStore.open(target)
        assert store.version == 2 and store.count() == (101, 2)
        assert sorted(v.source["seed"] for v in store.history()[1:]) == [0, 1]
        assert store.verify().status == "verified"


def test_open_waits_for_a_creation_in_progress(tmp_path: Path) -> None:
    """A log folder without its first entry, while another process holds the lock making
    the dataset: opening waits for the lock instead of saying there is no dataset."""
    import threading
    import time

    from rehearsal_data.data.store import _lock

    path = tmp_path / "ds"
    (path / "_delta_log").mkdir(parents=True)  # what a creation shows before its first entry
    locked = threading.Event()

    def make() -> None:
        with _lock(path):
            locked.set()
            time.sleep(0.3)
            TransitionStore._create_locked(path, OBS_SPACE, ACT_SPACE, "Point-v0", False)

    maker = threading.Thread(target=make)
    maker.start()
    locked.wait()
    try:
        assert TransitionStore.open(path).env_id == "Point-v0"
    finally:
        maker.join()


def test_a_new_dataset_keeps_its_whole_log(tmp_path) -> None:
    """deltalake's checkpoints must not expire old log entries: every version stays readable."""
    store = TransitionStore.create(tmp_path / "d", OBS_SPACE, ACT_SPACE)
    from deltalake import DeltaTable

    config = DeltaTable(store.path).metadata().configuration
    assert config["delta.enableExpiredLogCleanup"] == "false"


def test_a_version_committed_by_another_delta_writer_is_not_built_on(
    store: TransitionStore,
) -> None:
    import pyarrow.parquet as pq
    from deltalake import write_deltalake

    store.append(episodes(3, 5, seed=1), source={"kind": "file", "path": "a.parquet"})
    rows = pq.read_table(store.files(1)[0]).slice(0, 4)
    write_deltalake(store.path, rows, mode="append")  # e.g. polars' write_delta
    reopened = TransitionStore.open(store.path)
    assert reopened.version == 2
    with pytest.raises(InputError, match="version 2 was not written by rehearsal"):
        reopened.append(episodes(1, 5, seed=2), source={"kind": "file", "path": "b.parquet"})
    with pytest.raises(InputError, match="version 2 was not written by rehearsal"):
        reopened.count()
    assert TransitionStore.open(store.path).version == 2  # nothing was committed
    assert reopened.count(1) == (15, 3)  # the versions before it read as they were
    assert reopened.read_numpy(version=1)["obs"].shape == (15, 2)
