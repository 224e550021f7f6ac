"""The journal's file format (data/journal_format.py), without a store."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from rehearsal_data.data.journal_format import (
    END_OF_STREAM,
    PackedLayout,
    batch_message,
    header_template,
    journal_schema,
    read_journal,
)
from tests.data.helpers import ACT_SPACE, OBS_SPACE


@pytest.fixture
def layout() -> PackedLayout:
    return PackedLayout(OBS_SPACE, ACT_SPACE)


def _rows(layout: PackedLayout, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.5, 0.5, size=(n, layout.width))


def test_the_header_template_writes_what_pyarrow_writes(layout: PackedLayout) -> None:
    schema = journal_schema(layout, {"kind": "test"}, "j1", keep_info=False)
    template = header_template(layout.width, lambda rows: batch_message(schema, rows))
    assert template is not None
    for n in (1, 2, 7, 300):
        rows = _rows(layout, n, seed=n)
        assert template(n) + rows.tobytes() == batch_message(schema, rows)


def test_a_stream_reads_back_with_its_source_and_id_and_a_torn_tail_is_dropped(
    layout: PackedLayout, tmp_path: Path
) -> None:
    schema = journal_schema(layout, {"kind": "gym", "env_id": "X-v0"}, "abc", keep_info=True)
    assert json.loads(schema.metadata[b"rehearsal.layout"]) == {
        "obs": layout.obs_width,
        "action": layout.action_width,
    }
    first, second = _rows(layout, 3), _rows(layout, 4, seed=1)
    messages = [batch_message(schema, first, ["{}", None, "{}"]), batch_message(schema, second)]
    whole = tmp_path / "whole.arrows"
    whole.write_bytes(schema.serialize().to_pybytes() + b"".join(messages) + END_OF_STREAM)
    batches, read_schema, source, journal_id = read_journal(whole)
    assert [b.num_rows for b in batches] == [3, 4]
    assert (source, journal_id) == ({"kind": "gym", "env_id": "X-v0"}, "abc")
    assert read_schema.names == ["rows", "info"]
    assert batches[0].column("info").to_pylist() == ["{}", None, "{}"]
    got = pa.Table.from_batches(batches[:1]).column("rows").combine_chunks().flatten()
    np.testing.assert_array_equal(got.to_numpy().reshape(3, layout.width), first)
    torn = tmp_path / "torn.arrows"
    torn.write_bytes(schema.serialize().to_pybytes() + messages[0] + messages[1][:-40])
    assert [b.num_rows for b in read_journal(torn)[0]] == [3]


def test_an_unreadable_file_is_an_empty_journal(tmp_path: Path) -> None:
    path = tmp_path / "0123.arrows"
    path.write_bytes(b"not arrow")
    assert read_journal(path) == ([], None, {}, "0123")
