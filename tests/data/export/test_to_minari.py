"""Export to Minari: round trips through the Minari source, splits, and every refusal."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.data.export import export_minari
from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError
from tests.data.export.helpers import TRANSITION, assert_same, write_log
from tests.data.helpers import episodes

minari = pytest.importorskip("minari")
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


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
