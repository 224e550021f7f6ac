"""Parquet/CSV sources: store columns as lists or flat columns, mappings, spaces, refusals."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from gymnasium import spaces

from rehearsal_data.data.sources import IngestOptions, ingest
from rehearsal_data.data.sources.files import parse_mapping, read_files
from rehearsal_data.data.store import TransitionStore
from rehearsal_data.errors import InputError


def make_log(
    episodes: int = 3, length: int = 5, obs_dim: int = 3, act_dim: int = 1, seed: int = 0
) -> dict:
    """A known log: obs in [-1, 1], actions in [-2, 2], the last episode cut without a flag."""
    rng = np.random.default_rng(seed)
    n = episodes * length
    obs = rng.uniform(-1, 1, (n, obs_dim))
    terminated = np.zeros(n, bool)
    terminated[length - 1 :: length] = True
    terminated[-1] = False  # an episode still running when the log stopped
    return {
        "episode_id": np.repeat(np.arange(episodes) * 10 + 7, length),  # ids are keys, not 0..E-1
        "step": np.tile(np.arange(length), episodes),
        "obs": obs,
        "action": rng.uniform(-2, 2, (n, act_dim)),
        "reward": rng.normal(size=n),
        "next_obs": np.roll(obs, -1, axis=0),
        "terminated": terminated,
        "truncated": np.zeros(n, bool),
    }


def as_lists(log: dict) -> pa.Table:
    return pa.table({k: list(v) if np.ndim(v) == 2 else v for k, v in log.items()})


def as_flat(log: dict) -> pd.DataFrame:
    cols = {}
    for k, v in log.items():
        if np.ndim(v) == 2:
            for i in range(v.shape[1]):
                cols[f"{k}_{i}"] = v[:, i]
        else:
            cols[k] = v
    return pd.DataFrame(cols)


def assert_stored(path: Path, log: dict) -> None:
    got = TransitionStore.open(path).read_numpy()
    order = np.lexsort((log["step"], log["episode_id"]))
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated", "step"):
        np.testing.assert_allclose(got[name], np.asarray(log[name])[order], err_msg=name)
    # Episodes are renumbered 0..E-1 in order of first appearance.
    np.testing.assert_array_equal(
        np.unique(got["episode_id"]), np.arange(len(np.unique(log["episode_id"])))
    )


@pytest.mark.parametrize("form", ["parquet-lists", "parquet-flat", "csv-flat", "csv-json-lists"])
def test_store_columns_need_no_mapping(tmp_path: Path, form: str) -> None:
    log = make_log()
    file = tmp_path / ("log.csv" if form.startswith("csv") else "log.parquet")
    if form == "parquet-lists":
        pq.write_table(as_lists(log), file)
    elif form == "parquet-flat":
        pq.write_table(pa.Table.from_pandas(as_flat(log)), file)
    elif form == "csv-flat":
        as_flat(log).to_csv(file, index=False)
    else:
        frame = pd.DataFrame(
            {k: [str(r.tolist()) for r in v] if np.ndim(v) == 2 else v for k, v in log.items()}
        )
        frame.to_csv(file, index=False)
    result = ingest(str(file), tmp_path / "ds")
    assert (result.version, result.added_transitions, result.added_episodes) == (1, 15, 3)
    assert_stored(tmp_path / "ds", log)


def test_flat_columns_are_ordered_by_number_not_text(tmp_path: Path) -> None:
    log = make_log(obs_dim=12)
    frame = as_flat(log)
    frame = frame[sorted(frame.columns)]  # obs_10 before obs_2 in text order
    pq.write_table(pa.Table.from_pandas(frame), tmp_path / "log.parquet")
    ingest(str(tmp_path / "log.parquet"), tmp_path / "ds")
    assert_stored(tmp_path / "ds", log)


def test_folder_reads_every_file_and_keys_episodes_per_file(tmp_path: Path) -> None:
    folder = tmp_path / "logs"
    (folder / "day2").mkdir(parents=True)
    first, second = make_log(seed=1), make_log(seed=2)  # same episode ids in both files
    pq.write_table(as_lists(first), folder / "a.parquet")
    as_flat(second).to_csv(folder / "day2" / "b.csv", index=False)
    result = ingest(str(folder), tmp_path / "ds")
    assert (result.added_transitions, result.added_episodes) == (30, 6)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    np.testing.assert_allclose(got["obs"][:15], first["obs"])
    np.testing.assert_allclose(got["obs"][15:], second["obs"])


def test_mapping_renames_stacks_and_globs(tmp_path: Path) -> None:
    log = make_log(act_dim=2)
    frame = pd.DataFrame(
        {
            "run": log["episode_id"],
            "t": log["step"],
            "x": log["obs"][:, 0],
            "y": log["obs"][:, 1],
            "z": log["obs"][:, 2],
            "u0": log["action"][:, 0],
            "u1": log["action"][:, 1],
            "r": log["reward"],
            "done": log["terminated"].astype(int),
            "cut": log["truncated"],
            "comment": "kept out",
        }
    )
    frame["next_obs"] = [list(v) for v in log["next_obs"]]
    pq.write_table(pa.Table.from_pandas(frame), tmp_path / "log.parquet")
    mapping, _ = parse_mapping(
        [
            "run=episode_id",
            "t=step",
            "x,y,z=obs",
            "u*=action",
            "r=reward",
            "done=terminated",
            "cut=truncated",
        ]
    )
    result = ingest(str(tmp_path / "log.parquet"), tmp_path / "ds", IngestOptions(mapping=mapping))
    assert result.notes == ("log.parquet: ignored columns comment",)
    assert_stored(tmp_path / "ds", log)


def test_rows_are_ordered_by_episode_then_step(tmp_path: Path) -> None:
    log = make_log()
    shuffled = np.random.default_rng(3).permutation(15)
    pq.write_table(
        as_lists({k: np.asarray(v)[shuffled] for k, v in log.items()}), tmp_path / "log.parquet"
    )
    ingest(str(tmp_path / "log.parquet"), tmp_path / "ds")
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    np.testing.assert_array_equal(got["step"], np.tile(np.arange(5), 3))


def test_inferred_spaces_are_recorded(tmp_path: Path) -> None:
    log = make_log(act_dim=2)
    pq.write_table(as_lists(log), tmp_path / "log.parquet")
    ingest(str(tmp_path / "log.parquet"), tmp_path / "ds")
    store = TransitionStore.open(tmp_path / "ds")
    assert store.spaces_inferred and store.env_id is None
    assert store.observation_space == spaces.Box(-np.inf, np.inf, (3,), np.float64)
    np.testing.assert_allclose(store.action_space.low, log["action"].min(axis=0))
    np.testing.assert_allclose(store.action_space.high, log["action"].max(axis=0))


def test_integer_action_column_infers_discrete(tmp_path: Path) -> None:
    log = make_log()
    log["action"] = np.random.default_rng(0).integers(0, 3, 15)
    log["action"][0] = 2  # make sure the top value is seen
    pq.write_table(as_lists(log), tmp_path / "log.parquet")
    ingest(str(tmp_path / "log.parquet"), tmp_path / "ds")
    assert TransitionStore.open(tmp_path / "ds").action_space == spaces.Discrete(3)


def test_env_gives_spaces(tmp_path: Path) -> None:
    log = make_log()
    log["action"] = np.clip(log["action"], -2, 2)
    log["obs"][:, 2] *= 8
    pq.write_table(as_lists(log), tmp_path / "log.parquet")
    ingest(str(tmp_path / "log.parquet"), tmp_path / "ds", IngestOptions(env_id="Pendulum-v1"))
    store = TransitionStore.open(tmp_path / "ds")
    assert store.env_id == "Pendulum-v1" and not store.spaces_inferred
    assert store.action_space.shape == (1,) and float(store.action_space.high[0]) == 2.0


def test_append_checks_the_dataset_spaces(tmp_path: Path) -> None:
    pq.write_table(as_lists(make_log()), tmp_path / "a.parquet")
    ingest(str(tmp_path / "a.parquet"), tmp_path / "ds")
    wide = make_log(obs_dim=4)
    pq.write_table(as_lists(wide), tmp_path / "b.parquet")
    with pytest.raises(InputError, match="column 'obs' must have width 3, got 4"):
        ingest(str(tmp_path / "b.parquet"), tmp_path / "ds")
    assert TransitionStore.open(tmp_path / "ds").version == 1


def test_info_column_kept_on_request(tmp_path: Path) -> None:
    log = make_log()
    table = as_lists(log).append_column("info", pa.array([f'{{"i": {i}}}' for i in range(15)]))
    pq.write_table(table, tmp_path / "log.parquet")
    ingest(str(tmp_path / "log.parquet"), tmp_path / "ds", IngestOptions(keep_info=True))
    assert list(TransitionStore.open(tmp_path / "ds").read_numpy(columns=["info"])["info"][:2]) == [
        '{"i": 0}',
        '{"i": 1}',
    ]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: t.drop_columns(["step"]), "no column for field 'step'"),
        (lambda t: t.drop_columns(["next_obs"]), "no column for field 'next_obs'"),
        (
            lambda t: t.set_column(1, "step", pa.array(np.tile(np.arange(-1, 4), 3))),
            "starts at step -1; steps count from 0",
        ),
        (lambda t: t.set_column(6, "terminated", pa.array(np.full(15, 0.5))), "must hold booleans"),
        (lambda t: t.set_column(2, "obs", pa.array(["a"] * 15)), "must hold numbers or JSON lists"),
        (
            lambda t: t.set_column(4, "reward", pa.array([None] + [1.0] * 14)),
            "missing value at row 0",
        ),
        (
            lambda t: t.set_column(2, "obs", pa.array([[0.0, 1.0]] + [[0.0, 1.0, 2.0]] * 14)),
            "rows of different lengths",
        ),
    ],
)
def test_bad_files_are_refused(tmp_path: Path, change, message: str) -> None:
    pq.write_table(change(as_lists(make_log())), tmp_path / "log.parquet")
    with pytest.raises(InputError, match=re.escape(message)):
        read_files(tmp_path / "log.parquet")


def test_nan_is_refused_and_no_dataset_is_left(tmp_path: Path) -> None:
    log = make_log()
    log["next_obs"][4, 1] = np.nan
    pq.write_table(as_lists(log), tmp_path / "log.parquet")
    with pytest.raises(
        InputError, match=r"field 'next_obs' must be finite, got \[.*nan.*\] at row 4"
    ):
        ingest(str(tmp_path / "log.parquet"), tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


def test_parse_mapping_refusals() -> None:
    with pytest.raises(InputError, match="expects COLUMN=FIELD"):
        parse_mapping(["obs"])
    with pytest.raises(InputError, match="unknown field 'state'"):
        parse_mapping(["s=state"])
    with pytest.raises(InputError, match="mapped more than once"):
        parse_mapping(["a=obs", "b=obs"])


def test_folder_skips_hidden_and_underscore_entries(tmp_path: Path) -> None:
    folder = tmp_path / "logs"
    (folder / "_temporary").mkdir(parents=True)
    pq.write_table(as_lists(make_log()), folder / "part-0.parquet")
    (folder / "_temporary" / "part-1.parquet").write_text("half written")
    (folder / ".hidden.parquet").write_text("not parquet")
    (folder / "_SUCCESS").write_text("")
    assert ingest(str(folder), tmp_path / "ds").added_transitions == 15


def test_a_dataset_is_not_a_folder_of_logs(tmp_path: Path) -> None:
    pq.write_table(as_lists(make_log()), tmp_path / "log.parquet")
    ingest(str(tmp_path / "log.parquet"), tmp_path / "ds")
    with pytest.raises(InputError, match="is a Delta table"):
        ingest(str(tmp_path / "ds"), tmp_path / "other")
