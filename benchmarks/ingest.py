"""Benchmark ``rehearsal ingest``: recording overhead on Hopper-v5, and Parquet import throughput.

(a) Recording overhead. The library call behind ``rehearsal ingest gym:Hopper-v5 --steps N
    --seed S`` (:func:`rehearsal_data.data.sources.ingest`) against the bare Gymnasium loop
    with the same seeded random actions, interleaved in one process, several repeats. Both
    include ``gym.make``; the ingest also creates the dataset, journals every episode
    durably and commits once. Imports are warmed up first (a one-off cost of any process,
    reported apart). Target: ingest at most 20% slower than the bare loop.

(b) Parquet import. A synthetic file of ``--rows`` Hopper-sized transitions (obs 11, action
    3, list columns) is written, then ``ingest file.parquet`` runs in a fresh subprocess
    that reports its wall time and peak RSS; beside it, the same for a bare
    ``pyarrow.parquet.read_table`` of the file (the floor any import pays).

Run:
    python benchmarks/ingest.py                      # defaults below (~2 minutes on 2 cores)
    python benchmarks/ingest.py --steps 5000 --repeats 2 --rows 100000   # quick look
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rehearsal_data.data.sources import IngestOptions, ingest

from _child import run_child

ENV_ID = "Hopper-v5"
TIMED_ID = "bench/TimedHopper-v5"


class TimedEnv(gym.Wrapper):
    """Adds up the seconds spent inside the real env's ``step``/``reset`` (class-wide)."""

    seconds = 0.0

    def step(self, action):
        start = time.perf_counter()
        out = self.env.step(action)
        TimedEnv.seconds += time.perf_counter() - start
        return out

    def reset(self, **kwargs):
        start = time.perf_counter()
        out = self.env.reset(**kwargs)
        TimedEnv.seconds += time.perf_counter() - start
        return out


def _timed_hopper(**kwargs) -> gym.Env:
    return TimedEnv(gym.make(ENV_ID, **kwargs).unwrapped)


gym.register(TIMED_ID, entry_point=_timed_hopper, max_episode_steps=1000)
#: The same env that never terminates (``terminate_when_unhealthy=False``): every episode
#: runs to the 1000-step time limit, as a trained policy's do, so per-episode and per-run
#: costs are spread thin and the per-step cost of recording shows alone.
LONG_ID = "bench/TimedHopperNoTermination-v5"
ENV_UNDER_TEST = TIMED_ID  # set by --no-termination
gym.register(
    LONG_ID,
    entry_point=_timed_hopper,
    max_episode_steps=1000,
    kwargs={"terminate_when_unhealthy": False},
)


def _clock() -> tuple[float, float]:
    # CPU time of this process beside wall time: on a shared machine, other processes'
    # load swings wall time by tens of percent; CPU time shows the work this run did.
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    wall, cpu = _clock()
    return wall - start[0], cpu - start[1]


def bare_loop(steps: int, seed: int) -> tuple[float, float]:
    """(wall, cpu) seconds for ``steps`` random steps on the plain env (the baseline)."""
    start = _clock()
    env = gym.make(ENV_UNDER_TEST)
    # The action space read once, as the ingest's random policy does (each
    # ``env.action_space`` read walks the wrapper chain; ~1 us a step on this machine).
    space = env.action_space
    space.seed(seed)
    env.reset(seed=seed)
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(space.sample())
        if terminated or truncated:
            env.reset()
    env.close()
    return _since(start)


def recorded(steps: int, seed: int, root: Path, i: int) -> tuple[tuple[float, float], int]:
    """(wall, cpu) seconds for the same steps through ``ingest`` into a new dataset; its episodes."""
    start = _clock()
    result = ingest(f"gym:{ENV_UNDER_TEST}", root / f"ds{i}", IngestOptions(steps=steps, seed=seed))
    elapsed = _since(start)
    if result.added_transitions != steps:
        raise RuntimeError(f"recorded {result.added_transitions} transitions, expected {steps}")
    return elapsed, result.added_episodes


def overhead(steps: int, repeats: int, seed: int) -> dict:
    """Interleaved repeats of the bare loop and the ingest, with the env's own time apart."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        warmup = recorded(10, seed, root, -1)[0][
            0
        ]  # imports (deltalake, pyarrow.dataset), first make
        bare, rec, bare_env, rec_env, episodes = [], [], [], [], 0
        for i in range(repeats):  # interleaved so machine load hits both alike
            TimedEnv.seconds = 0.0
            bare.append(bare_loop(steps, seed))
            bare_env.append(TimedEnv.seconds)
            TimedEnv.seconds = 0.0
            seconds, episodes = recorded(steps, seed, root, i)
            rec.append(seconds)
            rec_env.append(TimedEnv.seconds)
    med = statistics.median
    wall_b, wall_r = [t[0] for t in bare], [t[0] for t in rec]
    # Time outside the env's own step/reset, per step: the loop (and for ingest, recording).
    outside_b = [(w - e) / steps for w, e in zip(wall_b, bare_env, strict=True)]
    outside_r = [(w - e) / steps for w, e in zip(wall_r, rec_env, strict=True)]
    env_per_step = med(bare_env + rec_env) / steps
    out: dict = {
        "steps": steps,
        "repeats": repeats,
        "episodes_per_run": episodes,
        "first_call_s": warmup,
        "env_us_per_step": env_per_step * 1e6,
        "bare_outside_env_us_per_step": med(outside_b) * 1e6,
        "ingest_outside_env_us_per_step": med(outside_r) * 1e6,
        # What recording adds to each step, as a share of the env's own step time.
        "recording_overhead_share": (med(outside_r) - med(outside_b)) / env_per_step,
    }
    for k, name in enumerate(("wall", "cpu")):
        b = [t[k] for t in bare]
        r = [t[k] for t in rec]
        ratios = [x / y for x, y in zip(r, b, strict=True)]
        out[name] = {
            "bare_s": b,
            "ingest_s": r,
            "bare_steps_per_s": steps / med(b),
            "ingest_steps_per_s": steps / med(r),
            "ratios": ratios,
            "median_ratio": med(ratios),
            "ratio_quartiles": [float(q) for q in np.percentile(ratios, [25, 75])],
            "ratio_of_minima": min(r) / min(b),
        }
    return out


def breakdown(episode_len: int = 18, episodes: int = 300) -> dict:
    """Microseconds each recording layer costs, on a do-nothing env with Hopper's spaces.

    A random Hopper-v5 episode lasts ~18 steps, so per-episode costs weigh heavily. Layers:
    the Recorder wrapper per step (with a writer that drops episodes; includes packing
    each episode into the journal's row layout), the journal's ``add_packed`` per
    episode, and its check of the rows against the spaces. Hot loops: in the real loop,
    between MuJoCo steps, the same calls cost 2-4x more (cold caches).
    """
    from rehearsal_data.data.journal import PackedLayout
    from rehearsal_data.data.recorder import Recorder
    from rehearsal_data.data.store import TransitionStore

    hopper = gym.make(ENV_ID)
    obs_space, act_space = hopper.observation_space, hopper.action_space
    hopper.close()

    class Idle(gym.Env):
        observation_space, action_space = obs_space, act_space

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.t = 0
            return np.zeros(11), {}

        def step(self, action):
            self.t += 1
            return np.full(11, 0.5), 1.0, self.t >= episode_len, False, {}

    class DropWriter:
        def __init__(self, store):
            self.store = store
            self.layout = PackedLayout(store.observation_space, store.action_space)

        def add_packed(self, rows, info=None):
            self.last = rows.copy()

        def on_close(self, callback):
            pass

    steps = episode_len * episodes
    action = np.zeros(3, np.float32)

    def loop(env) -> float:
        env.reset(seed=0)
        start = time.perf_counter()
        for _ in range(steps):
            if any(env.step(action)[2:4]):
                env.reset()
        return (time.perf_counter() - start) / steps * 1e6

    with tempfile.TemporaryDirectory() as tmp:
        store = TransitionStore.create(Path(tmp) / "ds", obs_space, act_space)
        drop = DropWriter(store)
        bare = min(loop(Idle()) for _ in range(3))
        recorder = min(loop(Recorder(Idle(), drop)) for _ in range(3)) - bare
        rows = drop.last
        with store.writer({"kind": "bench"}) as writer:
            start = time.perf_counter()
            for _ in range(episodes):
                writer.add_packed(rows)
            add = (time.perf_counter() - start) / episodes * 1e6
        start = time.perf_counter()
        for _ in range(episodes):
            drop.layout.ok(rows)
        check = (time.perf_counter() - start) / episodes * 1e6
    return {
        "episode_len": episode_len,
        "recorder_us_per_step": recorder,
        "add_packed_us_per_episode": add,
        "check_us_per_episode": check,
        "recording_us_per_step": recorder + add / episode_len,
    }


def write_synthetic(path: Path, rows: int, seed: int = 0) -> None:
    """``rows`` transitions shaped like Hopper-v5's, 1000-step episodes, as list columns."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(rows, 11))
    next_obs = rng.normal(size=(rows, 11))
    action = rng.uniform(-1, 1, size=(rows, 3))

    def lists(a: np.ndarray) -> pa.Array:
        return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])

    step = np.arange(rows) % 1000
    table = pa.table(
        {
            "episode_id": np.arange(rows) // 1000,
            "step": step,
            "obs": lists(obs),
            "action": lists(action),
            "reward": rng.normal(size=rows),
            "next_obs": lists(next_obs),
            "terminated": np.zeros(rows, bool),
            "truncated": step == 999,
        }
    )
    pq.write_table(table, path)


_CHILD = """
import json, sys, time
mode, file, out, here = sys.argv[1:5]
sys.path.insert(0, here)
from _child import peak_rss_mb
import pyarrow.parquet as pq
from rehearsal_data.data.sources import ingest
t0 = time.perf_counter()  # after the imports, which any command pays once
if mode == "read":
    rows = pq.read_table(file).num_rows
else:
    rows = ingest(file, out).added_transitions
seconds = time.perf_counter() - t0
print(json.dumps({"rows": rows, "seconds": seconds, "peak_rss_mb": peak_rss_mb()}))
"""


def child(mode: str, file: Path, out: Path) -> dict:
    here = str(Path(__file__).resolve().parent)
    return run_child(["-c", _CHILD, mode, str(file), str(out), here])


def parquet_import(rows: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "hopper.parquet"
        write_synthetic(file, rows)
        size_mb = file.stat().st_size / 2**20
        read = child("read", file, Path(tmp) / "unused")
        imported = child("ingest", file, Path(tmp) / "ds")
    return {
        "rows": rows,
        "file_mb": size_mb,
        "read_table": read,
        "ingest": imported,
        "ingest_rows_per_s": rows / imported["seconds"],
        "ingest_over_read_time": imported["seconds"] / read["seconds"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=5_000, help="steps per overhead run")
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument(
        "--rows", type=int, default=1_000_000, help="transitions in the Parquet file"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-overhead", action="store_true")
    parser.add_argument(
        "--no-termination",
        action="store_true",
        help="(a) on Hopper with terminate_when_unhealthy=False: 1000-step episodes",
    )
    parser.add_argument("--skip-import", action="store_true")
    args = parser.parse_args()
    global ENV_UNDER_TEST
    ENV_UNDER_TEST = LONG_ID if args.no_termination else TIMED_ID
    report: dict = {"load_average_before": os.getloadavg()}
    if not args.skip_overhead:
        report["overhead"] = overhead(args.steps, args.repeats, args.seed)
        o = report["overhead"]
        for name in ("wall", "cpu"):
            c = o[name]
            print(
                f"(a) {ENV_UNDER_TEST}, {o['steps']} random steps x {o['repeats']}, {name} time: "
                f"bare {c['bare_steps_per_s']:.0f} steps/s, ingest {c['ingest_steps_per_s']:.0f} steps/s; "
                f"ingest/bare median {c['median_ratio']:.3f} (quartiles {c['ratio_quartiles'][0]:.2f}-"
                f"{c['ratio_quartiles'][1]:.2f}), of minima {c['ratio_of_minima']:.3f} "
                f"(per repeat {', '.join(f'{r:.2f}' for r in c['ratios'])})",
                file=sys.stderr,
            )
        print(
            f"(a) per step: env {o['env_us_per_step']:.0f} us; outside the env: bare loop "
            f"{o['bare_outside_env_us_per_step']:.1f} us, ingest {o['ingest_outside_env_us_per_step']:.1f} us; "
            f"recording adds {100 * o['recording_overhead_share']:.1f}% of the env's step time. "
            f"First call (imports, first make): {o['first_call_s']:.2f} s",
            file=sys.stderr,
        )
    if not args.skip_overhead:
        b = report["breakdown"] = breakdown()
        print(
            f"(a) where it goes ({b['episode_len']}-step episodes): Recorder {b['recorder_us_per_step']:.1f} us/step; "
            f"journal add_packed {b['add_packed_us_per_episode']:.0f} us/episode "
            f"(of which the check against the spaces {b['check_us_per_episode']:.0f}); "
            f"together {b['recording_us_per_step']:.1f} us/step",
            file=sys.stderr,
        )
    if not args.skip_import:
        report["import"] = parquet_import(args.rows)
        m = report["import"]
        print(
            f"(b) {m['rows']} transitions, {m['file_mb']:.0f} MB Parquet: ingest {m['ingest']['seconds']:.2f} s "
            f"({m['ingest_rows_per_s']:.0f} transitions/s, peak RSS {m['ingest']['peak_rss_mb']:.0f} MB); "
            f"read_table alone {m['read_table']['seconds']:.2f} s (peak RSS {m['read_table']['peak_rss_mb']:.0f} MB)",
            file=sys.stderr,
        )
    report["load_average_after"] = os.getloadavg()
    print(
        "load average (1, 5, 15 min) before "
        + ", ".join(f"{x:.1f}" for x in report["load_average_before"])
        + "; after "
        + ", ".join(f"{x:.1f}" for x in report["load_average_after"]),
        file=sys.stderr,
    )
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
