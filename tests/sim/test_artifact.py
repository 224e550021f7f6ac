"""The artifact on disk: manifest, checksums, format versions, no pickle."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.errors import InputError
from rehearsal_data.sim.artifact import (
    FORMAT,
    FORMAT_VERSION,
    SimArtifact,
    artifact_id_for,
    manifest_digest,
    sha256_file,
)
from rehearsal_data.sim.compiler import CompileConfig, compile_arrays


@pytest.fixture
def artifact_dir(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    n = 400
    obs = rng.standard_normal((n, 2))
    cols = {
        "obs": obs,
        "action": rng.uniform(-1, 1, (n, 1)),
        "reward": obs[:, 0],
        "next_obs": obs * 0.5,
        "terminated": np.zeros(n, bool),
    }
    compile_arrays(
        cols,
        tmp_path / "sim",
        CompileConfig(cells=8),
        observation_space=spaces.Box(-np.inf, np.inf, (2,)),
        action_space=spaces.Box(-1.0, 1.0, (1,)),
        env_id="MountainCarContinuous-v0",
        dataset={"path": "data/x", "version": 3},
    )
    return tmp_path / "sim"


def _edit_manifest(path: Path, **changes: object) -> None:
    manifest = json.loads((path / "manifest.json").read_text())
    manifest.update(changes)
    (path / "manifest.json").write_text(json.dumps(manifest))


def test_manifest_records_provenance_and_every_file(artifact_dir: Path) -> None:
    manifest = json.loads((artifact_dir / "manifest.json").read_text())
    assert manifest["format"] == FORMAT and manifest["format_version"] == FORMAT_VERSION
    assert manifest["dataset"] == {"path": "data/x", "version": 3}
    assert manifest["config"] == CompileConfig(cells=8).to_dict()
    assert manifest["env_id"] == "MountainCarContinuous-v0" and manifest["max_episode_steps"] == 999
    assert manifest["spaces"]["action"] == {
        "type": "Box",
        "shape": [1],
        "dtype": "float32",
        "low": [-1.0],
        "high": [1.0],
    }
    assert manifest["parent"] is None and manifest["package_version"]
    assert manifest["artifact_id"] == artifact_id_for(
        manifest["dataset_fingerprint"], manifest["config"], None
    )
    on_disk = {
        p.relative_to(artifact_dir).as_posix() for p in artifact_dir.rglob("*") if p.is_file()
    }
    assert on_disk - {"manifest.json"} == set(manifest["files"])
    for name, digest in manifest["files"].items():
        assert sha256_file(artifact_dir / name) == digest
    # No pickle anywhere: every .npy loads with allow_pickle=False (np.load raises otherwise).
    for npy in artifact_dir.rglob("*.npy"):
        np.load(npy, allow_pickle=False)


def test_load_gives_the_documented_arrays(artifact_dir: Path) -> None:
    art = SimArtifact.load(artifact_dir)
    n, k = art.n_transitions, art.n_cells
    assert (n, k) == (400, 8)
    assert art.obs.shape == (n, 2) and art.obs.dtype == np.float32
    assert art.action.shape == (n, 1) and art.reward.dtype == np.float64
    assert art.cell.dtype == np.int64 and np.all(np.diff(art.cell) >= 0)
    assert art.cell_offsets.shape == (k + 1,) and art.cell_offsets[-1] == n
    for c in range(k):
        assert np.all(art.cell[art.cell_offsets[c] : art.cell_offsets[c + 1]] == c)
    np.testing.assert_array_equal(art.assign_cells(art.obs), art.cell)
    np.testing.assert_array_equal(art.assign_cells(art.next_obs), art.next_cell)
    assert set(art.coverage) >= {
        "transitions",
        "distinct_actions",
        "terminals",
        "dead_ends",
        "mean_reward",
        "radius",
    }
    np.testing.assert_array_equal(art.coverage["transitions"], np.diff(art.cell_offsets))
    assert isinstance(art.observation_space, spaces.Box) and art.observation_space.shape == (2,)


@pytest.mark.parametrize(
    "name",
    [
        "transitions/reward.npy",
        "transitions/obs.npy",
        "cell_offsets.npy",
        "index.faiss",
        "discretizer.npz",
        "scaling.json",
    ],
)
@pytest.mark.parametrize("mmap", [True, False])
def test_a_corrupt_file_is_refused_by_name(artifact_dir: Path, name: str, mmap: bool) -> None:
    file = artifact_dir / name
    data = bytearray(file.read_bytes())
    data[-1] ^= 0xFF
    file.write_bytes(bytes(data))
    with pytest.raises(
        InputError, match=f"{name} is corrupt \\(sha256 differs from manifest.json\\)"
    ):
        SimArtifact.load(artifact_dir, mmap=mmap)


def test_arrays_are_read_only_maps_of_the_artifact_files(artifact_dir: Path) -> None:
    mapped, eager = SimArtifact.load(artifact_dir), SimArtifact.load(artifact_dir, mmap=False)
    for name in ("obs", "action", "reward", "next_obs", "cell", "next_cell", "cell_offsets"):
        arr = getattr(mapped, name)
        # A view of the file's pages (shared by every process mapping it), not a copy.
        assert isinstance(arr, np.memmap) and not arr.flags.writeable, name
        file = "cell_offsets.npy" if name == "cell_offsets" else f"transitions/{name}.npy"
        assert Path(str(arr.filename)).samefile(artifact_dir / file)
        np.testing.assert_array_equal(arr, getattr(eager, name))
        assert (
            not isinstance(getattr(eager, name), np.memmap) and getattr(eager, name).flags.writeable
        )
    with pytest.raises(ValueError, match="read-only"):
        mapped.reward[0] = 1.0
    # The action index maps its inverted lists too, and answers as the one read whole.
    cells = np.arange(mapped.n_cells)
    query = np.zeros((mapped.n_cells, 1), dtype=np.float32)
    for got, want in zip(
        mapped.search(cells, query, 3), eager.search(cells, query, 3), strict=True
    ):
        np.testing.assert_array_equal(got, want)


def test_a_missing_file_is_refused_by_name(artifact_dir: Path) -> None:
    (artifact_dir / "coverage.npz").unlink()
    with pytest.raises(
        InputError, match=re.escape("file coverage.npz listed in manifest.json is missing")
    ):
        SimArtifact.load(artifact_dir)


def test_a_newer_format_is_refused_naming_both_versions(artifact_dir: Path) -> None:
    _edit_manifest(artifact_dir, format_version=FORMAT_VERSION + 1)
    with pytest.raises(
        InputError,
        match=f"format_version {FORMAT_VERSION + 1} is newer than this rehearsal reads \\(format_version {FORMAT_VERSION}\\)",
    ):
        SimArtifact.load(artifact_dir)


def test_a_foreign_format_is_refused(artifact_dir: Path) -> None:
    _edit_manifest(artifact_dir, format="minari.dataset")
    with pytest.raises(
        InputError, match=re.escape("format is 'minari.dataset', expected 'rehearsal.sim'")
    ):
        SimArtifact.load(artifact_dir)


def test_not_an_artifact(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=re.escape("not a simulator artifact (no manifest.json)")):
        SimArtifact.load(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(InputError, match=re.escape("manifest.json: not readable JSON")):
        SimArtifact.load(tmp_path)


def test_every_single_bit_flip_of_the_manifest_is_refused(artifact_dir: Path) -> None:
    """A flip anywhere in manifest.json (~2,000 positions, each byte once, the bit varying)
    is refused, or leaves the parsed manifest exactly as it was (``1e-05`` -> ``1E-05``)."""
    path = artifact_dir / "manifest.json"
    original = path.read_bytes()
    content = json.loads(original)
    loaded = unchanged = 0
    # The byte is flipped and restored in place (truncating a file is slow on some disks).
    with path.open("r+b") as fh:
        for position, byte in enumerate(original):
            os.pwrite(fh.fileno(), bytes([byte ^ (1 << (position % 8))]), position)
            try:
                artifact = SimArtifact.load(artifact_dir)
            except InputError:
                continue
            finally:
                os.pwrite(fh.fileno(), bytes([byte]), position)
            loaded += 1
            unchanged += artifact.manifest == content
    assert path.read_bytes() == original
    assert loaded == unchanged
    assert SimArtifact.load(artifact_dir).manifest_verified


@pytest.mark.parametrize(
    "field, value",
    [
        ("max_episode_steps", 300),
        ("env_id", "MountainCarContinuous-v1"),
        ("cells", 9),
        ("config", {**CompileConfig(cells=8).to_dict(), "seed": 1}),
    ],
)
def test_an_edited_manifest_is_refused(artifact_dir: Path, field: str, value: object) -> None:
    _edit_manifest(artifact_dir, **{field: value})
    with pytest.raises(
        InputError,
        match=re.escape(
            "manifest.json: corrupt (manifest_sha256 differs from the manifest's content)"
        ),
    ):
        SimArtifact.load(artifact_dir)


def test_an_id_that_its_inputs_do_not_give_is_refused(artifact_dir: Path) -> None:
    """Even with a digest made to match, the id must be the one its inputs give."""
    manifest = json.loads((artifact_dir / "manifest.json").read_text())
    manifest["artifact_id"] = "0" * 64
    manifest["manifest_sha256"] = manifest_digest(manifest)
    (artifact_dir / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="artifact_id is not the one its dataset, config and"):
        SimArtifact.load(artifact_dir)


def test_an_artifact_of_format_1_loads_with_its_manifest_unverified(artifact_dir: Path) -> None:
    manifest = json.loads((artifact_dir / "manifest.json").read_text())
    del manifest["manifest_sha256"]
    _edit_manifest(artifact_dir, format_version=1)
    (artifact_dir / "manifest.json").write_text(json.dumps({**manifest, "format_version": 1}))
    artifact = SimArtifact.load(artifact_dir)
    assert not artifact.manifest_verified and artifact.summary()["manifest_verified"] is False
    # Its files are still checked.
    (artifact_dir / "scaling.json").write_text("{}")
    with pytest.raises(InputError, match=re.escape("scaling.json is corrupt")):
        SimArtifact.load(artifact_dir)
    # A format 2 manifest without its digest is refused (a flip of the field's name).
    (artifact_dir / "manifest.json").write_text(json.dumps({**manifest, "format_version": 2}))
    with pytest.raises(InputError, match=re.escape("missing field(s) manifest_sha256")):
        SimArtifact.load(artifact_dir)


@pytest.mark.parametrize(
    "options",
    [{}, {"next_obs": "delta", "k": 3, "start": "any"}, {"lookup": "joint", "start": "recent"}],
)
def test_a_mapped_artifact_steps_exactly_as_one_read_whole(
    artifact_dir: Path, options: dict[str, object]
) -> None:
    import gymnasium as gym

    import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)

    def trajectory(mmap: bool) -> list[np.ndarray]:
        env = gym.make_vec(
            "rehearsal/Sim-v0",
            num_envs=8,
            vectorization_mode="vector_entry_point",
            artifact=SimArtifact.load(artifact_dir, mmap=mmap),
            **options,
        )
        obs, _ = env.reset(seed=3)
        actions = np.random.default_rng(0).uniform(-1, 1, (40, 8, 1))
        out = [obs]
        for a in actions:
            obs, reward, terminated, truncated, _ = env.step(a)
            out += [obs, reward, terminated, truncated]
        return out

    for got, want in zip(trajectory(True), trajectory(False), strict=True):
        np.testing.assert_array_equal(got, want)
