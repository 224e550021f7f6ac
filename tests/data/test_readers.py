"""A dataset read by the tools of the field: polars at a version, DuckDB over the files
:func:`version_files` lists, each giving the store's own rows for that version."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import polars as pl
import pytest
from deltalake import DeltaTable

from rehearsal_data.data.integrity import CorruptDatasetError
from rehearsal_data.data.readers import version_files
from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from tests.data.helpers import damage

OBS_DIM, ACT_DIM = 3, 1  # Pendulum-v1
SCALARS = ("episode_id", "step", "reward", "terminated", "truncated", "source")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Pendulum: version 1 of 300 random steps (two episodes, the second cut at 100),
    version 2 appends 250 more from another seed."""
    path = tmp_path_factory.mktemp("readers") / "pendulum"
    assert ingest("gym:Pendulum-v1", path, IngestOptions(steps=300, seed=0)).version == 1
    assert ingest("gym:Pendulum-v1", path, IngestOptions(steps=250, seed=1)).version == 2
    return path


def assert_same_rows(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    """Exactly the store's rows, in the store's order."""
    assert set(got) == set(want)
    for name, values in want.items():
        np.testing.assert_array_equal(got[name], values, err_msg=name)


def store_rows(path: Path, version: int) -> dict[str, np.ndarray]:
    rows = TransitionStore.open(path).read_numpy(version)
    rows.pop("info")  # null without --keep-info: compared apart
    return rows


def test_the_files_are_deltalakes_own_in_dataset_order(dataset: Path) -> None:
    assert version_files(dataset, 0) == []
    for version in (1, 2):
        files = version_files(dataset, version)
        assert sorted(files) == sorted(DeltaTable(dataset, version=version).file_uris())
        assert all(Path(f).is_absolute() and Path(f).is_file() for f in files)
    older, latest = version_files(dataset, 1), version_files(dataset)
    assert len(older) == 1 and latest[: len(older)] == older and len(latest) == 2
    assert version_files(dataset) == version_files(dataset, 2)


def test_relative_path_gives_absolute_files(dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(dataset.parent)
    assert version_files(dataset.name, 1) == version_files(dataset, 1)


@pytest.mark.parametrize("version", [1, 2])
def test_polars_reads_a_version_as_the_store_does(dataset: Path, version: int) -> None:
    want = store_rows(dataset, version)
    assert want["reward"].shape[0] == (300 if version == 1 else 550)
    df = pl.read_delta(str(dataset), version=version).sort("episode_id", "step")
    assert df["info"].null_count() == df.height
    got: dict[str, Any] = {name: df[name].to_numpy() for name in SCALARS}
    for name, width in (("obs", OBS_DIM), ("action", ACT_DIM), ("next_obs", OBS_DIM)):
        got[name] = df[name].list.to_array(width).to_numpy()  # (n, width) float64
    assert_same_rows(got, want)


@pytest.mark.parametrize("version", [1, 2])
def test_duckdb_reads_the_listed_files_as_the_store_does(dataset: Path, version: int) -> None:
    want = store_rows(dataset, version)
    files = version_files(dataset, version)
    # No ORDER BY: DuckDB keeps the files' order, which is the store's.
    relation = duckdb.sql(
        f"SELECT {', '.join(SCALARS)}, obs::DOUBLE[{OBS_DIM}] AS obs, "
        f"action::DOUBLE[{ACT_DIM}] AS action, next_obs::DOUBLE[{OBS_DIM}] AS next_obs, info IS NULL AS no_info "
        "FROM read_parquet($files)",
        params={"files": files},
    )
    columns = relation.fetchnumpy()
    assert columns.pop("no_info").all()
    got = {
        name: np.stack(values) if name in ("obs", "action", "next_obs") else np.asarray(values)
        for name, values in columns.items()
    }
    assert got["obs"].shape == (want["reward"].shape[0], OBS_DIM)
    assert_same_rows(got, want)


def test_an_older_version_stays_what_it_was_after_an_append(dataset: Path) -> None:
    """Version 1 read by polars and by DuckDB is the 300 rows of the first ingest, not the
    550 of the latest: the same episodes and the same first observations."""
    store = TransitionStore.open(dataset)
    assert store.version == 2 and store.count(1) == (300, 2)
    polars_v1 = pl.read_delta(str(dataset), version=1)
    duck_v1 = duckdb.sql(
        "SELECT count(*), count(DISTINCT episode_id), max(episode_id) FROM read_parquet($f)",
        params={"f": version_files(dataset, 1)},
    ).fetchall()
    assert polars_v1.height == 300 and duck_v1 == [(300, 2, 1)]
    assert polars_v1["source"].unique().to_list() == ["gym:Pendulum-v1"]
    first = store.read_numpy(1, ["obs"])["obs"][0]
    row = polars_v1.filter((pl.col("episode_id") == 0) & (pl.col("step") == 0))
    np.testing.assert_array_equal(row["obs"].list.to_array(OBS_DIM).to_numpy()[0], first)


def test_a_damaged_file_is_refused_by_name_unless_verify_is_off(tmp_path: Path) -> None:
    path = tmp_path / "pendulum"
    for seed in (0, 1):
        ingest("gym:Pendulum-v1", path, IngestOptions(steps=50, seed=seed))
    hit = damage(path, "part_byte_flipped")
    with pytest.raises(CorruptDatasetError, match=rf"{hit}: corrupt"):
        version_files(path)
    assert str(path.absolute() / hit) in version_files(path, verify=False)


@pytest.mark.parametrize(
    ("where", "version", "message"),
    [
        ("dataset", 3, "unknown version 3; versions are 0..2"),
        ("dataset", -1, "unknown version -1"),
        ("nothing", None, "no dataset there"),
    ],
)
def test_refusals(
    dataset: Path, tmp_path: Path, where: str, version: int | None, message: str
) -> None:
    path = dataset if where == "dataset" else tmp_path / "nothing"
    with pytest.raises(InputError, match=message):
        version_files(path, version)
