"""Exports: Parquet and Minari round trips through the existing sources, and every refusal."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from gymnasium import spaces

from rehearsal_data.data.export import PARQUET_META_KEY, export_minari, export_parquet
from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from tests.data.helpers import episodes

minari = pytest.importorskip("minari")
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

#: The Minari source's fixture: a Minari root in tmp_path, and no network at all.

#: What a round trip must give back exactly (the store renumbers episodes the same way).
SAME = ("episode_id", "step", "obs", "action", "reward", "next_obs", "terminated", "truncated")
#: Minari has no step column: a round trip through it keeps every transition in order.
TRANSITION = ("obs", "action", "reward", "next_obs", "terminated", "truncated")


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray], names=SAME) -> None:
    assert a["reward"].shape == b["reward"].shape
    for name in names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.fixture
def pendulum(tmp_path: Path) -> Path:
    """Pendulum-v1: version 1 has 450 steps (3 episodes of 200, the last cut), version 2 +100."""
    path = tmp_path / "pendulum"
    ingest("gym:Pendulum-v1", path, IngestOptions(steps=450, seed=0, keep_info=True))
    ingest("gym:Pendulum-v1", path, IngestOptions(steps=100, seed=1))
    return path


@pytest.fixture
def cartpole(tmp_path: Path) -> Path:
    path = tmp_path / "cartpole"
    ingest("gym:CartPole-v1", path, IngestOptions(episodes=4, seed=0))
    return path


def write_log(path: Path, columns: dict[str, Any]) -> Path:
    pq.write_table(
        pa.table({k: list(v) if np.ndim(v) == 2 else v for k, v in columns.items()}), path
    )
    return path


@pytest.fixture
def from_files(tmp_path: Path) -> Path:
    """No env id, inferred spaces; episode 0's observations jump between steps 3 and 4."""
    log = episodes(3, 6, seed=0)
    log["next_obs"][:-1] = log["obs"][1:]  # observations follow on within each episode...
    log["next_obs"][3] += 0.5  # ...except at one step of episode 0
    for end in (5, 11, 17):
        log["next_obs"][end] = log["obs"][end] + 0.1
    path = tmp_path / "files"
    ingest(str(write_log(tmp_path / "log.parquet", log)), path)
    return path


# -- Parquet ----------------------------------------------------------------------------


def test_parquet_round_trip_of_one_version(pendulum: Path, tmp_path: Path) -> None:
    out = tmp_path / "p1.parquet"
    result = export_parquet(f"{pendulum}@1", out)
    assert (result.version, result.transitions, result.episodes) == (1, 450, 3)
    assert result.to_json() == {
        "dataset": str(pendulum),
        "version": 1,
        "transitions": 450,
        "episodes": 3,
        "out": str(out),
    }
    back = ingest(str(out), tmp_path / "back", IngestOptions(env_id="Pendulum-v1", keep_info=True))
    assert (back.transitions, back.episodes) == (450, 3)
    original = TransitionStore.open(pendulum)
    copy = TransitionStore.open(tmp_path / "back")
    assert copy.env_id == "Pendulum-v1"
    assert (copy.observation_space, copy.action_space) == (
        original.observation_space,
        original.action_space,
    )
    a, b = original.read_numpy(version=1), copy.read_numpy()
    assert_same(a, b, (*SAME, "info"))
    assert b["info"][0] is not None


def test_parquet_columns_and_metadata(pendulum: Path, tmp_path: Path) -> None:
    export_parquet(pendulum, tmp_path / "all.parquet")
    table = pq.read_table(tmp_path / "all.parquet")
    assert table.column_names == [*SAME, "source", "info"]
    assert table.schema.field("obs").type == pa.list_(pa.float64(), 3)
    assert table.schema.field("action").type == pa.list_(pa.float64(), 1)
    assert table.num_rows == 550
    assert set(table.column("source").to_pylist()) == {"gym:Pendulum-v1"}
    # Version 2 kept no infos: its rows have none, version 1's have.
    assert table.column("info").null_count == 100
    record = json.loads(table.schema.metadata[PARQUET_META_KEY])
    store = TransitionStore.open(pendulum)
    assert record["version"] == 2 and record["env_id"] == "Pendulum-v1"
    assert record["fingerprint"] == store.fingerprint(2)
    assert record["observation_space"]["shape"] == [3]
    assert record["action_space"]["low"] == [-2.0] and record["action_space"]["high"] == [2.0]


def test_parquet_without_infos_has_no_info_column(cartpole: Path, tmp_path: Path) -> None:
    export_parquet(cartpole, tmp_path / "c.parquet")
    assert "info" not in pq.read_schema(tmp_path / "c.parquet").names


def test_parquet_round_trip_discrete(cartpole: Path, tmp_path: Path) -> None:
    export_parquet(cartpole, tmp_path / "c.parquet")
    ingest(str(tmp_path / "c.parquet"), tmp_path / "back", IngestOptions(env_id="CartPole-v1"))
    copy = TransitionStore.open(tmp_path / "back")
    assert copy.action_space == spaces.Discrete(2)
    assert_same(TransitionStore.open(cartpole).read_numpy(), copy.read_numpy())


def test_parquet_round_trip_without_env_takes_the_exported_spaces(
    cartpole: Path, tmp_path: Path
) -> None:
    export_parquet(cartpole, tmp_path / "c.parquet")
    result = ingest(str(tmp_path / "c.parquet"), tmp_path / "back", IngestOptions())
    copy, original = TransitionStore.open(tmp_path / "back"), TransitionStore.open(cartpole)
    # Not inferred again (that would make the float action column a Box): the record's.
    assert (copy.env_id, copy.action_space) == ("CartPole-v1", spaces.Discrete(2))
    assert copy.observation_space == original.observation_space
    assert not copy.spaces_inferred and copy.history()[-1].source["spaces"] == "export"
    assert result.notes == ()  # its source column is the export's own, not a foreign column
    assert_same(original.read_numpy(), copy.read_numpy())
    assert result.transitions == original.count()[0]


def test_a_broken_export_record_is_refused(cartpole: Path, tmp_path: Path) -> None:
    export_parquet(cartpole, tmp_path / "c.parquet")
    table = pq.read_table(tmp_path / "c.parquet")
    pq.write_table(table.replace_schema_metadata({PARQUET_META_KEY: b"{}"}), tmp_path / "b.parquet")
    with pytest.raises(InputError, match="'rehearsal' metadata is not a rehearsal export's record"):
        ingest(str(tmp_path / "b.parquet"), tmp_path / "back", IngestOptions())
    assert not (tmp_path / "back").exists()


def test_parquet_round_trip_without_env_infers_the_same_spaces(
    from_files: Path, tmp_path: Path
) -> None:
    export_parquet(from_files, tmp_path / "f.parquet")
    ingest(str(tmp_path / "f.parquet"), tmp_path / "back")
    original, copy = TransitionStore.open(from_files), TransitionStore.open(tmp_path / "back")
    assert copy.env_id is None and copy.spaces_inferred
    assert (copy.observation_space, copy.action_space) == (
        original.observation_space,
        original.action_space,
    )
    assert_same(original.read_numpy(), copy.read_numpy())


def test_parquet_never_overwrites(pendulum: Path, tmp_path: Path) -> None:
    out = tmp_path / "taken.parquet"
    out.write_bytes(b"precious")
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(InputError, match=re.escape(f"--out {str(out)!r} already exists")):
        export_parquet(pendulum, out)
    assert out.read_bytes() == b"precious"
    assert sorted(tmp_path.rglob("*")) == before


@pytest.mark.parametrize(
    ("ref", "out", "message"),
    [
        ("{ds}@9", "x.parquet", "unknown version 9; versions are 0..2"),
        ("{ds}@0", "x.parquet", "@0: the version holds no transitions; nothing to export"),
        ("{tmp}/nothing", "x.parquet", "no dataset there"),
        ("{ds}", "x.csv", "expected a .parquet file name, got suffix '.csv'"),
        ("{ds}", "no/such/x.parquet", "does not exist"),
    ],
)
def test_parquet_refusals_leave_nothing(
    pendulum: Path, tmp_path: Path, ref: str, out: str, message: str
) -> None:
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(InputError, match=re.escape(message)):
        export_parquet(ref.format(ds=pendulum, tmp=tmp_path), tmp_path / out)
    assert sorted(tmp_path.rglob("*")) == before


def test_parquet_interrupted_leaves_nothing(pendulum: Path, tmp_path: Path) -> None:
    def interrupt(n: int = 1) -> None:
        raise KeyboardInterrupt

    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(KeyboardInterrupt):
        export_parquet(pendulum, tmp_path / "x.parquet", interrupt)
    assert sorted(tmp_path.rglob("*")) == before


def test_parquet_round_trip_of_a_recorder_piece(tmp_path: Path) -> None:
    from tests.data.helpers import ACT_SPACE, OBS_SPACE

    store = TransitionStore.create(tmp_path / "ds", OBS_SPACE, ACT_SPACE)
    piece = episodes(1, 4, seed=2)
    piece["step"] = piece["step"] + 3  # what a recorder stores after a cut at step 3
    store.append(piece, source={"kind": "test"})
    export_parquet(tmp_path / "ds", tmp_path / "r.parquet")
    ingest(str(tmp_path / "r.parquet"), tmp_path / "back")
    assert_same(store.read_numpy(), TransitionStore.open(tmp_path / "back").read_numpy())


# -- Minari -----------------------------------------------------------------------------


def test_minari_round_trip_box(pendulum: Path, minari_root: Path, tmp_path: Path) -> None:
    result = export_minari(f"{pendulum}@1", "rehearsal/pendulum-v0")
    assert result.to_json() == {
        "dataset": str(pendulum),
        "version": 1,
        "transitions": 450,
        "episodes": 3,
        "minari_id": "rehearsal/pendulum-v0",
        "minari_episodes": 3,
    }
    assert result.notes == (
        "the version's infos are not exported to Minari (the Parquet export keeps them)",
    )
    dataset = minari.load_dataset("rehearsal/pendulum-v0", download=False)
    assert (dataset.total_episodes, dataset.total_steps) == (3, 450)
    assert dataset.env_spec is not None and dataset.env_spec.id == "Pendulum-v1"
    store = TransitionStore.open(pendulum)
    assert dataset.observation_space == store.observation_space
    assert dataset.action_space == store.action_space
    episode = next(dataset.iterate_episodes())
    assert episode.observations.shape == (201, 3) and episode.actions.shape == (200, 1)
    assert episode.observations.dtype == np.float32

    back = ingest("minari:rehearsal/pendulum-v0", tmp_path / "back")
    copy = TransitionStore.open(tmp_path / "back")
    assert (back.transitions, back.episodes, copy.env_id) == (450, 3, "Pendulum-v1")
    # Steps too: every episode here starts at 0 and follows on.
    assert_same(store.read_numpy(version=1), copy.read_numpy())
    assert not [p for p in minari_root.iterdir() if p.name.startswith(".")]


def test_minari_round_trip_discrete(cartpole: Path, minari_root: Path, tmp_path: Path) -> None:
    result = export_minari(cartpole, "cartpole-v3")
    assert (result.notes, result.minari_episodes) == ((), 4)
    dataset = minari.load_dataset("cartpole-v3", download=False)
    assert dataset.action_space == spaces.Discrete(2)
    assert next(dataset.iterate_episodes()).actions.dtype == np.int64
    ingest("minari:cartpole-v3", tmp_path / "back")
    copy = TransitionStore.open(tmp_path / "back")
    assert (copy.env_id, copy.action_space) == ("CartPole-v1", spaces.Discrete(2))
    assert_same(TransitionStore.open(cartpole).read_numpy(), copy.read_numpy())


def test_minari_splits_where_observations_jump(
    from_files: Path, minari_root: Path, tmp_path: Path
) -> None:
    result = export_minari(from_files, "rehearsal/files-v0")
    assert (result.episodes, result.minari_episodes) == (3, 4)
    assert result.notes == (
        "1 episode(s) have observations that do not follow on (next_obs[t] != obs[t+1]) "
        "and were split there: 4 Minari episodes from 3; every transition is kept",
    )
    dataset = minari.load_dataset("rehearsal/files-v0", download=False)
    assert dataset.env_spec is None
    assert [len(e) for e in dataset.iterate_episodes()] == [4, 2, 6, 6]
    first, second = list(dataset.iterate_episodes())[:2]
    # The piece before the jump ends as the stored transition did: neither flag is set.
    assert not first.terminations[-1] and not first.truncations[-1]
    assert second.terminations[-1]

    ingest("minari:rehearsal/files-v0", tmp_path / "back")
    original, copy = TransitionStore.open(from_files), TransitionStore.open(tmp_path / "back")
    assert copy.env_id is None
    assert (copy.observation_space, copy.action_space) == (
        original.observation_space,
        original.action_space,
    )
    a, b = original.read_numpy(), copy.read_numpy()
    assert_same(a, b, TRANSITION)
    assert b["step"].tolist() == [0, 1, 2, 3, 0, 1, *range(6), *range(6)]


def test_minari_splits_where_steps_skip(minari_root: Path, tmp_path: Path) -> None:
    from tests.data.helpers import ACT_SPACE, OBS_SPACE

    store = TransitionStore.create(tmp_path / "ds", OBS_SPACE, ACT_SPACE)
    log = episodes(1, 4, seed=3)
    log["next_obs"][:-1] = log["obs"][1:]
    log["step"] = np.array([0, 1, 5, 6])  # the observations follow on; the steps do not
    store.append(log, source={"kind": "test"})
    assert export_minari(tmp_path / "ds", "rehearsal/skip-v0").minari_episodes == 2


def test_minari_notes_values_its_dtype_rounds(minari_root: Path, tmp_path: Path) -> None:
    """float64 logs checked against a float32 env: the Minari dataset holds float32."""
    log = episodes(2, 5, seed=1)
    log["obs"] = np.c_[np.cos(log["obs"][:, :1]), np.sin(log["obs"][:, :1]), log["obs"][:, 1:]]
    log["next_obs"] = log["obs"] + 0.0
    log["next_obs"][:-1] = log["obs"][1:]
    ingest(
        str(write_log(tmp_path / "log.parquet", log)),
        tmp_path / "ds",
        IngestOptions(env_id="Pendulum-v1"),
    )
    result = export_minari(tmp_path / "ds", "rehearsal/rounded-v0")
    assert len(result.notes) == 1
    assert re.fullmatch(
        r"\d+ value\(s\) changed when cast to the spaces' dtypes \(float32, float32\)",
        result.notes[0],
    )
    ingest("minari:rehearsal/rounded-v0", tmp_path / "back")
    a = TransitionStore.open(tmp_path / "ds").read_numpy()
    b = TransitionStore.open(tmp_path / "back").read_numpy()
    np.testing.assert_allclose(b["obs"], a["obs"], rtol=1e-6)
    assert not np.array_equal(b["obs"], a["obs"])


def test_minari_without_a_makeable_env_has_no_env_spec(minari_root: Path, tmp_path: Path) -> None:
    from tests.data.helpers import ACT_SPACE, OBS_SPACE

    store = TransitionStore.create(tmp_path / "ds", OBS_SPACE, ACT_SPACE, env_id="NoSuchEnv-v0")
    store.append(episodes(2, 5), source={"kind": "test"})
    result = export_minari(tmp_path / "ds", "rehearsal/nosuch-v0")
    assert result.notes[0].startswith("env 'NoSuchEnv-v0' cannot be made here (")
    assert result.notes[0].endswith("); the Minari dataset has no env spec")
    assert minari.load_dataset("rehearsal/nosuch-v0", download=False).env_spec is None


def test_minari_refuses_an_existing_id(
    pendulum: Path, cartpole: Path, minari_root: Path, tmp_path: Path
) -> None:
    export_minari(pendulum, "rehearsal/taken-v0")
    before = sorted(minari_root.rglob("*"))
    message = (
        "--minari 'rehearsal/taken-v0': a Minari dataset with this id already exists under "
        f"'{minari_root}'; rehearsal never overwrites"
    )
    with pytest.raises(InputError, match=re.escape(message)):
        export_minari(cartpole, "rehearsal/taken-v0")
    assert sorted(minari_root.rglob("*")) == before
    assert minari.load_dataset("rehearsal/taken-v0", download=False).total_steps == 550


@pytest.mark.parametrize("bad", ["pendulum", "ns/pendulum", "a/pendulum-v0", "../up-v0", "x y-v0"])
def test_minari_refuses_a_malformed_id(pendulum: Path, minari_root: Path, bad: str) -> None:
    with pytest.raises(InputError, match=re.escape(f"--minari {bad!r}: not a Minari dataset id")):
        export_minari(pendulum, bad)
    assert not minari_root.exists() or not any(minari_root.iterdir())


@pytest.mark.parametrize(
    ("ref", "message"),
    [("{ds}@7", "unknown version 7"), ("{ds}@0", "holds no transitions"), ("nope", "no dataset")],
)
def test_minari_refuses_bad_data_and_leaves_nothing(
    pendulum: Path, minari_root: Path, ref: str, message: str
) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        export_minari(ref.format(ds=pendulum), "rehearsal/x-v0")
    assert not minari_root.exists() or not any(minari_root.iterdir())


def test_minari_interrupted_leaves_nothing(pendulum: Path, minari_root: Path) -> None:
    calls = []

    def interrupt(n: int = 1) -> None:
        calls.append(n)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        export_minari(pendulum, "rehearsal/half-v0", interrupt)
    assert calls  # it got as far as writing
    assert list(minari_root.iterdir()) == []


def test_export_module_stays_in_the_data_wing() -> None:
    code = (
        "import sys, rehearsal_data.data.export; "
        "print([m for m in sys.modules if m.startswith(('rehearsal_data.sim', "
        "'rehearsal_data.train', 'cli'))])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("batch_size", [7, 200, 449])
def test_minari_episodes_across_batches(
    pendulum: Path, minari_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, batch_size
) -> None:
    """Batches cut episodes anywhere (at 200 exactly at their ends); the export is the same."""
    scan = TransitionStore.scan

    def small_batches(self, version=None, columns=None, batch_size_=batch_size):
        return scan(self, version, columns, batch_size=batch_size_)

    with monkeypatch.context() as patch:
        patch.setattr(TransitionStore, "scan", small_batches)
        result = export_minari(f"{pendulum}@1", "rehearsal/batched-v0")
    assert (result.minari_episodes, result.transitions) == (3, 450)
    dataset = minari.load_dataset("rehearsal/batched-v0", download=False)
    assert [len(e) for e in dataset.iterate_episodes()] == [200, 200, 50]
    ingest("minari:rehearsal/batched-v0", tmp_path / "back")
    store = TransitionStore.open(pendulum)
    assert_same(store.read_numpy(version=1), TransitionStore.open(tmp_path / "back").read_numpy())
