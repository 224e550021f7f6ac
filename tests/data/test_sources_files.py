"""Parquet/CSV sources: store columns as lists or flat columns, mappings, spaces, refusals."""

from __future__ import annotations

import re
from dataclasses import replace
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


# -- rig logs: per-tick rows, one done column, constant flags, declared spaces ---------------


def tick_log() -> pd.DataFrame:
    """A per-tick rig log: episode 'a' hits the 4-step limit, 'b' fails at its third step.

    No next_obs column, one done column, the rig's own column names.
    """
    obs = np.arange(7 * 2, dtype=float).reshape(7, 2)
    return pd.DataFrame(
        {
            "run": ["a"] * 4 + ["b"] * 3,
            "tick": [0, 1, 2, 3, 0, 1, 2],
            "x": obs[:, 0],
            "v": obs[:, 1],
            "u": np.linspace(-1, 1, 7),
            "r": np.arange(7, dtype=float),
            "done": [False, False, False, True, False, False, True],
        }
    )


RIG_MAP = ("run=episode_id", "tick=step", "x,v=obs", "u=action", "r=reward")


def rig_options(*extra: str, **fields) -> IngestOptions:
    pairs, constants = parse_mapping([*RIG_MAP, *extra])
    return IngestOptions(mapping=pairs, constants=constants, **fields)


def test_every_missing_field_is_named_in_one_message(tmp_path: Path) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    with pytest.raises(InputError) as err:
        read_files(tmp_path / "rig.csv")
    message = str(err.value)
    assert message.count("\n") == 0
    assert (
        "no column for fields 'episode_id', 'step', 'obs', 'action', 'reward', 'next_obs', "
        "'terminated', 'truncated'" in message
    )
    # The hints a rig log needs: the next row, the done column, a constant flag.
    assert "--next-obs next-row" in message and "the file has a 'done' column" in message
    assert "--map truncated=false" in message


def test_missing_fields_and_missing_mapped_columns_come_together(tmp_path: Path) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    pairs, _ = parse_mapping(["run=episode_id", "t=step", "x,w=obs"])
    with pytest.raises(InputError) as err:
        read_files(tmp_path / "rig.csv", IngestOptions(mapping=pairs))
    message = str(err.value)
    assert "--map t=step names missing column(s) ['t']" in message
    assert "--map x,w=obs names missing column(s) ['w']" in message
    assert (
        "no column for fields 'action', 'reward', 'next_obs', 'terminated', 'truncated'" in message
    )


@pytest.mark.parametrize(
    ("means", "terminated", "truncated"),
    [
        ("terminated", [0, 0, 1, 0, 0, 1], [0] * 6),
        ("truncated", [0] * 6, [0, 0, 1, 0, 0, 1]),
    ],
)
def test_done_column_means_one_flag(tmp_path: Path, means, terminated, truncated) -> None:
    log = tick_log()
    log["next_x"], log["next_v"] = log["x"] + 100, log["v"] + 100
    log = log[log["tick"] < 3].reset_index(drop=True)  # a: ticks 0-2, b: ticks 0-2
    log.loc[[2, 5], "done"] = True
    log.to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options("next_x,next_v=next_obs", "done=done", done_means=means)
    ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    assert got["terminated"].astype(int).tolist() == terminated
    assert got["truncated"].astype(int).tolist() == truncated


def test_done_auto_truncates_at_the_limit_and_terminates_before(tmp_path: Path) -> None:
    log = tick_log()
    log["next_x"], log["next_v"] = log["x"] + 100, log["v"] + 100
    log.to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options(
        "next_x,next_v=next_obs", "done=done", done_means="auto", max_episode_steps=4
    )
    result = ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    # a: done at step 3 = the 4th step, the limit -> truncated; b: done at step 2 -> terminated.
    assert got["truncated"].tolist() == [False, False, False, True, False, False, False]
    assert got["terminated"].tolist() == [False, False, False, False, False, False, True]
    assert "rig.csv: done column 'done' as auto: 1 terminated, 1 truncated" in result.notes


def test_done_auto_refuses_a_step_past_the_limit(tmp_path: Path) -> None:
    log = tick_log()
    log["next_x"], log["next_v"] = log["x"], log["v"]
    log.to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options(
        "next_x,next_v=next_obs", "done=done", done_means="auto", max_episode_steps=3
    )
    with pytest.raises(InputError, match=re.escape("a step numbered 3 is past the limit")):
        ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    assert not (tmp_path / "ds").exists()


def test_next_obs_from_the_next_row_drops_each_episodes_last_row(tmp_path: Path) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options("done=done", done_means="terminated", next_obs="next-row")
    result = ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    obs = tick_log()[["x", "v"]].to_numpy()
    keep = [0, 1, 2, 4, 5]  # the rows with a next row in their episode
    np.testing.assert_array_equal(got["obs"], obs[keep])
    np.testing.assert_array_equal(got["next_obs"], obs[[1, 2, 3, 5, 6]])
    np.testing.assert_array_equal(got["reward"], np.asarray(keep, dtype=float))
    # Both done rows were last rows: dropped with their flag, and the note says so.
    assert not got["terminated"].any() and not got["truncated"].any()
    assert (result.added_transitions, result.added_episodes) == (5, 2)
    assert (
        "rig.csv: next_obs taken from the next row; the last row of each episode has none and "
        "was dropped (2 rows, 2 of them with an end flag, now lost)" in result.notes
    )
    source = TransitionStore.open(tmp_path / "ds").history()[-1].source
    assert source["dropped_rows"] == 2 and source["next_obs"] == "next-row"


def test_next_obs_final_row_is_the_state_the_episode_ended_in(tmp_path: Path) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options(
        "done=done", done_means="auto", max_episode_steps=3, next_obs="next-row-final"
    )
    ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    obs = tick_log()[["x", "v"]].to_numpy()
    np.testing.assert_array_equal(got["next_obs"], obs[[1, 2, 3, 5, 6]])
    # a's final state came after its 3rd step (the limit): truncated; b's after its 2nd.
    assert got["truncated"].tolist() == [False, False, True, False, False]
    assert got["terminated"].tolist() == [False, False, False, False, True]


def test_single_row_episodes_leave_no_ids_behind(tmp_path: Path) -> None:
    log = pd.concat([tick_log().iloc[:1].assign(run="solo"), tick_log()], ignore_index=True)
    log.to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options("done=done", done_means="terminated", next_obs="next-row")
    result = ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    assert (result.added_transitions, result.added_episodes) == (5, 2)
    assert any("1 episodes of a single row left no transition" in n for n in result.notes)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    assert np.unique(got["episode_id"]).tolist() == [0, 1]


def test_constant_flags(tmp_path: Path) -> None:
    log = tick_log().rename(columns={"done": "fell"})
    log.to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options("fell=terminated", "truncated=false", next_obs="next-row-final")
    ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    assert got["terminated"].tolist() == [False, False, True, False, True]
    assert not got["truncated"].any()
    source = TransitionStore.open(tmp_path / "ds").history()[-1].source
    assert source["constants"] == {"truncated": False}
    assert source["fields"]["truncated"] == {"constant": False}


def test_the_recorded_mapping_is_exact(tmp_path: Path) -> None:
    log = tick_log().rename(columns={"x": "s0", "v": "s1"})
    log.to_csv(tmp_path / "rig.csv", index=False)
    pairs, constants = parse_mapping(
        ["run=episode_id", "tick=step", "s*=obs", "u=action", "r=reward", "done=done"]
    )
    options = IngestOptions(
        mapping=pairs, constants=constants, done_means="auto", max_episode_steps=4,
        next_obs="next-row",
    )  # fmt: skip
    ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    source = TransitionStore.open(tmp_path / "ds").history()[-1].source
    assert source["mapping"] == [
        ["run", "episode_id"], ["tick", "step"], ["s*", "obs"], ["u", "action"],
        ["r", "reward"], ["done", "done"],
    ]  # fmt: skip
    assert source["done"] == {"means": "auto", "max_episode_steps": 4}
    done_rule = {
        "derived": "done", "columns": ["done"], "done_means": "auto", "max_episode_steps": 4,
    }  # fmt: skip
    assert source["fields"] == {
        "episode_id": {"columns": ["run"], "map": "run"},
        "step": {"columns": ["tick"], "map": "tick"},
        "obs": {"columns": ["s0", "s1"], "map": "s*"},
        "action": {"columns": ["u"], "map": "u"},
        "reward": {"columns": ["r"], "map": "r"},
        "next_obs": {"derived": "next-row"},
        "terminated": done_rule,
        "truncated": done_rule,
    }
    assert source["constants"] == {} and source["dropped_rows"] == 2


SPACES_TOML = """
[observation_space]
low = [-20.0, -inf]
high = [20.0, inf]

[action_space]
low = -1.0
high = 1.0
shape = [1]
"""


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_spaces_declared_in_a_file(tmp_path: Path, suffix: str) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    spaces_file = tmp_path / f"spaces{suffix}"
    if suffix == ".toml":
        spaces_file.write_text(SPACES_TOML)
    else:  # the datasets show --json form, with "inf" strings, a Discrete action
        spaces_file.write_text(
            '{"observation_space": {"type": "Box", "shape": [2], "dtype": "float64",'
            ' "low": [-20, "-inf"], "high": [20, "inf"]},'
            ' "action_space": {"type": "Box", "low": [-1], "high": [1]}}'
        )
    options = rig_options(
        "done=done", done_means="terminated", next_obs="next-row", spaces_file=str(spaces_file)
    )
    ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    store = TransitionStore.open(tmp_path / "ds")
    assert not store.spaces_inferred and store.env_id is None
    obs_space = store.observation_space
    assert obs_space.dtype == (np.float32 if suffix == ".toml" else np.float64)
    assert obs_space.low.tolist() == [-20.0, -np.inf] and obs_space.high.tolist() == [20.0, np.inf]
    assert store.action_space == spaces.Box(-1.0, 1.0, (1,), np.float32)
    source = store.history()[-1].source
    assert source["spaces"] == "file" and source["spaces_file"] == str(spaces_file)


def test_a_declared_discrete_action_space(tmp_path: Path) -> None:
    log = tick_log().assign(u=[0, 1, 2, 0, 1, 2, 0])
    log.to_csv(tmp_path / "rig.csv", index=False)
    (tmp_path / "spaces.toml").write_text(
        "[observation_space]\nlow = -50.0\nhigh = 50.0\nshape = [2]\n"
        '[action_space]\ntype = "Discrete"\nn = 4\n'
    )
    options = rig_options(
        "done=done", done_means="terminated", next_obs="next-row",
        spaces_file=str(tmp_path / "spaces.toml"),
    )  # fmt: skip
    ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    assert TransitionStore.open(tmp_path / "ds").action_space == spaces.Discrete(4)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[observation_space]\nlow = 0\n", "expected tables observation_space and action_space (missing action_space)"),
        ("[observation_space]\nlow = [0]\nhigh = [1]\n[action_space]\nn = 2\n", "action_space: unknown key(s) n"),
        ("[observation_space]\nlow = 0\nhigh = 1\n[action_space]\nlow = 0\nhigh = 1\nshape = [1]\n",
         "observation_space: low and high are single numbers; give the shape too"),
        ("[observation_space]\nlow = [1, 0]\nhigh = [0, 1]\n[action_space]\ntype = 'Discrete'\nn = 2\n",
         "low must not exceed high, got 1.0 > 0.0 at dimension 0"),
        ("[observation_space]\nlow = [0]\nhigh = [1]\n[action_space]\ntype = 'Discrete'\nn = 0\n",
         "a Discrete space needs an integer n >= 1"),
        ("[observation_space\n", "cannot be parsed"),
    ],
)  # fmt: skip
def test_bad_spaces_files_are_refused(tmp_path: Path, text: str, message: str) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    (tmp_path / "spaces.toml").write_text(text)
    options = rig_options(
        "done=done", done_means="terminated", next_obs="next-row",
        spaces_file=str(tmp_path / "spaces.toml"),
    )  # fmt: skip
    with pytest.raises(InputError, match=re.escape(message)):
        ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    assert not (tmp_path / "ds").exists()


def test_declared_spaces_are_checked_against_the_data(tmp_path: Path) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    (tmp_path / "spaces.toml").write_text(
        "[observation_space]\nlow = -5.0\nhigh = 5.0\nshape = [2]\n"
        "[action_space]\nlow = [-1.0]\nhigh = [1.0]\n"
    )
    options = rig_options(
        "done=done", done_means="terminated", next_obs="next-row",
        spaces_file=str(tmp_path / "spaces.toml"),
    )  # fmt: skip
    with pytest.raises(InputError, match="outside the space's bounds"):
        ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (["done=terminated", "done=truncated"],
         "column 'done' is mapped to both 'terminated' and 'truncated'; each column fills one "
         "field; map a single done column as --map COLUMN=done with --done-means"),
        (["reward=false"], "a constant is for a flag (terminated or truncated), not 'reward'"),
        (["d=done", "truncated=false"], "--map 'd=done' fills both terminated and truncated; do not also give 'truncated=false'"),
        (["d=done", "t=terminated"], "do not also give 't=terminated'"),
        (["truncated=false", "cut=truncated"], "field 'truncated' is mapped more than once"),
    ],
)  # fmt: skip
def test_mapping_refusals_for_flags(items: list[str], message: str) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        parse_mapping(items)


@pytest.mark.parametrize(
    ("extra", "fields", "message"),
    [
        (["done=done"], {"next_obs": "next-row"}, "column 'done' for 'done': say what a done is with --done-means terminated|truncated|auto"),
        ([], {"done_means": "auto", "next_obs": "next-row"}, "--done-means auto needs --max-episode-steps N"),
        (["done=done"], {"done_means": "terminated", "max_episode_steps": 4, "next_obs": "next-row"},
         "--max-episode-steps applies only with --done-means auto"),
        (["done=done"], {"done_means": "auto", "max_episode_steps": 0, "next_obs": "next-row"},
         "--max-episode-steps must be at least 1, got 0"),
        (["x=next_obs"], {"next_obs": "next-row"}, "--next-obs next-row derives next_obs from the next row; it cannot also be mapped"),
        (["done=done"], {"done_means": "sometimes"}, "--done-means 'sometimes': expected one of terminated, truncated, auto"),
        (["done=done"], {"done_means": "terminated", "next_obs": "previous-row"}, "--next-obs 'previous-row': expected one of"),
        ([], {"done_means": "terminated", "next_obs": "next-row"}, None),  # uses the 'done' column
        (["v=done"], {"done_means": "terminated", "next_obs": "next-row"}, "column 'v' is taken for both 'obs' and 'done'"),
    ],
)  # fmt: skip
def test_rig_option_refusals(tmp_path: Path, extra, fields, message) -> None:
    tick_log().to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options(*extra, **fields)
    if message is None:
        assert read_files(tmp_path / "rig.csv", options).block.terminated.sum() == 0
        return
    with pytest.raises(InputError, match=re.escape(message)):
        read_files(tmp_path / "rig.csv", options)


def test_next_row_refuses_a_file_that_has_next_obs(tmp_path: Path) -> None:
    pq.write_table(as_lists(make_log()), tmp_path / "log.parquet")
    with pytest.raises(InputError, match=re.escape("the file has next_obs column(s) ['next_obs']")):
        read_files(tmp_path / "log.parquet", IngestOptions(next_obs="next-row"))


def test_a_done_column_beside_flag_columns_is_refused(tmp_path: Path) -> None:
    log = make_log()
    log["done"] = log["terminated"]
    pq.write_table(as_lists(log), tmp_path / "log.parquet")
    with pytest.raises(
        InputError, match=re.escape("but the file also has ['terminated', 'truncated']")
    ):
        read_files(tmp_path / "log.parquet", IngestOptions(done_means="terminated"))


def test_a_final_state_row_may_leave_action_and_reward_empty(tmp_path: Path) -> None:
    log = tick_log()
    log.loc[[3, 6], ["u", "r"]] = np.nan  # no command after the end: empty cells in the CSV
    log.to_csv(tmp_path / "rig.csv", index=False)
    options = rig_options("done=done", done_means="terminated", next_obs="next-row-final")
    ingest(str(tmp_path / "rig.csv"), tmp_path / "ds", options)
    got = TransitionStore.open(tmp_path / "ds").read_numpy()
    np.testing.assert_array_equal(got["action"][:, 0], log["u"].to_numpy()[[0, 1, 2, 4, 5]])
    # Only a final-state row may: an empty command on a step is refused as before.
    with pytest.raises(InputError, match=re.escape("column 'u' has a missing value at row 3")):
        read_files(tmp_path / "rig.csv", replace(options, next_obs="next-row"))
