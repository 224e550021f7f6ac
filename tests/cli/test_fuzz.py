"""The fuzz suite: bad command lines across every command, and the disk's faults.

Every case of :data:`tests.cli.fuzz_cases.CASES` runs the CLI in-process and must exit
2 with exactly one line on stderr (``error: ...``, naming the culprit), nothing on
stdout, no traceback, no change to the fixtures' data (hashed before and after) and
nothing left in the working folder but the files the case brought. The faults of a
read-only folder and a full disk are simulated by patching the writes (the suite may run
as root, where ``chmod`` stops nothing): Python's own (``open``, ``os.open``,
``os.mkdir``) raise ``OSError(EROFS)``, deltalake's raise its error with Rust's
``(os error 28)``, as a full disk makes them.
"""

from __future__ import annotations

import builtins
import errno
import hashlib
import io
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from tests.cli.fuzz_cases import CASES, Case

runner = CliRunner()


@pytest.fixture(scope="session")
def fixtures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The data the cases point at: ``{ds}`` a Pendulum dataset (300 random transitions),
    ``{art}`` an artifact of 10 cells compiled from it, ``{cp}`` a CartPole dataset,
    ``{pq}`` the Pendulum data exported to Parquet, and files that are not what a command
    expects (text, random bytes, an empty folder, a CSV without the columns)."""
    from rehearsal_data.data.export import export_parquet
    from rehearsal_data.data.sources.base import IngestOptions
    from rehearsal_data.data.sources.gym import collect
    from rehearsal_data.data.store import TransitionStore
    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    root = tmp_path_factory.mktemp("fuzz")
    collect("Pendulum-v1", root / "ds", IngestOptions(steps=300, seed=0))
    compile_sim(TransitionStore.open(root / "ds"), None, root / "art", CompileConfig(cells=10))
    collect("CartPole-v1", root / "cp", IngestOptions(steps=60, seed=0))
    export_parquet(str(root / "ds"), root / "ds.parquet")
    rng = np.random.default_rng(0)
    (root / "notes.txt").write_text("not data\n")
    (root / "garbage.parquet").write_bytes(rng.bytes(500))
    (root / "rand.toml").write_bytes(rng.bytes(300))
    (root / "bad.csv").write_text("a,b\n1,2\n")
    (root / "cover.png").write_bytes(b"\x89PNG\r\n")
    (root / "empty").mkdir()
    names = {"ds": "ds", "art": "art", "cp": "cp", "pq": "ds.parquet", "notes": "notes.txt",
             "garbage": "garbage.parquet", "rand": "rand.toml", "csv": "bad.csv",
             "png": "cover.png", "empty": "empty"}  # fmt: skip
    return {key: str(root / name) for key, name in names.items()} | {"root": str(root)}


@pytest.fixture
def no_training(monkeypatch: pytest.MonkeyPatch) -> None:
    """A case that got past every check would start a run: make that a loud failure."""

    def started(*_: Any, **__: Any) -> None:
        raise AssertionError("a refused command started to run")

    monkeypatch.setattr("rehearsal_data.train.trainer.Trainer._real_phase", started)
    monkeypatch.setattr("rehearsal_data.train.trainer.Trainer._evaluate", started)
    monkeypatch.setattr("rehearsal_data.train.sweep.run_grid", started)


def tree_digest(root: Path) -> str:
    """A digest of every file's path and bytes under ``root`` (and of its empty folders)."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        digest.update(str(path.relative_to(root)).encode())
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()


def invoke(*args: str) -> Any:
    return runner.invoke(app, list(args))


def assert_refused(result: Any, expect: str) -> str:
    """Exit 2, one ``error:`` line on stderr holding ``expect``, nothing on stdout."""
    assert result.exit_code == 2, (result.exit_code, result.stderr, result.exception)
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert expect in lines[0], lines[0]
    assert result.stdout == "", result.stdout
    return lines[0]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_in_one_line(
    case: Case, fixtures: dict[str, str], tmp_path: Path, no_training: None
) -> None:
    root = Path(fixtures["root"])
    before = tree_digest(root)
    for name, text in case.files.items():
        (tmp_path / name).write_text(text)
    brought = sorted(p.name for p in tmp_path.iterdir())
    result = invoke(*(a.format(**fixtures) for a in case.args))
    assert_refused(result, case.expect.format(**fixtures))
    assert tree_digest(root) == before, "a refused command changed the fixtures' data"
    assert sorted(p.name for p in tmp_path.iterdir()) == brought, "it left something behind"


def test_the_table_is_large() -> None:
    assert len(CASES) >= 150
    assert len({c.id for c in CASES}) == len(CASES)


# -- the disk's faults ------------------------------------------------------------------


@pytest.fixture
def read_only(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    """A folder whose every write raises ``OSError(EROFS)``, as a read-only mount does."""
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "old.txt").write_text("kept\n")
    inside = str(folder.resolve())

    def under(path: Any) -> bool:
        try:
            return os.path.abspath(os.fsdecode(path)).startswith(inside)
        except TypeError:  # a file descriptor
            return False

    def refuse(path: Any) -> None:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))

    real_open, real_os_open, real_mkdir = builtins.open, os.open, os.mkdir

    def fake_open(file: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        if under(file) and any(c in mode for c in "wax+"):
            refuse(file)
        return real_open(file, mode, *args, **kwargs)

    def fake_os_open(path: Any, flags: int, *args: Any, **kwargs: Any) -> int:
        if under(path) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            refuse(path)
        return real_os_open(path, flags, *args, **kwargs)

    def fake_mkdir(path: Any, *args: Any, **kwargs: Any) -> None:
        if under(path):
            refuse(path)
        real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(io, "open", fake_open)  # pathlib's Path.open
    monkeypatch.setattr(os, "open", fake_os_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
    yield folder


@pytest.mark.parametrize(
    "args, culprit",
    [
        ("ingest gym:Pendulum-v1 -d {ro}/d --steps 20", "{ro}/d"),
        ("ingest {pq} -d {ro}/d", "{ro}/d"),
        ("datasets export {ds} --out {ro}/x.parquet", "{ro}"),
        ("compile-sim {ds} --out {ro}/sim --cells 5", "{ro}"),
        ("inspect {art} --per-cell {ro}/cells.csv", "{ro}/cells.csv"),
        ("inspect {art} --plot {ro}/cover.png", "{ro}/cover.png"),
        ("train --env Pendulum-v1 --schedule real-only --out {ro}/run", "{ro}/run"),
        ("bench {grid} --out {ro}/sweep", "{ro}/sweep"),
    ],
    ids=[
        "ingest-gym",
        "ingest-file",
        "export",
        "compile-sim",
        "per-cell",
        "plot",
        "train",
        "bench",
    ],
)
def test_a_read_only_folder_is_one_line(
    args: str,
    culprit: str,
    fixtures: dict[str, str],
    read_only: Path,
    tmp_path: Path,
    no_training: None,
) -> None:
    from tests.cli.fuzz_cases import GRID

    (tmp_path / "g.toml").write_text(GRID)
    names = {**fixtures, "ro": str(read_only), "grid": str(tmp_path / "g.toml")}
    before = tree_digest(read_only)
    line = assert_refused(invoke(*args.format(**names).split()), "Read-only file system")
    assert culprit.format(**names) in line
    assert tree_digest(read_only) == before


@pytest.fixture
def full_disk(monkeypatch: pytest.MonkeyPatch) -> None:
    """deltalake's writes fail as on a full disk (the Rust error names no file)."""
    from deltalake.exceptions import DeltaError

    def full(*_: Any, **__: Any) -> None:
        raise DeltaError(
            "Failed to parse parquet: External: Generic LocalFileSystem error: Unable to "
            "copy data to file: No space left on device (os error 28)"
        )

    monkeypatch.setattr("rehearsal_data.data.store.write_deltalake", full)


def test_a_full_disk_at_the_first_ingest_leaves_no_empty_dataset(
    fixtures: dict[str, str], full_disk: None, tmp_path: Path
) -> None:
    line = assert_refused(invoke("ingest", fixtures["pq"], "-d", "new"), "No space left")
    assert "new" in line
    assert not (tmp_path / "new").exists()


def test_a_full_disk_during_a_gym_ingest_keeps_what_was_recorded(
    fixtures: dict[str, str], full_disk: None, tmp_path: Path
) -> None:
    from rehearsal_data.data.store import TransitionStore

    line = assert_refused(
        invoke("ingest", "gym:Pendulum-v1", "-d", "new", "--steps", "30"), "No space left"
    )
    assert line.startswith("error: new: No space left on device;") and "journal" in line
    # The 30 real transitions are in the journal, for the next ingest to commit.
    assert TransitionStore.exists(tmp_path / "new")


def test_a_full_disk_on_an_existing_dataset_changes_nothing(
    fixtures: dict[str, str], full_disk: None, tmp_path: Path
) -> None:
    import shutil

    shutil.copytree(fixtures["ds"], tmp_path / "ds")
    before = tree_digest(tmp_path / "ds")
    assert_refused(invoke("ingest", fixtures["pq"], "-d", "ds"), "No space left on device")
    assert tree_digest(tmp_path / "ds") == before


def test_a_refused_train_leaves_no_run_folder_and_can_be_rerun(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def first_phase(*_: Any, **__: Any) -> None:
        raise SystemExit(0)  # the run got past its set-up: stop before any real step

    monkeypatch.setattr("rehearsal_data.train.trainer.Trainer._real_phase", first_phase)
    flags = ["train", "--env", "Pendulum-v1", "--schedule", "real-only", "--out", "run",
             "--eval-episodes", "0"]  # fmt: skip
    for bad in (["--hp", "n_steps=-5"], ["--hp", "no_such_hyperparameter=1"]):
        assert_refused(invoke(*flags, *bad), "--hp")
        assert not (tmp_path / "run").exists()
    (tmp_path / "run").mkdir()  # an empty folder given as --out is emptied again
    assert_refused(invoke(*flags, "--hp", "n_steps=-5"), "n_steps")
    assert list((tmp_path / "run").iterdir()) == []
    # The same --out with good flags is not blocked by anything the refusals left.
    result = invoke(*flags, "--hp", "n_steps=64")
    assert result.exit_code == 0, result.stderr
    assert (tmp_path / "run" / "config.json").is_file()


def test_a_refused_train_keeps_a_dataset_it_did_not_make(
    fixtures: dict[str, str], tmp_path: Path
) -> None:
    import shutil

    shutil.copytree(fixtures["ds"], tmp_path / "ds")
    before = tree_digest(tmp_path / "ds")
    flags = ["train", "--env", "Pendulum-v1", "--schedule", "real-only", "--out", "run"]
    assert_refused(invoke(*flags, "--dataset", "ds", "--hp", "n_steps=-5"), "n_steps")
    assert tree_digest(tmp_path / "ds") == before and not (tmp_path / "run").exists()
    assert_refused(invoke(*flags, "--dataset", "new", "--hp", "n_steps=-5"), "n_steps")
    assert not (tmp_path / "new").exists()


def test_inspect_per_cell_does_not_overwrite(fixtures: dict[str, str], tmp_path: Path) -> None:
    (tmp_path / "cells.csv").write_text("mine\n")
    assert_refused(invoke("inspect", fixtures["art"], "--per-cell", "cells.csv"), "cells.csv")
    assert (tmp_path / "cells.csv").read_text() == "mine\n"


def test_a_bug_is_one_line_with_a_pointer_and_exit_1(
    fixtures: dict[str, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*_: Any, **__: Any) -> None:
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr("rehearsal_data.data.summary.summarize", broken)
    monkeypatch.setattr("cli.datasets.summarize", broken)
    result = invoke("datasets", "show", fixtures["ds"])
    assert result.exit_code == 1
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert "ZeroDivisionError: division by zero" in lines[0] and "bug" in lines[0]
    assert "REHEARSAL_DEBUG=1" in lines[0]
    monkeypatch.setenv("REHEARSAL_DEBUG", "1")
    result = invoke("datasets", "show", fixtures["ds"])
    assert result.exit_code == 1
    assert "Traceback" in result.stderr and result.stderr.splitlines()[-1] == lines[0]
