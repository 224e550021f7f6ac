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
