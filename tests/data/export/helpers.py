"""What the export tests share: the columns a round trip keeps, and a Parquet log writer."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

#: What a round trip must give back exactly (the store renumbers episodes the same way).
SAME = ("episode_id", "step", "obs", "action", "reward", "next_obs", "terminated", "truncated")
#: Minari has no step column: a round trip through it keeps every transition in order.
TRANSITION = ("obs", "action", "reward", "next_obs", "terminated", "truncated")


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray], names=SAME) -> None:
    assert a["reward"].shape == b["reward"].shape
    for name in names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def write_log(path: Path, columns: dict[str, Any]) -> Path:
    pq.write_table(
        pa.table({k: list(v) if np.ndim(v) == 2 else v for k, v in columns.items()}), path
    )
    return path
