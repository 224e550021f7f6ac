"""Running a grid (see :mod:`.bench`): each run's steps in worker processes, a finished
run skipped and a killed one resumed.

Where the runs execute is a :class:`Backend`: :class:`LocalPool` (up to ``jobs`` runs at
once on this machine, the default) or :class:`~.sweep_ray.RayBackend` (each run a Ray
task, on a local Ray or a cluster). Both execute the same :func:`run_job`, so a sweep's
folder, results and resume are the same whichever ran it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self

from rehearsal_data.errors import InputError, RehearsalError
from rehearsal_data.train import worker
from rehearsal_data.train.bench import BenchGrid, EnvSpec, Job, _safe, load_grid, plan_jobs
from rehearsal_data.train.results import (
    RUN_COLUMNS,
    collect_results,
    finished_runs,
    run_row,
    write_csv,
)

__all__ = [
    "BENCH_EVAL_BUDGET_FACTOR",
    "BENCH_EVAL_EPISODES",
    "Backend",
    "LocalPool",
    "check_continues",
    "prepare_prior_data",
    "run_grid",
    "run_job",
    "run_keys",
    "run_steps",
]


#: A benchmark compares real returns, so its runs evaluate on the real env (opt-in for a
#: run with a simulator since real evaluation became so): 10 episodes per evaluation, as
#: every exported run did, within a budget of real evaluation steps of this many times
#: the run's real budget; the most an exported run spent was 5.1 times (SAC on
#: InvertedPendulum-v5). A grid config's own
#: ``eval_episodes`` / ``eval_budget`` win.
BENCH_EVAL_EPISODES = 10
BENCH_EVAL_BUDGET_FACTOR = 10


def run_keys(job: Job) -> dict[str, Any]:
    """The ``rehearsal train`` keys of a job's run: the grid config's, over the bench's
    real evaluation (:data:`BENCH_EVAL_EPISODES`, :data:`BENCH_EVAL_BUDGET_FACTOR`)."""
    return {
        "eval_episodes": BENCH_EVAL_EPISODES,
        "eval_budget": BENCH_EVAL_BUDGET_FACTOR * job.env.real_budget,
        **job.flags,
    }


def _run(task: str, request: dict[str, Any], log: Path) -> dict[str, Any] | None:
    """Run one step in a worker process (:mod:`.worker`), its stderr appended to ``log``.

    Returns:
        The step's JSON result; None if it failed (the reason is in the log).
    """
    cmd = worker.command(task, request)
    with open(log, "a") as fh:
        fh.write(f"$ {worker.describe(cmd)}\n")
        fh.flush()
        proc = subprocess.run(
            cmd, stdout=subprocess.PIPE, stderr=fh, text=True, env=_child_env(), check=False
        )
    if proc.returncode != 0:
        return None
    try:
        result = json.loads(proc.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        return None
    return result if isinstance(result, dict) else None


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    # One core per run: runs are the unit of parallelism.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[var] = "1"
    # The step dies with this process (see worker.follow_parent).
    env[worker.PARENT_ENV] = str(os.getpid())
    return env


def prepare_prior_data(sweep: Path, env: EnvSpec, seed: int) -> Path:
    """The shared prior dataset of (env, seed), collected once with the grid's policy."""
    target = sweep / "data" / _safe(env.env_id) / f"seed{seed}"
    if (target / "_delta_log").is_dir():
        return target
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    log = target.with_name(target.name + ".log")
    request = {
        "source": f"gym:{env.env_id}",
        "dataset": str(tmp),
        "options": {"steps": env.initial_steps, "policy": env.initial_policy, "seed": seed},
    }
    if _run("ingest", request, log) is None:
        raise RehearsalError(
            f"collecting prior data for {env.env_id} seed {seed} failed; see {log}"
        )
    tmp.rename(target)
    return target


def run_job(job: Job, sweep: Path, grid: BenchGrid) -> dict[str, Any]:
    """Run (or resume, or skip) one job; returns its row for ``runs.csv``."""
    status, summary = run_steps(job, sweep, grid)
    return run_row(job, job.folder(sweep), status, summary)


def run_steps(job: Job, sweep: Path, grid: BenchGrid) -> tuple[str, dict[str, Any]]:
    """Run (or resume, or skip) one job's steps in its folder under ``sweep``.

    Each step that is done already is skipped (the run's data copy, its first artifact,
    its ``summary.json``), and a training with a ``config.json`` resumes from its last
    checkpoint, so calling this again after a kill at any moment continues the run.

    Returns:
        ``("done", summary)`` or ``("failed", {})`` (the reason is in the run's log).
    """
    folder = job.folder(sweep)
    summary_path = folder / "summary.json"
    if summary_path.is_file():
        return "done", json.loads(summary_path.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "train.log"
    prior = sweep / "data" / _safe(job.env.env_id) / f"seed{job.seed}"
    data = folder / "data"
    if not (data / "_delta_log").is_dir():
        tmp = folder / "data.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(prior, tmp, ignore=shutil.ignore_patterns("_rehearsal"))
        tmp.rename(data)
    run = folder / "run"
    sim: str | None = None
    if not job.real_only:
        sim0 = folder / "sim0"
        if not (sim0 / "manifest.json").is_file():
            shutil.rmtree(sim0, ignore_errors=True)
            request = {
                "dataset": str(data),
                "out": str(sim0),
                "config": {"seed": job.seed, **job.compile},
            }
            if _run("compile", request, log) is None:
                return "failed", {}
        sim = str(sim0)
    train_request: dict[str, Any] = {"out": str(run)}
    if (run / "config.json").is_file():  # killed: resume from its last checkpoint
        train_request["resume"] = True
    else:
        train_request.update(
            env_id=job.env.env_id,
            dataset=str(data),
            real_budget=job.env.real_budget,
            seed=job.seed,
            sim=sim,
            keys=run_keys(job),
        )
    start = time.monotonic()
    summary = _run("train", train_request, log)
    if summary is None:
        return "failed", {}
    summary.setdefault("wall_seconds", round(time.monotonic() - start, 1))
    tmp = summary_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(summary_path)
    return "done", summary


class Backend(Protocol):
    """Where a sweep's runs execute: entered for the whole sweep (before its prior data
    is collected, so that a backend that cannot start refuses before any work), then
    asked to run the jobs."""

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def run(self, jobs: Sequence[Job], sweep: Path, grid: BenchGrid) -> Iterator[dict[str, Any]]:
        """Run each job's steps (:func:`run_steps`); yield its row (as :func:`run_job`
        makes it, with ``sweep`` as given) as each run ends, in any order."""
        ...


@dataclass
class LocalPool:
    """Up to ``jobs`` runs at once on this machine (default: one per core), each step of a
    run a worker process of its own."""

    jobs: int | None = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def run(self, jobs: Sequence[Job], sweep: Path, grid: BenchGrid) -> Iterator[dict[str, Any]]:
        with ThreadPoolExecutor(max_workers=self.jobs or os.cpu_count() or 1) as pool:
            futures = [pool.submit(run_job, job, sweep, grid) for job in jobs]
            for future in as_completed(futures):
                yield future.result()


def check_continues(grid: BenchGrid, sweep: Path) -> None:
    """Refuse a sweep folder whose runs ``grid`` would not run as they ran.

    A grid that keeps every run on disk as it ran continues the sweep: it may add configs,
    seeds or envs, and change what only the report reads (``name``, ``budgets``, an env's
    ``plateau``). Runs on disk are those with a folder, finished or not (a killed run
    resumes as it started); the prior data of an env is kept only if it would be
    collected the same way.

    Raises:
        InputError: naming the first run (or env) that the grid drops or would run
            otherwise, or the sweep's ``grid.toml`` if it cannot be read.
    """
    grid_file = sweep / "grid.toml"
    if not grid_file.is_file() or grid_file.read_text() == grid.source:
        return
    refuse = f"{sweep}: holds a sweep of another grid ({grid_file}"
    fix = "use a new --out, or a grid that keeps its runs as they ran"
    try:
        old = load_grid(grid_file)
    except InputError:
        raise InputError(f"{refuse} differs and does not load); {fix}") from None
    new_envs = {env.env_id: env for env in grid.envs}
    for env in old.envs:
        prior = (env.initial_steps, env.initial_policy)
        now = new_envs.get(env.env_id)
        if (sweep / "data" / _safe(env.env_id)).exists() and (
            now is None or (now.initial_steps, now.initial_policy) != prior
        ):
            raise InputError(
                f"{refuse}): the prior data of {env.env_id} was collected with other "
                f"settings than this grid's, or this grid has no such env; {fix}"
            )
    new_jobs = {(j.env.env_id, j.config, j.seed): j for j in plan_jobs(grid)}
    for job in plan_jobs(old):
        if not job.folder(sweep).exists():
            continue
        now_job = new_jobs.get((job.env.env_id, job.config, job.seed))
        if now_job is None:
            what = "this grid has no such run"
        elif (now_job.flags, now_job.compile, now_job.env.real_budget) != (
            job.flags,
            job.compile,
            job.env.real_budget,
        ):
            what = "this grid would run it with other settings"
        else:
            continue
        raise InputError(
            f"{refuse}): {job.env.env_id} {job.config} seed {job.seed} has a run here and "
            f"{what}; {fix}"
        )


def run_grid(
    grid: BenchGrid,
    sweep: str | os.PathLike[str],
    *,
    jobs: int | None = None,
    backend: Backend | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
    configs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    envs: Iterable[str] | None = None,
) -> list[dict[str, Any]]:
    """Run every job of the grid that is not finished yet; write ``runs.csv`` and ``results.csv``.

    Args:
        grid: the parsed grid.
        sweep: the sweep folder (created; an existing one is resumed).
        jobs: runs at once on this machine (default: the number of cores); the default
            backend's, ``LocalPool(jobs)``.
        backend: where the runs execute (default: :class:`LocalPool`); e.g.
            :class:`~.sweep_ray.RayBackend`. The prior data is collected here, on the
            driver, before the runs.
        on_done: called with each run's row as it finishes (for progress).
        configs, seeds, envs: run only these of the grid's configs, seeds and env ids
            (default: all);
            ``runs.csv`` and ``results.csv`` still cover every finished run of the grid.

    Returns:
        One row per run (see ``runs.csv``).
    """
    sweep = Path(sweep)
    sweep.mkdir(parents=True, exist_ok=True)
    grid_file = sweep / "grid.toml"
    check_continues(grid, sweep)
    planned = plan_jobs(grid, configs, seeds, envs)
    rows: list[dict[str, Any]] = []
    with backend if backend is not None else LocalPool(jobs) as runner:
        grid_file.write_text(grid.source)
        for env, seed in dict.fromkeys((job.env, job.seed) for job in planned):
            prepare_prior_data(sweep, env, seed)
        for row in runner.run(planned, sweep, grid):
            rows.append(row)
            if on_done is not None:
                on_done(row)

    # runs.csv covers the whole grid: this call's runs, and the others' finished ones.
    def key(r: dict[str, Any]) -> tuple[str, str, int]:
        return r["env"], r["config"], r["seed"]

    table = {key(r): r for _, r in finished_runs(grid, sweep)} | {key(r): r for r in rows}
    order = {(j.env.env_id, j.config, j.seed): i for i, j in enumerate(plan_jobs(grid))}
    rows.sort(key=lambda r: order[key(r)])
    write_csv(sweep / "runs.csv", RUN_COLUMNS, sorted(table.values(), key=lambda r: order[key(r)]))
    collect_results(grid, sweep)
    return rows
