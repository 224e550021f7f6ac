"""Compile-time benchmark: time and peak memory of ``compile_sim`` on Hopper-sized data.

Each size runs in its own child process, so ``ru_maxrss`` (peak resident memory) is that
compile's alone. The data is synthetic but shaped like Hopper-v5's: 11-D observations
that drift smoothly along 1000-step episodes (per-dimension scales from 0.1 to 10, like
Hopper's angles and velocities), 3-D actions uniform in [-1, 1], ``next_obs`` equal to
the next step's ``obs``. It is generated batch by batch inside a stand-in for the
:class:`~rehearsal_data.data.store.TransitionStore` (same ``scan`` contract, same pyarrow
types), so nothing but the compiler holds the data — what the streaming design promises.

Side by side in each child: a scan-only pass over the same batches (the floor any
compile pays to read its input) — the ratio says what the compile costs on top.
In the parent: FAISS ``search_preassigned`` queries/s against a numpy per-query
baseline, and (``--kmeans-baseline``) FAISS k-means against scikit-learn's
``MiniBatchKMeans`` on the same 1M×11 sample.

Each size and config is compiled in memory and streamed (``--modes``, both by default),
in separate children, side by side: the streamed compile spills the rows to disk and
sorts them by cell in two passes (``compile_sim(..., streamed=True)``); the two give the
same artifact, and the table's last column is the in-memory peak RSS over the streamed.

Each row also reports what ``--cells auto`` chose: the cells, the median transitions a
cell, the share of transitions in cells with at least 2 distinct actions (the auto
rule's criterion, from the artifact's coverage, i.e. on the full data), and every
candidate the rule tried (its cells, its share, and "capped" when ``--max-cells`` or the
fit sample's size cut it below transitions // per-cell cells).

Usage::

    python benchmarks/compile_sim.py                      # 100k and 1M, default configs
    python benchmarks/compile_sim.py --sizes 100000 1000000 10000000 --kmeans-baseline
    python benchmarks/compile_sim.py --sizes 1000000 --profile --skip-search   # cProfile, stderr
    python benchmarks/compile_sim.py --json figures.json   # the compile rows as JSON too
    python benchmarks/compile_sim.py --sizes 10000000 --configs kmeans-2048 grid-auto --skip-search
    python benchmarks/compile_sim.py --sizes 100000000 --configs kmeans-2048 --modes streamed \
        --skip-search --workdir DIR   # on a disk with ~2x the artifact free (30 GB at 100M)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from gymnasium import spaces

from _child import last_json, peak_rss_mb, run_python

OBS_DIM, ACT_DIM, EPISODE = 11, 3, 1000
BATCH = 65 * EPISODE  # whole episodes per batch, so next_obs is the next row's obs
#: (name, discretizer, cells) compiled at every size.
CONFIGS = [
    ("kmeans-2048", "kmeans", "2048"),
    ("kmeans-auto", "kmeans", "auto"),
    ("grid-auto", "grid", "auto"),
]


class GeneratedStore:
    """A read-only stand-in for ``TransitionStore`` whose rows are generated per batch."""

    def __init__(self, n: int, seed: int = 0) -> None:
        self.n = n
        self.seed = seed
        self.path = Path(f"generated-hopper-{n}")
        self.observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)
        self.env_id = "Hopper-v5"

    def resolve(self, version: int | None) -> int:
        return 1

    def count(self, version: int | None = None) -> tuple[int, int]:
        return self.n, -(-self.n // EPISODE)

    def fingerprint(self, version: int | None = None) -> str:
        return f"generated-hopper:{self.n}:{self.seed}"

    def vector_widths(self) -> dict[str, int]:
        return {"obs": OBS_DIM, "next_obs": OBS_DIM, "action": ACT_DIM}

    def scan(
        self, version: int | None = None, columns: Any = None, batch_size: int = BATCH
    ) -> Iterator[pa.RecordBatch]:
        scales = np.geomspace(0.1, 10.0, OBS_DIM)
        for b, start in enumerate(range(0, self.n, BATCH)):
            m = min(BATCH, self.n - start)
            rng = np.random.default_rng([self.seed, b])
            steps = m + m // EPISODE + 1
            drift = rng.standard_normal((steps, OBS_DIM)) * 0.05
            path = np.cumsum(drift, axis=0) % 4.0 - 2.0  # stays in a bounded region
            path = path * scales
            idx = np.arange(m)
            obs, next_obs = path[idx], path[idx + 1]
            action = rng.uniform(-1, 1, (m, ACT_DIM))
            step = (start + idx) % EPISODE
            ep = (start + idx) // EPISODE
            cols = {
                "episode_id": pa.array(ep, pa.int64()),
                "step": pa.array(step, pa.int64()),
                "obs": _vectors(obs),
                "action": _vectors(action),
                "reward": pa.array(1.0 + 0.1 * obs[:, 5] - 1e-3 * np.square(action).sum(1)),
                "next_obs": _vectors(next_obs),
                "terminated": pa.array(step == EPISODE - 1),
                "truncated": pa.array(np.zeros(m, bool)),
            }
            names = list(columns) if columns else list(cols)
            yield pa.RecordBatch.from_arrays([cols[c] for c in names], names=names)


def _vectors(x: np.ndarray) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), x.shape[1])


def child(
    n: int,
    discretizer: str,
    cells: str,
    warm: bool,
    profile: bool = False,
    streamed: bool = False,
    workdir: str | None = None,
) -> dict[str, Any]:
    """One compile in this process; returns its figures (``profile``: cProfile to stderr)."""
    import cProfile
    import pstats
    import warnings

    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    store = GeneratedStore(n)
    base_rss = peak_rss_mb()
    t = time.perf_counter()
    rows = sum(batch.num_rows for batch in store.scan())
    scan_s = time.perf_counter() - t
    cfg = CompileConfig(discretizer=discretizer, cells=int(cells) if cells.isdigit() else cells)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        profiler = cProfile.Profile() if profile else None
        t, cpu = time.perf_counter(), time.process_time()
        if profiler is not None:
            profiler.enable()
        art = compile_sim(store, None, Path(tmp) / "sim", cfg, streamed=streamed)
        if profiler is not None:
            profiler.disable()
        compile_s = time.perf_counter() - t
        # CPU seconds of every thread: less sensitive than wall time to other load.
        compile_cpu_s = time.process_time() - cpu
        if profiler is not None:
            stats = pstats.Stats(profiler, stream=sys.stderr)
            stats.sort_stats("cumulative").print_stats(30)
            stats.sort_stats("tottime").print_stats(15)
        cov = art.coverage
        counts = np.asarray(cov["transitions"])
        usable = np.asarray(cov["distinct_actions"]) >= 2
        search = getattr(art.discretizer, "search_", None)
        out = {
            "n": rows,
            "mode": "streamed" if streamed else "in-memory",
            "artifact_id": art.artifact_id,
            # The sha256 of every file of the artifact, in one digest: equal for both modes.
            "files_digest": hashlib.sha256(
                json.dumps(art.manifest["files"], sort_keys=True).encode()
            ).hexdigest(),
            "discretizer": discretizer,
            "cells_option": cells,
            "cells": art.n_cells,
            "empty_cells": int((counts == 0).sum()),
            "median_per_cell": float(np.median(counts)),
            # The auto rule's criterion, from the coverage (all the rows).
            "share_in_cells_2plus_actions": round(float(counts[usable].sum() / counts.sum()), 3),
            "auto_search": [
                {
                    "cells": s["cells"],
                    "share": s["share"] and round(s["share"], 3),
                    "capped": bool(s.get("capped", False)),
                }
                for s in search
            ]
            if search
            else None,
            "scan_s": round(scan_s, 2),
            "compile_s": round(compile_s, 2),
            "compile_cpu_s": round(compile_cpu_s, 2),
            "ratio_to_scan": round(compile_s / scan_s, 1),
            "base_rss_mb": round(base_rss),
            "peak_rss_mb": round(peak_rss_mb()),
            "artifact_mb": round(
                sum(f.stat().st_size for f in (Path(tmp) / "sim").rglob("*") if f.is_file()) / 2**20
            ),
        }
        if warm:
            parent = art
            t = time.perf_counter()
            compile_sim(
                GeneratedStore(n, seed=1),
                None,
                Path(tmp) / "warm",
                cfg,
                parent=parent,
                streamed=streamed,
            )
            out["warm_start_s"] = round(time.perf_counter() - t, 2)
    return out


def search_benchmark(
    n: int = 1_000_000, per_cell: int = 10, seconds: float = 2.0
) -> list[dict[str, Any]]:
    """FAISS search_preassigned queries/s against a numpy per-query loop, same queries."""
    from rehearsal_data.sim.action_index import ActionIndex

    rng = np.random.default_rng(0)
    n_cells = n // per_cell
    cells = np.sort(rng.integers(0, n_cells, n))
    offsets = np.concatenate([[0], np.cumsum(np.bincount(cells, minlength=n_cells))])
    actions = rng.standard_normal((n, ACT_DIM)).astype(np.float32)
    index = ActionIndex.build(actions, offsets)
    results = []
    for batch in (1, 64, 1024):
        q_cells = rng.integers(0, n_cells, batch)
        queries = rng.standard_normal((batch, ACT_DIM)).astype(np.float32)
        faiss_qps = _rate(
            lambda q_cells=q_cells, queries=queries: index.search(q_cells, queries), batch, seconds
        )

        def numpy_loop(q_cells: np.ndarray = q_cells, queries: np.ndarray = queries) -> None:
            for c, q in zip(q_cells, queries, strict=True):
                rows = actions[offsets[c] : offsets[c + 1]]
                int(np.argmin(np.square(rows - q).sum(1))) if len(rows) else -1

        numpy_qps = _rate(numpy_loop, batch, seconds)
        results.append(
            {
                "batch": batch,
                "faiss_qps": round(faiss_qps),
                "numpy_loop_qps": round(numpy_qps),
                "ratio": round(faiss_qps / numpy_qps, 1),
            }
        )
    return results


def _rate(fn: Any, per_call: int, seconds: float) -> float:
    fn()
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        calls += 1
    return calls * per_call / (time.perf_counter() - t0)


def kmeans_benchmark(n: int = 1_000_000, k: int = 2048) -> dict[str, Any]:
    """FAISS k-means (as the kmeans discretizer runs it) against MiniBatchKMeans, same data."""
    from sklearn.cluster import MiniBatchKMeans

    from rehearsal_data.sim.discretizers import KMeansDiscretizer

    x = np.concatenate([_obs(b) for b in GeneratedStore(n).scan(columns=["obs"])])
    x = ((x - x.mean(0)) / x.std(0)).astype(np.float32)
    t = time.perf_counter()
    KMeansDiscretizer(n_cells=k, random_state=0).fit(x).transform(x)
    faiss_s = time.perf_counter() - t
    t = time.perf_counter()
    MiniBatchKMeans(n_clusters=k, random_state=0, n_init=1, batch_size=4096).fit(x).predict(x)
    sk_s = time.perf_counter() - t
    return {
        "n": n,
        "cells": k,
        "faiss_s": round(faiss_s, 1),
        "minibatch_kmeans_s": round(sk_s, 1),
        "ratio": round(sk_s / faiss_s, 1),
    }


def _obs(batch: pa.RecordBatch) -> np.ndarray:
    return batch.column("obs").flatten().to_numpy().reshape(batch.num_rows, OBS_DIM)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument(
        "--configs", nargs="+", default=[c[0] for c in CONFIGS], help="names from CONFIGS"
    )
    parser.add_argument(
        "--kmeans-baseline", action="store_true", help="also time MiniBatchKMeans (slow)"
    )
    parser.add_argument("--json", help="also write the compile figures to this JSON file")
    parser.add_argument(
        "--skip-search", action="store_true", help="skip the FAISS search and k-means benchmarks"
    )
    parser.add_argument(
        "--profile", action="store_true", help="cProfile each compile (slower; stats on stderr)"
    )
    parser.add_argument(
        "--modes",
        nargs="+",
        choices=["in-memory", "streamed"],
        default=["in-memory", "streamed"],
        help="compile in memory, streamed from disk, or both (side by side)",
    )
    parser.add_argument(
        "--workdir", help="where the artifacts (and the streamed compile's spill) go; default /tmp"
    )
    parser.add_argument(
        "--child",
        nargs=6,
        metavar=("N", "DISCRETIZER", "CELLS", "WARM", "PROFILE", "STREAMED"),
        help=argparse.SUPPRESS,
    )
    args = parser.parse_args()
    if args.child:
        n, disc, cells, warm, profile, streamed = args.child
        figures = child(
            int(n), disc, cells, warm == "1", profile == "1", streamed == "1", args.workdir
        )
        print(json.dumps(figures))
        return
    configs = [c for c in CONFIGS if c[0] in args.configs]
    print(
        "| transitions | config | mode | cells | empty | median rows/cell | rows in cells with ≥2 actions "
        "| scan s | compile s | compile CPU s | compile / scan | peak RSS MB | artifact MB | warm start s "
        "| load avg | in-memory / streamed peak |"
    )
    print("| --- " * 16 + "|")
    results = []
    in_memory_peak: dict[tuple[int, str], float] = {}
    for n, (name, disc, cells), mode in (
        (n, c, m) for n in args.sizes for c in configs for m in args.modes
    ):
        warm = "1" if n <= 1_000_000 else "0"
        streamed = "1" if mode == "streamed" else "0"
        extra = ["--workdir", args.workdir] if args.workdir else []
        proc = run_python(
            [__file__, "--child", str(n), disc, cells, warm, "1" if args.profile else "0"]
            + [streamed, *extra],
            check=False,
        )
        load = os.getloadavg()[0]
        if args.profile:
            print(f"--- profile {n:,} {name} ---\n{proc.stderr}", file=sys.stderr, flush=True)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            print(f"| {n:,} | {name} | {mode} | failed: {last} |||||||||||||")
            continue
        r = last_json(proc.stdout)
        r.update(config=name, load_avg=round(load, 1))
        results.append(r)
        if mode == "in-memory":
            in_memory_peak[(n, name)] = r["peak_rss_mb"]
            ratio = "—"
        else:
            peak = in_memory_peak.get((n, name))
            ratio = f"{peak / r['peak_rss_mb']:.2f}×" if peak else "—"
        print(
            f"| {n:,} | {name} | {mode} | {r['cells']:,} | {r['empty_cells']:,} | "
            f"{r['median_per_cell']:g} | "
            f"{r['share_in_cells_2plus_actions']:.1%} | {r['scan_s']} | {r['compile_s']} | "
            f"{r['compile_cpu_s']} | "
            f"{r['ratio_to_scan']}× | {r['peak_rss_mb']:,} (base {r['base_rss_mb']}) | "
            f"{r['artifact_mb']:,} | {r.get('warm_start_s', '—')} | {r['load_avg']} | {ratio} |",
            flush=True,
        )
    for r in results:
        if r["auto_search"]:
            tried = ", ".join(
                f"{s['cells']:,} cells{' (capped)' if s['capped'] else ''}"
                + (f" → {s['share']:.1%}" if s["share"] is not None else "")
                for s in r["auto_search"]
            )
            print(f"auto search, {r['n']:,} {r['config']} ({r['mode']}): {tried}")
    digests: dict[tuple[int, str], set[tuple[str, str]]] = {}
    for r in results:
        digests.setdefault((r["n"], r["config"]), set()).add((r["artifact_id"], r["files_digest"]))
    for (n, name), found in digests.items():
        same = "the same artifact (id and every file)" if len(found) == 1 else "DIFFERENT artifacts"
        print(f"{n:,} {name}: {len(args.modes)} mode(s) gave {same}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    if args.skip_search:
        return
    print("\n| batch | FAISS search_preassigned q/s | numpy per-query loop q/s | ratio |")
    print("| --- | --- | --- | --- |")
    for r in search_benchmark():
        print(
            f"| {r['batch']} | {r['faiss_qps']:,} | {r['numpy_loop_qps']:,} | {r['ratio']}× |",
            flush=True,
        )
    if args.kmeans_baseline:
        r = kmeans_benchmark()
        print(
            f"\nk-means on {r['n']:,}×{OBS_DIM}, {r['cells']} cells (fit + assign): FAISS {r['faiss_s']} s, "
            f"MiniBatchKMeans {r['minibatch_kmeans_s']} s ({r['ratio']}×)"
        )


if __name__ == "__main__":
    main()
