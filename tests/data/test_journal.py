from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from rehearsal_data.data.journal import recover
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from tests.data.helpers import ACT_SPACE, OBS_SPACE, episodes


def _episode(seed: int, length: int = 4) -> dict:
    cols = episodes(1, length, seed=seed)
    cols.pop("episode_id")
    return cols


@pytest.fixture
def store(tmp_path: Path) -> TransitionStore:
    return TransitionStore.create(tmp_path / "ds", OBS_SPACE, ACT_SPACE)


def test_commit_makes_one_version(store: TransitionStore) -> None:
    with store.writer({"kind": "test", "run": "r1"}) as w:
        for seed in range(3):
            w.add_episode(_episode(seed))
        assert w.pending_transitions == 12
        assert store.version == 0  # durable in the journal, not yet a version
        assert w.commit() == 1
        w.add_episode(_episode(9))
    store = TransitionStore.open(store.path)
    assert store.version == 2
    assert store.count() == (16, 4)
    assert store.history()[1].source == {"kind": "test", "run": "r1"}
    assert not list((store.path / "_rehearsal" / "journal").glob("*.arrows"))


def test_bad_episode_is_refused_and_others_kept(store: TransitionStore) -> None:
    with store.writer({"kind": "test"}) as w:
        w.add_episode(_episode(0))
        bad = _episode(1)
        bad["obs"][0, 0] = np.nan
        with pytest.raises(InputError, match="NaN"):
            w.add_episode(bad)
    assert TransitionStore.open(store.path).count() == (4, 1)


def test_exception_in_block_still_commits_finished_episodes(store: TransitionStore) -> None:
    with pytest.raises(RuntimeError), store.writer({"kind": "test"}) as w:
        w.add_episode(_episode(0))
        raise RuntimeError("policy crashed")
    assert TransitionStore.open(store.path).count() == (4, 1)


def test_recovery_after_kill_9(store: TransitionStore, tmp_path: Path) -> None:
    """A writer killed with SIGKILL loses nothing it had made durable."""
    flag = tmp_path / "written"
    script = textwrap.dedent(
        f"""
        import time, sys
        sys.path.insert(0, {str(Path(__file__).parents[2])!r})
        from rehearsal_data.data.store import TransitionStore
        from tests.data.test_journal import _episode
        store = TransitionStore.open({str(store.path)!r})
        w = store.writer({{"kind": "test", "run": "killed"}}, sync_seconds=0)
        for seed in range(5):
            w.add_episode(_episode(seed))
        open({str(flag)!r}, "w").close()
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.time() + 60
        while not flag.exists():
            assert proc.poll() is None, "writer process died early"
            assert time.time() < deadline
            time.sleep(0.05)
        # While the writer lives, its journal is locked: recovery leaves it alone.
        assert recover(TransitionStore.open(store.path)) == []
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    reopened = TransitionStore.open(store.path)
    assert reopened.version == 0
    assert reopened.recover() == [1]
    assert reopened.count() == (20, 5)
    assert reopened.history()[1].source == {"kind": "test", "run": "killed", "recovered": True}
    np.testing.assert_allclose(reopened.read_numpy()["obs"][:4], _episode(0)["obs"])
    assert reopened.recover() == []  # idempotent


def test_torn_tail_is_dropped(store: TransitionStore) -> None:
    w = store.writer({"kind": "test"}, sync_seconds=0)
    w.add_episode(_episode(0))
    w.add_episode(_episode(1))
    path = w.journal_path
    w._file.flush()
    size = path.stat().st_size
    # Simulate a crash in the middle of writing the second batch: cut the file short.
    data = path.read_bytes()
    w._file.close()  # drop the lock as a dead process would
    w._file = None
    w._stream = None
    w._closed = True
    path.write_bytes(data[: size - 40])
    assert TransitionStore.open(store.path).recover() == [1]
    assert TransitionStore.open(store.path).count() == (4, 1)


def test_recovery_does_not_commit_twice(store: TransitionStore) -> None:
    """A crash after the commit but before the journal was removed."""
    w = store.writer({"kind": "test"})
    w.add_episode(_episode(0))
    path = w.journal_path
    saved = path.read_bytes()
    w.close()
    path.write_bytes(saved)  # the file "survived" the crash
    assert TransitionStore.open(store.path).recover() == []
    assert TransitionStore.open(store.path).count() == (4, 1)
    assert not path.exists()


def test_packed_batches_are_what_pyarrow_writes(store: TransitionStore) -> None:
    """The journal writes n-row batches from a header template; pyarrow reads them back."""
    import pyarrow as pa

    w = store.writer({"kind": "test"})
    assert w._header is not None  # the template was found and checked
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 17, 300):
        rows = w.layout.pack(
            {
                "step": np.arange(n),
                "terminated": np.zeros(n, bool),
                "truncated": np.arange(n) == n - 1,
                "reward": rng.normal(size=n),
                "obs": rng.normal(size=(n, w.layout.obs_width)),
                "action": rng.uniform(-1, 1, size=(n, w.layout.action_width)),
                "next_obs": rng.normal(size=(n, w.layout.obs_width)),
            }
        )
        assert w._header(n) + rows.tobytes() == w._message(rows)
        w.add_packed(rows)
    w._file.flush()
    with pa.ipc.open_stream(pa.memory_map(str(w.journal_path))) as reader:
        assert [b.num_rows for b in reader] == [1, 2, 5, 17, 300]
    w.close()
    assert TransitionStore.open(store.path).count() == (325, 5)


def test_packed_rows_are_checked_like_columns(store: TransitionStore) -> None:
    with store.writer({"kind": "test"}) as w:
        good = w.layout.pack(_episode(0))
        w.add_packed(good)
        bad = good.copy()
        bad[2, w.layout.action.start] = 5.0  # outside the Box action space
        with pytest.raises(InputError, match="column 'action' row 2"):
            w.add_packed(bad)
        bad = good.copy()
        bad[1, w.layout.next_obs.start] = np.inf
        with pytest.raises(InputError, match="column 'next_obs' holds NaN or inf"):
            w.add_packed(bad)
        bad = good.copy()
        bad[3, 0] = 1.0  # steps not rising
        with pytest.raises(InputError, match="has step 1 more than once"):
            w.add_packed(bad)
    assert TransitionStore.open(store.path).count() == (4, 1)


def test_journal_in_the_earlier_layout_is_recovered(store: TransitionStore) -> None:
    """Journals written before the packed layout (the store's columns) still recover."""
    import json

    import pyarrow as pa

    from rehearsal_data.data.schema import arrow_schema, columns_to_batch, validate_columns

    directory = store.path / "_rehearsal" / "journal"
    directory.mkdir(parents=True)
    schema = arrow_schema(with_info=True).with_metadata(
        {b"rehearsal.source": json.dumps({"kind": "old"}).encode(), b"rehearsal.journal": b"j1"}
    )
    with pa.OSFile(str(directory / "j1.arrows"), "wb") as fh, pa.ipc.new_stream(fh, schema) as s:
        for i in range(2):
            cols = {**_episode(i), "episode_id": np.full(4, i)}
            valid = validate_columns(cols, OBS_SPACE, ACT_SPACE)
            s.write_batch(columns_to_batch(valid, "", with_info=True))
    assert store.recover() == [1]
    data = TransitionStore.open(store.path).read_numpy()
    np.testing.assert_allclose(data["obs"][4:], _episode(1)["obs"])
    assert TransitionStore.open(store.path).history()[1].source == {
        "kind": "old",
        "recovered": True,
    }
