"""A dataset's integrity: records written at commit, damage refused by name, old datasets."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import rehearsal_data.data.integrity as integrity
from rehearsal_data.data.integrity import CorruptDatasetError, sha256_file
from rehearsal_data.data.schema import SIDE_DIR
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.data.verify import verify_dataset
from tests.data.helpers import ACT_SPACE, DAMAGES, OBS_SPACE, damage, episodes, snapshot


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """Versions 0 (empty), 1 and 2 (12 transitions each)."""
    store = TransitionStore.create(tmp_path / "ds", OBS_SPACE, ACT_SPACE, env_id="Point-v0")
    store.append(episodes(3, 4), source={"kind": "test"})
    store.append(episodes(3, 4, seed=1), source={"kind": "test"})
    return store.path


def _unrecorded(dataset: Path) -> Path:
    """The dataset as rehearsal wrote it before commits kept records."""
    shutil.rmtree(dataset / SIDE_DIR / "versions")
    return dataset


def test_each_commit_records_its_log_entry_and_files(dataset: Path) -> None:
    records = TransitionStore.open(dataset).records
    assert sorted(records) == [0, 1, 2]
    assert records[0]["files"] == {}
    parts = {p.name for p in dataset.glob("part-*.parquet")}
    assert set(records[1]["files"]) | set(records[2]["files"]) == parts
    assert not set(records[1]["files"]) & set(records[2]["files"])
    for version, record in records.items():
        entry = dataset / "_delta_log" / f"{version:020d}.json"
        assert record["log"] == {
            "name": f"_delta_log/{entry.name}",
            "size": entry.stat().st_size,
            "sha256": sha256_file(entry),
        }
        for name, file in record["files"].items():
            assert file == {
                "size": (dataset / name).stat().st_size,
                "sha256": sha256_file(dataset / name),
            }


@pytest.mark.parametrize("how", DAMAGES)
def test_damage_is_refused_by_every_reader_naming_the_file(dataset: Path, how: str) -> None:
    hit = damage(dataset, how)
    before = snapshot(dataset)
    named = re.escape(str(dataset / hit))

    def refused(call) -> None:
        with pytest.raises(CorruptDatasetError, match=named):
            call()

    if how in ("log_garbage", "newest_log_deleted"):
        refused(lambda: TransitionStore.open(dataset))
    else:
        store = TransitionStore.open(dataset)
        refused(lambda: store.scan())
        refused(lambda: store.read_numpy(columns=["reward"]))
        refused(lambda: store.append(episodes(1, 4, seed=7), source={"kind": "test"}))
        refused(lambda: store.writer({"kind": "test"}))
        assert store.version == 2
    report = verify_dataset(dataset)
    assert report["status"] == "corrupt"
    assert any(str(dataset / hit) in p for p in report["problems"])
    assert snapshot(dataset) == before  # nothing was written, nothing built on it


def test_an_older_version_whose_files_are_intact_still_reads(dataset: Path) -> None:
    """Damage to version 2's own file leaves version 1 readable (and verify says which)."""
    store = TransitionStore.open(dataset)
    newest = sorted(dataset.glob("part-*.parquet"), key=lambda p: p.stat().st_mtime)[-1]
    newest.write_bytes(newest.read_bytes()[:-10])
    assert store.read_numpy(version=1)["reward"].shape == (12,)
    with pytest.raises(CorruptDatasetError, match=re.escape(f"{newest}: ")):
        store.read_numpy(version=2)
    report = verify_dataset(dataset)
    assert [v["status"] for v in report["versions"]] == ["verified", "verified", "corrupt"]
    assert verify_dataset(f"{dataset}@1")["status"] == "verified"


def test_a_vanished_newest_entry_is_not_mistaken_for_an_older_version(dataset: Path) -> None:
    (dataset / "_delta_log" / f"{2:020d}.json").unlink()
    with pytest.raises(
        CorruptDatasetError, match=r"the dataset committed version 2 .* so its log has lost it"
    ):
        TransitionStore.open(dataset)


def test_an_altered_log_entry_is_refused(dataset: Path) -> None:
    """A log entry that still parses but says something else (here: the counts)."""
    entry = dataset / "_delta_log" / f"{1:020d}.json"
    entry.write_text(entry.read_text().replace('\\"transitions\\": 12', '\\"transitions\\": 13'))
    with pytest.raises(CorruptDatasetError, match=re.escape(f"{entry}: corrupt")):
        TransitionStore.open(dataset)


def test_a_damaged_record_is_refused(dataset: Path) -> None:
    record = dataset / SIDE_DIR / "versions" / f"{1:020d}.json"
    record.write_text(record.read_text()[:-5])
    with pytest.raises(CorruptDatasetError, match=re.escape(f"{record}: not a readable")):
        TransitionStore.open(dataset)


def test_a_dataset_written_before_records_opens_as_unverified(dataset: Path) -> None:
    _unrecorded(dataset)
    store = TransitionStore.open(dataset)
    assert store.read_numpy()["reward"].shape == (24,)
    check = store.verify()
    assert (check.status, check.files, check.verified_files) == ("unverified", 2, 0)
    report = verify_dataset(dataset)
    assert report["status"] == "unverified" and report["problems"] == []
    assert [v["status"] for v in report["versions"]] == ["unverified"] * 3
    # Appending gives the new version a record; the old ones stay unverified.
    assert store.append(episodes(1, 4, seed=3), source={"kind": "test"}) == 3
    report = verify_dataset(dataset)
    assert [v["status"] for v in report["versions"]] == ["unverified"] * 3 + ["verified"]
    assert (report["checked"]["hashed_files"], report["checked"]["unverified_files"]) == (1, 2)


def test_without_records_sizes_footers_and_the_log_are_still_checked(dataset: Path) -> None:
    _unrecorded(dataset)
    part = sorted(dataset.glob("part-*.parquet"))[0]
    part.write_bytes(part.read_bytes()[:100])
    with pytest.raises(CorruptDatasetError, match=re.escape(f"{part}: 100 bytes, its commit")):
        TransitionStore.open(dataset).read_numpy()
    entry = dataset / "_delta_log" / f"{1:020d}.json"
    entry.write_text("garbage\n")
    with pytest.raises(
        CorruptDatasetError,
        match=re.escape(f"{entry}: not a readable Delta log entry (line 1 is not JSON)"),
    ):
        TransitionStore.open(dataset)


def test_each_file_is_hashed_once_per_opened_store(
    dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Reading a version again (the trainer recompiles after every phase) hashes only
    files it has not seen; a new store object hashes them again."""
    hashed: list[str] = []
    real = integrity.sha256_file

    def counting(path: Path) -> str:
        if path.suffix == ".parquet":  # not the log entries, which opening checks
            hashed.append(path.name)
        return real(path)

    monkeypatch.setattr(integrity, "sha256_file", counting)
    store = TransitionStore.open(dataset)
    parts = sorted(p.name for p in dataset.glob("part-*.parquet"))
    hashed.clear()
    store.read_numpy()
    assert sorted(hashed) == parts
    hashed.clear()
    store.read_numpy(columns=["obs"])
    store.read_numpy(version=1)
    assert hashed == []
    store.append(episodes(1, 4, seed=3), source={"kind": "test"})  # records its new file
    new = (set(p.name for p in dataset.glob("part-*.parquet")) - set(parts)).pop()
    hashed.clear()
    store.read_numpy()
    assert hashed == [new]
    hashed.clear()
    TransitionStore.open(dataset).read_numpy()
    assert sorted(hashed) == sorted([*parts, new])


def test_records_are_written_for_journal_commits(dataset: Path) -> None:
    store = TransitionStore.open(dataset)
    with store.writer({"kind": "test"}) as w:
        w.add_episode({k: v for k, v in episodes(1, 5, seed=4).items() if k != "episode_id"})
    assert store.version == 3 and 3 in TransitionStore.open(dataset).records
    assert verify_dataset(dataset)["status"] == "verified"
    np.testing.assert_allclose(store.read_numpy()["reward"][-5:], episodes(1, 5, seed=4)["reward"])


def test_verify_json_fields(dataset: Path) -> None:
    report = verify_dataset(dataset)
    assert json.loads(json.dumps(report)) == report
    assert report["status"] == "verified" and report["version"] is None
    assert report["latest_version"] == 2
    assert report["checked"]["log_entries"] == report["checked"]["hashed_log_entries"] == 3
    assert report["checked"]["files"] == report["checked"]["hashed_files"] == 2
    assert report["checked"]["bytes"] == sum(
        p.stat().st_size for p in dataset.glob("part-*.parquet")
    )
    assert [v["files_added"] for v in report["versions"]] == [0, 1, 1]
