"""Small hand-made transition data for the data-wing tests."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

OBS_SPACE = spaces.Box(-10.0, 10.0, (2,), np.float64)
ACT_SPACE = spaces.Box(-1.0, 1.0, (1,), np.float32)


def episodes(n_episodes: int, length: int, seed: int = 0, first_id: int = 0) -> dict[str, Any]:
    """Columns of ``n_episodes`` episodes of ``length`` steps on a 2-D point mass."""
    rng = np.random.default_rng(seed)
    n = n_episodes * length
    obs = rng.uniform(-1, 1, (n, 2))
    action = rng.uniform(-1, 1, (n, 1))
    terminated = np.zeros(n, bool)
    terminated[length - 1 :: length] = True
    return {
        "episode_id": np.repeat(np.arange(first_id, first_id + n_episodes), length),
        "step": np.tile(np.arange(length), n_episodes),
        "obs": obs,
        "action": action,
        "reward": -np.square(obs).sum(1),
        "next_obs": obs + 0.1 * action,
        "terminated": terminated,
        "truncated": np.zeros(n, bool),
    }


#: The ways a dataset gets damaged that every reader must refuse, naming the file.
DAMAGES = (
    "part_cut_in_half",
    "part_deleted",
    "part_byte_flipped",
    "log_garbage",
    "newest_log_deleted",
)


def damage(dataset: Any, how: str) -> str:
    """Damage a dataset (of two or more versions) as a disk or a careless hand might.

    Returns the name of the file hit (relative to the dataset), which messages must name.
    """
    from pathlib import Path

    dataset = Path(dataset)
    part = sorted(dataset.glob("part-*.parquet"), key=lambda p: p.stat().st_mtime)[0]
    logs = sorted((dataset / "_delta_log").glob("*.json"))
    if how == "part_cut_in_half":
        data = part.read_bytes()
        part.write_bytes(data[: len(data) // 2])
        return part.name
    if how == "part_deleted":
        part.unlink()
        return part.name
    if how == "part_byte_flipped":
        data = bytearray(part.read_bytes())
        data[len(data) // 3] ^= 0x01
        part.write_bytes(bytes(data))
        return part.name
    if how == "log_garbage":
        logs[1].write_text('{"commitInfo": garbage\n')
        return f"_delta_log/{logs[1].name}"
    if how == "newest_log_deleted":
        logs[-1].unlink()
        return f"_delta_log/{logs[-1].name}"
    raise ValueError(f"unknown damage {how!r}")


def snapshot(folder: Any) -> dict[str, bytes]:
    """Every file under ``folder`` (relative name -> bytes): to assert nothing changed."""
    from pathlib import Path

    root = Path(folder)
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "append.lock"
    }
