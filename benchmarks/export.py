"""Benchmark ``rehearsal datasets export``: time and peak memory against the bare writes.

The dataset is synthetic but shaped like Hopper-v5's (observations 11, float64 Box;
actions 3, float32 Box in [-1, 1]; env id ``Hopper-v5``): 1000-step episodes whose
observations drift smoothly and follow on (``next_obs[t] == obs[t+1]``, so no Minari
episode is split), appended with ``TransitionStore.create`` + ``append`` 100 episodes a
version; the latest version (all of it) is exported. For each size:

- **Parquet.** :func:`~rehearsal_data.data.export.export_parquet` against the bare
  minimum: the same ``store.scan(version, columns)`` batches written with
  ``pyarrow.parquet.ParquetWriter`` to a file (the same columns; no metadata, no temp
  name, no fsync, no link).
- **Minari.** :func:`~rehearsal_data.data.export.export_minari` against Minari's own
  ``minari.create_dataset_from_buffers`` given episode buffers already built from the
  same data (the bare Minari write; the same spaces, the same made ``Hopper-v5`` env
  for its spec, no JPEG encoding). The export makes its env itself (``gym.make``,
  ~0.02 s once MuJoCo is loaded), the baseline is handed one made beforehand.

Times: in this process, each pair alternating (the order swapped every repeat), after
one untimed warm-up of each; medians of wall and CPU time, and the per-repeat ratio
export/baseline. Memory: each call once more in a fresh child process (so no allocator
holds memory freed by an earlier run), which resets the kernel's peak-RSS mark
(``/proc/self/clear_refs``) just before the call and reports the peak (``VmHWM``) minus
the resident size before it: what the call itself added, Python, numpy, Arrow and HDF5
alike (tracemalloc would miss Arrow's and HDF5's allocations). The baseline Minari
child builds its buffers before the mark is reset, so its figure is the write alone,
with the whole dataset already in memory. Two references for reading the figures: the
store's scan with each batch dropped at once (``scan``), and the bare Parquet write
reading the version's files one by one with ``ParquetFile.iter_batches`` instead of the
scan (``parquet-files``).

Everything is written under one temporary folder (``MINARI_DATASETS_PATH`` points into
it), removed at the end; nothing reaches the network.

Run::

    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/export.py      # ~2.5 minutes on 2 busy cores
    .venv/bin/python benchmarks/export.py --sizes 20000 200000 --repeats 3 --skip-memory  # quick look
    # memory only, where the data outgrows the scan's read-ahead (~4 minutes, 2 GB of disk)
    .venv/bin/python benchmarks/export.py --skip-timing --sizes 3000000 10000000 \
        --memory-calls parquet parquet-base parquet-files minari scan

Prints Markdown tables of time and of memory on stdout (progress on stderr) and, with
``--json FILE``, writes the raw figures.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from gymnasium import spaces

from rehearsal_data.data.schema import REQUIRED_COLUMNS
from rehearsal_data.data.store import TransitionStore

from _child import reset_peak_rss, rss_mb, run_child

ENV_ID = "Hopper-v5"
OBS_DIM, ACT_DIM, EPISODE_LEN = 11, 3, 1000
EPISODES_PER_APPEND = 100
#: The columns export_parquet writes for a dataset without infos (as the synthetic one is).
PARQUET_COLUMNS = [*REQUIRED_COLUMNS, "source"]
MINARI_ARGS: dict[str, Any] = {  # what export_minari passes, but the description
    "algorithm_name": "rehearsal datasets export",
    "jpeg_encoding": False,
}


# -- the dataset ------------------------------------------------------------------------


def build(path: Path, transitions: int, seed: int = 0) -> TransitionStore:
    """A Hopper-shaped dataset of ``transitions`` (a multiple of 1000) in 1000-step episodes."""
    if transitions % EPISODE_LEN:
        raise ValueError(f"expected a multiple of {EPISODE_LEN} transitions, got {transitions}")
    obs_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)
    act_space = spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)
    store = TransitionStore.create(path, obs_space, act_space, env_id=ENV_ID)
    rng = np.random.default_rng(seed)
    scale = np.geomspace(0.1, 10, OBS_DIM)  # per-dimension scales, as Hopper's differ
    left = transitions // EPISODE_LEN
    while left:
        eps = min(left, EPISODES_PER_APPEND)
        n = eps * EPISODE_LEN
        walk = np.cumsum(rng.normal(scale=0.02, size=(eps, EPISODE_LEN + 1, OBS_DIM)), axis=1)
        walk *= scale
        step = np.tile(np.arange(EPISODE_LEN), eps)
        store.append(
            {
                "episode_id": np.repeat(np.arange(eps), EPISODE_LEN),
                "step": step,
                "obs": walk[:, :-1].reshape(n, OBS_DIM),
                "next_obs": walk[:, 1:].reshape(n, OBS_DIM),
                # float32 values, as a Hopper policy's: the Minari cast rounds nothing
                "action": rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32).astype(np.float64),
                "reward": rng.normal(1.0, 0.5, n),
                "terminated": np.zeros(n, bool),
                "truncated": step == EPISODE_LEN - 1,
            },
            {"kind": "bench"},
        )
        left -= eps
    return store


def episode_buffers(store: TransitionStore, version: int) -> list[Any]:
    """Minari episode buffers of every episode (T+1 observations), the data as the export sends it."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    rows = store.read_numpy(version, REQUIRED_COLUMNS)
    starts = np.flatnonzero(np.r_[True, rows["episode_id"][1:] != rows["episode_id"][:-1]])
    ends = np.r_[starts[1:], rows["episode_id"].size]
    return [
        EpisodeBuffer(
            observations=np.concatenate([rows["obs"][a:b], rows["next_obs"][b - 1 : b]]),
            actions=rows["action"][a:b].astype(np.float32),
            rewards=rows["reward"][a:b],
            terminations=rows["terminated"][a:b],
            truncations=rows["truncated"][a:b],
        )
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True)
    ]


# -- the four calls ---------------------------------------------------------------------


def write_batches(batches: Iterable[pa.RecordBatch], out: Path) -> None:
    """Record batches written straight to a Parquet file (the schema of the first)."""
    writer: pq.ParquetWriter | None = None
    try:
        for batch in batches:
            if writer is None:
                writer = pq.ParquetWriter(out, batch.schema)
            writer.write_batch(batch)
    finally:
        if writer is not None:
            writer.close()


def bare_parquet(store: TransitionStore, version: int, out: Path) -> None:
    """The baseline: the store's scan written straight to a Parquet file."""
    write_batches(store.scan(version, columns=PARQUET_COLUMNS), out)


def bare_minari(store: TransitionStore, buffers: list[Any], env: Any, dataset_id: str) -> None:
    """The baseline: Minari's own write of ready-made episode buffers."""
    import minari

    with warnings.catch_warnings():  # the export silences the same nags about missing metadata
        warnings.filterwarnings("ignore", message=r".* is set to None", category=UserWarning)
        minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            env=env,
            observation_space=store.observation_space,
            action_space=store.action_space,
            description="bench",
            **MINARI_ARGS,
        )


def make_env() -> Any:
    import gymnasium as gym

    return gym.make(ENV_ID)


def du_mb(path: Path) -> float:
    if path.is_file():
        return path.stat().st_size / 2**20
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**20


def minari_root() -> Path:
    return Path(os.environ["MINARI_DATASETS_PATH"])


class Runner:
    """The four calls on one dataset, each writing somewhere new and removing it after."""

    def __init__(self, dataset: Path, scratch: Path, with_buffers: bool = True) -> None:
        self.store = TransitionStore.open(dataset)
        self.version = self.store.version
        self.ref = f"{dataset}@{self.version}"
        self.scratch = scratch
        self.count = 0
        self.sizes_mb: dict[str, float] = {}
        self.buffers = episode_buffers(self.store, self.version) if with_buffers else None
        self.env = make_env() if with_buffers else None

    def _name(self) -> str:
        self.count += 1
        return f"run{self.count}"

    def call(self, what: str) -> Callable[[], object]:
        """A no-argument call doing ``what`` once (the output is removed by :meth:`clean`)."""
        from rehearsal_data.data.export import export_minari, export_parquet

        name = self._name()
        if what in ("parquet", "parquet-base"):
            out = self.scratch / f"{name}.parquet"
            self._last = out
            if what == "parquet":
                return lambda: export_parquet(self.ref, out)
            return lambda: bare_parquet(self.store, self.version, out)
        dataset_id = f"bench/{name}-v0"
        self._last = minari_root() / "bench" / f"{name}-v0"
        if what == "minari":
            return lambda: export_minari(self.ref, dataset_id)
        return lambda: bare_minari(self.store, self.buffers, self.env, dataset_id)

    def clean(self, what: str) -> None:
        out = self._last
        if not out.exists():
            raise RuntimeError(f"{what} wrote nothing at {out}")
        self.sizes_mb[what] = du_mb(out)
        if out.is_dir():
            shutil.rmtree(out)
        else:
            out.unlink()


# -- timing -----------------------------------------------------------------------------


def timed(runner: Runner, what: str) -> tuple[float, float]:
    call = runner.call(what)
    wall, cpu = time.perf_counter(), time.process_time()
    call()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    runner.clean(what)
    return wall, cpu


def time_pair(runner: Runner, export: str, base: str, repeats: int) -> dict[str, Any]:
    """Alternating repeats of an export and its baseline (order swapped each repeat)."""
    timed(runner, export)  # warm-up: imports, page cache, Minari's namespace
    timed(runner, base)
    runs: dict[str, list[tuple[float, float]]] = {export: [], base: []}
    for i in range(repeats):
        for what in (export, base) if i % 2 == 0 else (base, export):
            runs[what].append(timed(runner, what))
    med = statistics.median
    out: dict[str, Any] = {"repeats": repeats}
    for k, clock in enumerate(("wall", "cpu")):
        e = [t[k] for t in runs[export]]
        b = [t[k] for t in runs[base]]
        ratios = [x / y for x, y in zip(e, b, strict=True)]
        out[clock] = {
            "export_s": e,
            "baseline_s": b,
            "export_median_s": med(e),
            "baseline_median_s": med(b),
            "ratios": ratios,
            "median_ratio": med(ratios),
        }
    out["export_mb"] = runner.sizes_mb[export]
    out["baseline_mb"] = runner.sizes_mb[base]
    return out


# -- memory (one child process per call) ------------------------------------------------


#: What a memory child can run: the four calls, and references for the reading.
MEMORY_CALLS = (
    "parquet",
    "parquet-base",
    "parquet-files",
    "parquet-dataset",
    "minari",
    "minari-base",
    "scan",
)


def dataset_scan(store: TransitionStore, version: int) -> Iterable[pa.RecordBatch]:
    """The store's scan as it was before 2026-12-14: a ``pyarrow.dataset`` scanner over the
    version's files (read-ahead of one file and two batches), vectors cast as the store does.

    Kept here as the baseline the present scan (``ParquetFile.iter_batches``, one file at a
    time) is measured against, in time (``--scan-timing``) and memory (``parquet-dataset``).
    """
    import pyarrow.dataset as pads

    from rehearsal_data.data.schema import VECTOR_COLUMNS, arrow_schema

    widths = store.vector_widths()
    files = store._files(version)
    scanner = pads.dataset(files, format="parquet", schema=arrow_schema(with_info=True))
    for batch in scanner.to_batches(
        columns=PARQUET_COLUMNS, batch_size=65_536, fragment_readahead=1, batch_readahead=2
    ):
        arrays = [
            col.cast(pa.list_(pa.float64(), widths[name])) if name in VECTOR_COLUMNS else col
            for name, col in zip(batch.schema.names, batch.columns, strict=True)
        ]
        yield pa.RecordBatch.from_arrays(arrays, names=batch.schema.names)


def time_scans(store: TransitionStore, version: int, repeats: int) -> dict[str, Any]:
    """The store's scan against the previous one (:func:`dataset_scan`), fully consumed
    into numpy as ``read_numpy`` does, alternating, after a warm-up of each."""
    from rehearsal_data.data.schema import columns_from_arrow

    widths = store.vector_widths()
    calls = {
        "scan": lambda: store.scan(version, columns=PARQUET_COLUMNS),
        "scan-dataset": lambda: dataset_scan(store, version),
    }

    def once(what: str) -> float:
        t = time.perf_counter()
        parts = [columns_from_arrow(b, widths) for b in calls[what]()]
        assert sum(len(p["reward"]) for p in parts) == store.count(version)[0]
        return time.perf_counter() - t

    once("scan"), once("scan-dataset")
    runs: dict[str, list[float]] = {"scan": [], "scan-dataset": []}
    for i in range(repeats):
        for what in ("scan", "scan-dataset") if i % 2 == 0 else ("scan-dataset", "scan"):
            runs[what].append(once(what))
    ratios = [a / b for a, b in zip(runs["scan"], runs["scan-dataset"], strict=True)]
    med = statistics.median
    return {
        "scan_s": runs["scan"],
        "dataset_scan_s": runs["scan-dataset"],
        "ratios": ratios,
        "median_ratio": med(ratios),
        "scan_median_s": med(runs["scan"]),
        "dataset_median_s": med(runs["scan-dataset"]),
    }


def scan_only(store: TransitionStore, version: int) -> None:
    """Reference: the store's scan, each batch dropped at once (the fastest consumer)."""
    for _ in store.scan(version, columns=PARQUET_COLUMNS):
        pass


def files_parquet(store: TransitionStore, version: int, out: Path) -> None:
    """Reference: the version's files read one by one (``ParquetFile.iter_batches``), written.

    What a scan that streams file by file would hold, against ``pyarrow.dataset``'s
    scanner in :meth:`TransitionStore.scan`. The vector columns stay as stored (not cast).
    """
    batches = (
        batch
        for file in store._files(version)  # the store's own order of its files
        for batch in pq.ParquetFile(file).iter_batches(batch_size=65_536, columns=PARQUET_COLUMNS)
    )
    write_batches(batches, out)


def child(what: str, dataset: Path, scratch: Path) -> None:
    """Run one call and print the peak RSS it added, in MB, as JSON."""
    runner = Runner(dataset, scratch, with_buffers=what == "minari-base")
    if what == "scan":
        call: Callable[[], object] = functools.partial(scan_only, runner.store, runner.version)
    elif what == "parquet-files":
        out = scratch / "files.parquet"
        call = functools.partial(files_parquet, runner.store, runner.version, out)
    elif what == "parquet-dataset":
        out = scratch / "files.parquet"
        call = functools.partial(write_batches, dataset_scan(runner.store, runner.version), out)
    else:
        call = runner.call(what)
    # One-off imports outside the measurement: pyarrow.dataset (the scan's), and for the
    # export to Minari, minari and MuJoCo (the export makes its env; the baseline's is made).
    next(runner.store.scan(columns=["reward"], batch_size=16))
    if what == "minari":
        import minari  # noqa: F401

        make_env().close()

    reset_peak_rss()
    before = rss_mb()["VmRSS"]
    call()
    peak = rss_mb()["VmHWM"]
    if what in ("parquet-files", "parquet-dataset"):
        out.unlink()
    elif what != "scan":
        runner.clean(what)
    print(json.dumps({"before_mb": before, "peak_mb": peak, "added_mb": peak - before}))


def measure_memory(what: str, dataset: Path, scratch: Path) -> dict[str, float]:
    return run_child([__file__, "--child", what, str(dataset), str(scratch)])


# -- the report -------------------------------------------------------------------------


def row_bytes(store: TransitionStore) -> float:
    """Bytes a transition takes in memory as the store's Arrow columns (what a whole read holds)."""
    batch = next(store.scan(columns=PARQUET_COLUMNS, batch_size=10_000))
    return batch.nbytes / batch.num_rows


def timing_table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| transitions (in memory) | format | export s, median | baseline s, median | "
        "export / baseline wall, median (per repeat) | CPU, median | output MB |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        for fmt, key in (("Parquet", "parquet"), ("Minari", "minari")):
            t = r[key]
            w, c = t["wall"], t["cpu"]
            cells = [
                f"{r['transitions']:,} ({r['in_memory_mb']:.0f} MB)",
                fmt,
                f"{w['export_median_s']:.2f}",
                f"{w['baseline_median_s']:.2f}",
                f"**{w['median_ratio']:.2f}×** ({', '.join(f'{x:.2f}' for x in w['ratios'])})",
                f"{c['median_ratio']:.2f}×",
                f"{t['export_mb']:.0f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


MEMORY_HEADS = {
    "parquet": "export Parquet",
    "parquet-base": "bare Parquet write",
    "parquet-files": "bare Parquet write, files read one by one",
    "parquet-dataset": "bare Parquet write over the previous scan (pyarrow.dataset)",
    "minari": "export Minari",
    "minari-base": "bare Minari write (buffers built before)",
    "scan": "scan alone",
}


def memory_table(results: list[dict[str, Any]], calls: list[str]) -> str:
    lines = [
        "| transitions (in memory) | " + " | ".join(MEMORY_HEADS[c] for c in calls) + " |",
        "| --- |" + " --- |" * len(calls),
    ]
    for r in results:
        m = r["memory"]
        cells = [f"{r['transitions']:,} ({r['in_memory_mb']:.0f} MB)"]
        cells += [f"{m[c]['added_mb']:.0f}" for c in calls]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--sizes", type=int, nargs="+", default=[20_000, 200_000, 1_000_000], help="transitions"
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats of each call")
    parser.add_argument("--skip-timing", action="store_true")
    parser.add_argument("--skip-memory", action="store_true")
    parser.add_argument(
        "--memory-calls",
        nargs="+",
        choices=MEMORY_CALLS,
        default=list(MEMORY_CALLS),
        help="what to measure the peak RSS of, one child process each",
    )
    parser.add_argument(
        "--scan-timing",
        action="store_true",
        help="also time the store's scan against the previous one (pyarrow.dataset)",
    )
    parser.add_argument("--json", type=Path, help="also write the raw figures here")
    parser.add_argument(
        "--child", nargs=3, metavar=("WHAT", "DATASET", "SCRATCH"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if any(n % EPISODE_LEN or n <= 0 for n in args.sizes):
        parser.error(f"--sizes: expected positive multiples of {EPISODE_LEN}, got {args.sizes}")
    if args.child:
        what, dataset, scratch = args.child
        child(what, Path(dataset), Path(scratch))
        return

    report: dict[str, Any] = {"load_average_before": os.getloadavg(), "sizes": []}
    with tempfile.TemporaryDirectory(prefix="rehearsal-bench-export-") as tmp:
        root = Path(tmp)
        os.environ["MINARI_DATASETS_PATH"] = str(root / "minari")  # children inherit it
        scratch = root / "out"
        scratch.mkdir()
        for n in args.sizes:
            t0 = time.perf_counter()
            dataset = root / f"ds-{n}"
            store = build(dataset, n)
            result: dict[str, Any] = {
                "transitions": n,
                "build_s": time.perf_counter() - t0,
                "dataset_mb": du_mb(dataset),
                "in_memory_mb": row_bytes(store) * n / 2**20,
            }
            print(f"{n:,}: built in {result['build_s']:.1f} s", file=sys.stderr)
            if not args.skip_timing:
                print(f"{n:,}: timing", file=sys.stderr)
                runner = Runner(dataset, scratch)
                result["parquet"] = time_pair(runner, "parquet", "parquet-base", args.repeats)
                result["minari"] = time_pair(runner, "minari", "minari-base", args.repeats)
                del runner  # its buffers: the whole dataset in memory
            if args.scan_timing:
                print(f"{n:,}: scan timing", file=sys.stderr)
                result["scan"] = time_scans(store, store.version, args.repeats)
            if not args.skip_memory:
                print(f"{n:,}: memory", file=sys.stderr)
                result["memory"] = {
                    what: measure_memory(what, dataset, scratch) for what in args.memory_calls
                }
            shutil.rmtree(dataset)
            report["sizes"].append(result)
    report["load_average_after"] = os.getloadavg()
    if not args.skip_timing:
        print("Time:\n\n" + timing_table(report["sizes"]) + "\n")
    if args.scan_timing:
        print(
            "Scan, read into numpy (s, median; ratio present / previous per repeat):\n\n"
            "| transitions | present scan | previous scan (pyarrow.dataset) | ratio |\n"
            "| --- | --- | --- | --- |"
        )
        for r in report["sizes"]:
            t = r["scan"]
            print(
                f"| {r['transitions']:,} | {t['scan_median_s']:.2f} | {t['dataset_median_s']:.2f} "
                f"| **{t['median_ratio']:.2f}×** ({', '.join(f'{x:.2f}' for x in t['ratios'])}) |"
            )
        print()
    if not args.skip_memory:
        print(
            "Peak RSS added by the call, MB:\n\n"
            + memory_table(report["sizes"], args.memory_calls)
            + "\n"
        )
    print(
        "load average (1, 5, 15 min) before "
        + ", ".join(f"{x:.1f}" for x in report["load_average_before"])
        + "; after "
        + ", ".join(f"{x:.1f}" for x in report["load_average_after"])
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
