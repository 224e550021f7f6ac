"""Memory and open time of N processes stepping one artifact: memory-mapped against read whole.

Each process opens the same artifact, makes the batched simulator on it
(``gym.make_vec("rehearsal/Sim-v0", vectorization_mode="vector_entry_point")``, the
paper's lookup), and steps it with seeded random actions; then all N, still alive
together, report their memory from ``/proc/self/status`` and ``/proc/self/smaps_rollup``:

- ``VmRSS``: resident pages, private *and* shared (a page mapped by four processes
  counts in each); ``RssAnon``: the private part (heap, private copies); ``RssFile``:
  pages of mapped files (shared through the page cache);
- ``Pss``: each page divided by the number of processes mapping it, so the N processes'
  ``Pss`` add up to the memory they take together; the cost of one more process is
  ``(ΣPss(N) - ΣPss(1)) / (N - 1)``;
- ``VmHWM``: the peak resident memory.

"open s" is ``SimArtifact.load`` (the sha256 of every file, then reading or mapping the
arrays); "read s" the same open without the checksums.

Three ways to open, side by side in one command:

- ``before``: what rehearsal did before artifacts were mapped: every array read into
  private memory (``SimArtifact.load(mmap=False)``) and the simulator's whole float64
  tables built at once (obs, action, next_obs, their scaled copies);
- ``eager``: arrays read whole, the simulator reading only the rows it steps;
- ``mmap``: the default: arrays and the FAISS index mapped, rows read as stepped.

The artifact is compiled once (k-means, 2048 cells) from the synthetic Hopper-shaped
store of ``compile_sim.py`` into ``--workdir`` and reused by later runs, or given with
``--artifact``. The page cache is left as it is: the checksums read every file at open
in all three modes, so each mode starts with the files cached.

Usage::

    python benchmarks/artifact_mmap.py --size 1000000 --procs 1 2
    python benchmarks/artifact_mmap.py --size 10000000 --procs 1 2 --workdir DIR --json out.json
    python benchmarks/artifact_mmap.py --artifact ARTIFACT --procs 1 2 4 --modes mmap
    python benchmarks/artifact_mmap.py --artifact ARTIFACT --procs 1 2 --lookup joint
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

MODES = ("before", "eager", "mmap")
STATUS_FIELDS = ("VmRSS", "RssAnon", "RssFile", "VmHWM")
SMAPS_FIELDS = ("Pss", "Pss_Anon", "Pss_File")


def memory_mb() -> dict[str, float]:
    """This process's memory figures in MB (see the module doc)."""
    out: dict[str, float] = {}
    for file, fields in (
        ("/proc/self/status", STATUS_FIELDS),
        ("/proc/self/smaps_rollup", SMAPS_FIELDS),
    ):
        with open(file) as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key in fields:
                    out[key] = int(value.split()[0]) / 1024
    return out


def mem_available_mb() -> float:
    """``MemAvailable`` of the machine, in MB."""
    with open("/proc/meminfo") as fh:
        for line in fh:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no MemAvailable in /proc/meminfo")


def child(mode: str, artifact: str, steps: int, envs: int, seed: int, lookup: str) -> None:
    """Open, make the env, step; report "ready", then the memory when told (stdin)."""
    import gc

    import gymnasium as gym
    import numpy as np

    import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)
    from rehearsal_data.sim.artifact import SimArtifact, read_manifest
    from rehearsal_data.sim.tables import TABLE_NAMES, tables_of

    mmap = mode == "mmap"
    # The open alone, without the checksums (then dropped, so it leaves no memory behind).
    t = time.perf_counter()
    unchecked = SimArtifact(Path(artifact), read_manifest(Path(artifact)), mmap=mmap)
    read_s = time.perf_counter() - t
    del unchecked
    gc.collect()
    t = time.perf_counter()
    art = SimArtifact.load(artifact, mmap=mmap)
    open_s = time.perf_counter() - t
    t = time.perf_counter()
    if mode == "before":  # the whole float64 tables, as the simulator built them before
        tables = tables_of(art)
        for name in TABLE_NAMES:
            getattr(tables, name)
    env = gym.make_vec(
        "rehearsal/Sim-v0",
        num_envs=envs,
        vectorization_mode="vector_entry_point",
        artifact=art,
        lookup=lookup,
    )
    env.reset(seed=seed)
    env_s = time.perf_counter() - t
    rng = np.random.default_rng(seed)
    shape = (envs, *env.single_action_space.shape)
    t = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, shape))
    step_s = time.perf_counter() - t
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()
    figures = {"open_s": open_s, "read_s": read_s, "env_s": env_s, "step_s": step_s, **memory_mb()}
    print(json.dumps(figures), flush=True)
    sys.stdin.readline()


def run_group(
    mode: str, procs: int, artifact: Path, steps: int, envs: int, lookup: str
) -> dict[str, Any]:
    """``procs`` children of one mode, alive together when they measure."""
    before = mem_available_mb()
    children = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--child",
                mode,
                str(artifact),
                str(steps),
                str(envs),
                str(i),
                lookup,
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for i in range(procs)
    ]
    try:
        for c in children:
            assert c.stdout is not None
            if not c.stdout.readline():
                raise RuntimeError(f"a {mode} child died before stepping")
        during = mem_available_mb()
        figures = []
        for c in children:
            assert c.stdin is not None and c.stdout is not None
            c.stdin.write("\n")
            c.stdin.flush()
            figures.append(json.loads(c.stdout.readline()))
        for c in children:
            assert c.stdin is not None
            c.stdin.write("\n")
            c.stdin.flush()
    finally:
        for c in children:
            c.wait(timeout=120)
    mean = {k: sum(f[k] for f in figures) / procs for k in figures[0]}
    return {
        "mode": mode,
        "procs": procs,
        **{k: round(v, 3 if k.endswith("_s") else 1) for k, v in mean.items()},
        "sum_pss_mb": round(sum(f["Pss"] for f in figures), 1),
        "mem_available_drop_mb": round(before - during, 1),
    }


def build_artifact(n: int, workdir: Path) -> Path:
    """The k-means-2048 artifact of ``compile_sim.py``'s generated store of ``n`` rows."""
    import warnings

    from compile_sim import GeneratedStore

    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    out = workdir / f"generated-hopper-{n}-kmeans-2048"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        compile_sim(GeneratedStore(n), None, out, CompileConfig(cells=2048))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=1_000_000, help="transitions to compile")
    parser.add_argument("--artifact", help="use this artifact instead of compiling one")
    parser.add_argument("--workdir", default=".", help="where the compiled artifact is kept")
    parser.add_argument("--procs", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--steps", type=int, default=1000, help="vector steps per process")
    parser.add_argument("--envs", type=int, default=64, help="sub-envs per process")
    parser.add_argument(
        "--lookup",
        choices=["action", "joint"],
        default="action",
        help="the env's lookup: the paper's (default) or the joint one (the trainer's preset), "
        "which builds its own index of the whole scaled tables in each process",
    )
    parser.add_argument("--json", help="also write the rows to this JSON file")
    parser.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        mode, artifact, steps, envs, seed, lookup = args.child
        child(mode, artifact, int(steps), int(envs), int(seed), lookup)
        return
    if args.artifact:
        artifact = Path(args.artifact)
    else:
        t = time.perf_counter()
        artifact = build_artifact(args.size, Path(args.workdir))
        print(f"artifact {artifact.name} ready in {time.perf_counter() - t:.0f} s", flush=True)
    size_mb = sum(f.stat().st_size for f in artifact.rglob("*") if f.is_file()) / 2**20
    print(
        f"artifact: {size_mb:,.0f} MB on disk; {args.steps} steps × {args.envs} sub-envs a "
        f"process, lookup={args.lookup}"
    )
    print(
        "\n| mode | processes | open s | read s | env s | step s | VmRSS MB | RssAnon MB "
        "| RssFile MB | Pss MB | ΣPss MB | VmHWM MB | MemAvailable drop MB |"
    )
    print("| --- " * 13 + "|")
    rows = []
    for mode in args.modes:
        for procs in args.procs:
            r = run_group(mode, procs, artifact, args.steps, args.envs, args.lookup)
            rows.append(r)
            print(
                f"| {mode} | {procs} | {r['open_s']} | {r['read_s']} | {r['env_s']} | {r['step_s']} | "
                f"{r['VmRSS']:,} | {r['RssAnon']:,} | {r['RssFile']:,} | {r['Pss']:,} | "
                f"{r['sum_pss_mb']:,} | {r['VmHWM']:,} | {r['mem_available_drop_mb']:,} |",
                flush=True,
            )
    by = {(r["mode"], r["procs"]): r for r in rows}
    print(
        "\n| mode | one more process, MB (ΣPss) | private per process, MB (RssAnon) | open s "
        "| read s |"
    )
    print("| --- | --- | --- | --- | --- |")
    extra: dict[str, float] = {}
    lo, hi = min(args.procs), max(args.procs)
    for mode in args.modes:
        one, many = by[(mode, lo)], by[(mode, hi)]
        extra[mode] = (
            (many["sum_pss_mb"] - one["sum_pss_mb"]) / (hi - lo) if hi > lo else one["sum_pss_mb"]
        )
        print(
            f"| {mode} | {extra[mode]:,.0f} | {many['RssAnon']:,.0f} | {one['open_s']} "
            f"| {one['read_s']} |"
        )
    if "before" in extra and "mmap" in extra:
        b, m = by[("before", lo)], by[("mmap", lo)]
        print(
            f"\nbefore / mmap: one more process {extra['before'] / extra['mmap']:.1f}× the memory, "
            f"open {b['open_s'] / m['open_s']:.1f}× the time "
            f"(without the checksums {b['read_s'] / m['read_s']:.0f}×)"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
