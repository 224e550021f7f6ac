"""Export to Parquet: round trips through the files source, and every refusal."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from gymnasium import spaces

from rehearsal_data.data.export import PARQUET_META_KEY, export_parquet
from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from tests.data.export.helpers import SAME, assert_same
from tests.data.helpers import episodes

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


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
