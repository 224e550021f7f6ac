"""Finding a run folder and its last checkpoint (the run folder's layout, data/policy.py)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rehearsal_data.data.policy import find_run_folder, is_run_folder, last_checkpoint
from rehearsal_data.errors import InputError


def _run(tmp_path: Path, pointer: object = None) -> Path:
    run = tmp_path / "run"
    (run / "checkpoints" / "phase-0002").mkdir(parents=True)
    (run / "checkpoints" / "phase-0002" / "model.zip").write_bytes(b"zip")
    if pointer is not None:
        (run / "state.json").write_text(json.dumps(pointer))
    return run


def test_a_run_is_found_from_itself_a_checkpoint_or_a_model_in_one(tmp_path: Path) -> None:
    run = _run(tmp_path)
    checkpoint = run / "checkpoints" / "phase-0002"
    assert is_run_folder(run) and not is_run_folder(checkpoint)
    for path in (run, checkpoint, checkpoint / "model.zip", str(run)):
        assert find_run_folder(path) == run
    loose = tmp_path / "models" / "a" / "model.zip"
    loose.parent.mkdir(parents=True)
    loose.write_bytes(b"zip")
    assert find_run_folder(loose) is None
    assert find_run_folder(tmp_path / "nowhere") is None


def test_the_last_checkpoint_is_the_one_the_pointer_names(tmp_path: Path) -> None:
    run = _run(tmp_path, {"checkpoint": "phase-0002", "phases_done": 2})
    assert last_checkpoint(run) == (run / "checkpoints" / "phase-0002", {"phases_done": 2})
    assert last_checkpoint(_run(tmp_path / "fresh")) is None  # no pointer yet


@pytest.mark.parametrize(
    ("pointer", "message"),
    [
        ({"phases_done": 2}, "state.json' names no checkpoint (no 'checkpoint' key)"),
        ({"checkpoint": "phase-0009"}, "points at 'phase-0009', which has no model.zip"),
        (["phase-0002"], "cannot read"),
    ],
)
def test_a_bad_pointer_is_refused_naming_it(tmp_path: Path, pointer: object, message: str) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        last_checkpoint(_run(tmp_path, pointer))
