"""``rehearsal bench``: a grid of training runs (configs × envs × seeds), run and reported.

A grid is a TOML file (see ``benchmarks/grids/``)::

    name = "hopper-100k"
    seeds = [0, 1, 2, 3, 4]
    budgets = [25000, 50000, 100000]      # real-step budgets the report tabulates

    [envs."Hopper-v5"]
    real_budget = 100000                  # real steps each run spends
    initial_steps = 10000                 # random-policy prior data each run starts from
    plateau = 1100                        # report the share of seeds above this return

    [compile]                             # options of `rehearsal compile-sim` (CompileConfig)
    cells = "auto"

    [configs.ppo-real]                    # options of `rehearsal train`, 1:1 (TrainConfig)
    preset = "zoo-ppo-hopper"
    schedule = "real-only"

    [configs.ppo-rehearse]
    preset = "zoo-ppo-hopper"
    schedule = "real:2048,sim:8192"
    sim_horizon = 50

    [configs.ppo-rehearse-grid]
    preset = "zoo-ppo-hopper"
    schedule = "real:2048,sim:8192"
    seeds = [0, 1]                        # a side config: only these of the grid's seeds
    [configs.ppo-rehearse-grid.compile]   # this config's own compile flags, over [compile]
    discretizer = "grid"                  # (its first artifact; recompiles keep its cells)

A ``sim_NAME`` key is the option ``NAME`` of the simulator
(:class:`~rehearsal_data.sim.options.SimEnvConfig`), a ``rollout_NAME`` key one of
off-policy rehearsal (:class:`~rehearsal_data.train.rollout_options.RolloutConfig`), both
checked when the grid is loaded: an unknown name is refused with the nearest known one, a
bad value as the option refuses it.

A config's keys are named as the flags of ``rehearsal train`` (``sim_horizon`` for
``--sim-horizon``, ``hp = ["n_steps=512"]`` for ``--hp``) and become its
:class:`~rehearsal_data.train.config.TrainConfig` through
:func:`~rehearsal_data.train.presets.config_from_keys`, as the flags do, so a run in a
sweep is what a user would run by hand. Each step of a run (the prior data, the first
artifact, the training) is one library call in a worker process of its own
(:mod:`.worker`); up to ``jobs`` runs go at once (one per core by default). The sweep
folder holds everything and makes the sweep resumable: a finished run (``summary.json``)
is skipped, a killed one resumes from its last checkpoint::

    SWEEP/
      grid.toml                       the grid, as run
      data/ENV/seedK/                 the prior data of (env, seed), shared read-only
      runs/ENV/CONFIG/seedK/
        data/   sim0/   run/          the run's own copy of the data, first artifact, run folder
        summary.json  train.log       the run's summary (`rehearsal train --json`) and its log
      results.csv                     tidy: one row per evaluation of every run
      runs.csv                        one row per run (status, wall time, final and kept figures)

Each run gets its own copy of the prior data because the trainer appends the real
transitions it spends to its dataset; runs never see each other's data.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import subprocess
import time
import tomllib
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rehearsal_data.errors import InputError, RehearsalError
from rehearsal_data.options import option_text, options_from_keys
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.train import worker
from rehearsal_data.train.rollout_options import RolloutConfig
from rehearsal_data.train.run import RunFolder

__all__ = [
    "BenchGrid",
    "EnvSpec",
    "Job",
    "collect_results",
    "export_sweep",
    "load_grid",
    "plan_jobs",
    "run_grid",
    "sweep_summary",
]

#: The options dataclasses whose fields are keys of a grid's config, by prefix, with the
#: options their keys are laid over (the trainer's): ``sim_horizon`` ↔ ``--sim-horizon``.
GRID_OPTIONS: dict[str, tuple[type, Any]] = {
    "sim": (SimEnvConfig, SIM_PRESETS["default"]),
    "rollout": (RolloutConfig, RolloutConfig()),
}

#: What :func:`export_sweep` keeps of a finished run (paths inside its folder).
EXPORTED_RUN_FILES = (
    "summary.json",
    "train.log",
    "run/config.json",
    "run/metrics.csv",
    "run/learning_curve.png",
)

RESULT_COLUMNS = (
    "env",
    "config",
    "seed",
    "phase",
    "real_steps",
    "sim_steps",
    "eval_return",
    "eval_std",
    "eval_velocity",
    "wall_seconds",
)
RUN_COLUMNS = (
    "env",
    "config",
    "seed",
    "status",
    "real_steps",
    "sim_steps",
    "eval_steps",
    "final_return",
    "final_std",
    "best_return",
    "best_real_steps",
    "best_by",
    "wall_seconds",
    "run_dir",
)


@dataclass(frozen=True)
class EnvSpec:
    """What a grid says of one env."""

    env_id: str
    real_budget: int
    initial_steps: int = 10_000
    initial_policy: str = "random"
    plateau: float | None = None


@dataclass(frozen=True)
class BenchGrid:
    """A parsed grid file (see the module docstring)."""

    name: str
    seeds: tuple[int, ...]
    envs: tuple[EnvSpec, ...]
    configs: dict[str, dict[str, Any]]
    compile: dict[str, Any] = field(default_factory=dict)
    budgets: tuple[int, ...] = ()
    source: str = ""
    #: A config's own ``[configs.NAME.compile]`` flags, over ``compile`` for its runs.
    config_compile: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: A config's own ``seeds``, a subset of ``seeds`` (a side config run at fewer seeds).
    config_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)

    def seeds_of(self, config: str) -> tuple[int, ...]:
        """The seeds ``config`` runs at: its own ``seeds`` if it has them, else the grid's."""
        return self.config_seeds.get(config, self.seeds)


@dataclass(frozen=True)
class Job:
    """One training run of a sweep."""

    env: EnvSpec
    config: str
    seed: int
    flags: dict[str, Any]
    #: ``rehearsal compile-sim`` flags of the run's first artifact.
    compile: dict[str, Any] = field(default_factory=dict)

    def folder(self, sweep: Path) -> Path:
        return sweep / "runs" / _safe(self.env.env_id) / self.config / f"seed{self.seed}"

    @property
    def real_only(self) -> bool:
        return str(self.flags.get("schedule", "")) == "real-only"


def _safe(name: str) -> str:
    return name.replace("/", "_").replace(":", "_")


def _require(table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in table:
        raise InputError(f"{where}: missing '{key}'")
    value = table[key]
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise InputError(
            f"{where}: '{key}' must be {getattr(kind, '__name__', kind)}, got {value!r}"
        )
    return value


def _int_list(value: Any) -> bool:
    """Whether ``value`` is a non-empty list of integers (booleans are not integers here)."""
    return (
        isinstance(value, list)
        and bool(value)
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    )


def _check_option_keys(flags: dict[str, Any], where: str) -> None:
    """Check a config's option keys (:data:`GRID_OPTIONS`) against their fields and values.

    A list value becomes the flag's comma-separated text (``[1, 1, 1, 0]`` → ``1,1,1,0``).

    Raises:
        InputError: ``WHERE: sim_horzion: unknown key; did you mean sim_horizon?``, or a
            bad value under its key.
    """
    from rehearsal_data.train.config import TrainConfig

    # The trainer's own fields that share a prefix (sim_eval_episodes) are no option keys.
    trainer_fields = [f.name for f in dataclasses.fields(TrainConfig) if f.name != "sim_options"]
    for prefix, (cls, base) in GRID_OPTIONS.items():
        _, rest = options_from_keys(cls, flags, prefix, base=base, also=trainer_fields, where=where)
        for key in set(flags) - set(rest):
            if isinstance(flags[key], list):
                flags[key] = option_text(flags[key])


def load_grid(path: str | os.PathLike[str]) -> BenchGrid:
    """Read and check a grid file.

    Raises:
        InputError: a missing file, bad TOML, a missing or ill-typed key (named), or an
            unknown or bad ``sim_*`` key (with the nearest known one).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such grid file")
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    where = str(path)
    name = str(data.get("name", path.stem))
    seeds = _require(data, "seeds", list, where)
    if not _int_list(seeds):
        raise InputError(f"{where}: 'seeds' must be a non-empty list of integers, got {seeds!r}")
    envs_table = _require(data, "envs", dict, where)
    if not envs_table:
        raise InputError(f"{where}: [envs] names no env")
    envs = []
    for env_id, spec in envs_table.items():
        at = f"{where} [envs.{env_id!r}]"
        if not isinstance(spec, dict):
            raise InputError(f"{at}: expected a table")
        budget = _require(spec, "real_budget", int, at)
        if budget < 1:
            raise InputError(f"{at}: 'real_budget' must be at least 1, got {budget}")
        plateau = spec.get("plateau")
        if plateau is not None and not isinstance(plateau, int | float):
            raise InputError(f"{at}: 'plateau' must be a number, got {plateau!r}")
        envs.append(
            EnvSpec(
                env_id=env_id,
                real_budget=budget,
                initial_steps=int(spec.get("initial_steps", 10_000)),
                initial_policy=str(spec.get("initial_policy", "random")),
                plateau=None if plateau is None else float(plateau),
            )
        )
    configs = _require(data, "configs", dict, where)
    if not configs:
        raise InputError(f"{where}: [configs] names no config")
    config_compile: dict[str, dict[str, Any]] = {}
    config_seeds: dict[str, tuple[int, ...]] = {}
    for cname, flags in configs.items():
        if not isinstance(flags, dict):
            raise InputError(
                f"{where} [configs.{cname}]: expected a table of `rehearsal train` flags"
            )
        if "compile" in flags:
            own = flags.pop("compile")
            if not isinstance(own, dict):
                raise InputError(
                    f"{where} [configs.{cname}]: 'compile' must be a table of "
                    "`rehearsal compile-sim` flags"
                )
            config_compile[cname] = dict(own)
        if "seeds" in flags:
            own_seeds = flags.pop("seeds")
            if not _int_list(own_seeds) or not set(own_seeds) <= set(seeds):
                raise InputError(
                    f"{where} [configs.{cname}]: 'seeds' must be a non-empty list of the "
                    f"grid's seeds {seeds}, got {own_seeds!r}"
                )
            config_seeds[cname] = tuple(own_seeds)
        for reserved in ("env", "sim", "dataset", "out", "seed", "real_budget", "json", "resume"):
            if reserved in flags:
                raise InputError(
                    f"{where} [configs.{cname}]: '{reserved}' is set by the bench for every run; remove it"
                )
        _check_option_keys(flags, f"{where} [configs.{cname}]")
    budgets = tuple(int(b) for b in data.get("budgets", []))
    compile_flags = data.get("compile", {})
    if not isinstance(compile_flags, dict):
        raise InputError(f"{where}: [compile] must be a table of `rehearsal compile-sim` flags")
    return BenchGrid(
        name=name,
        seeds=tuple(seeds),
        envs=tuple(envs),
        configs={k: dict(v) for k, v in configs.items()},
        compile=dict(compile_flags),
        config_compile=config_compile,
        config_seeds=config_seeds,
        budgets=budgets,
        source=text,
    )


def plan_jobs(
    grid: BenchGrid,
    configs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
) -> list[Job]:
    """Every (env, config, seed) of the grid, seed-major; or only those of ``configs`` and ``seeds``.

    Seed-major order means a sweep cut short still has every config at the first seeds.

    Raises:
        InputError: a name in ``configs`` or a seed in ``seeds`` the grid does not have.
    """
    only_configs = _pick(configs, list(grid.configs), "config")
    only_seeds = _pick(seeds, list(grid.seeds), "seed")
    return [
        Job(
            env=env,
            config=cname,
            seed=seed,
            flags=flags,
            compile={**grid.compile, **grid.config_compile.get(cname, {})},
        )
        for seed in grid.seeds
        for env in grid.envs
        for cname, flags in grid.configs.items()
        if seed in grid.seeds_of(cname) and cname in only_configs and seed in only_seeds
    ]


def _pick(chosen: Iterable[Any] | None, known: list[Any], what: str) -> set[Any]:
    """The chosen subset of ``known`` (all of it if ``chosen`` is None)."""
    if chosen is None:
        return set(known)
    picked = list(chosen)
    unknown = [c for c in picked if c not in known]
    if unknown:
        have = ", ".join(str(k) for k in known)
        raise InputError(f"--{what} {unknown[0]}: the grid has no such {what} (it has {have})")
    return set(picked)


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
    folder = job.folder(sweep)
    summary_path = folder / "summary.json"
    if summary_path.is_file():
        return _run_row(job, folder, "done", json.loads(summary_path.read_text()))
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
                return _run_row(job, folder, "failed", {})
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
            keys=job.flags,
        )
    start = time.monotonic()
    summary = _run("train", train_request, log)
    if summary is None:
        return _run_row(job, folder, "failed", {})
    summary.setdefault("wall_seconds", round(time.monotonic() - start, 1))
    tmp = summary_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(summary_path)
    return _run_row(job, folder, "done", summary)


def _run_row(job: Job, folder: Path, status: str, summary: dict[str, Any]) -> dict[str, Any]:
    ev = summary.get("eval", {}) or {}
    best = summary.get("best") or {}  # the kept policy (RUN_DIR/best): its real return then
    return {
        "env": job.env.env_id,
        "config": job.config,
        "seed": job.seed,
        "status": status,
        "real_steps": summary.get("real_steps", ""),
        "sim_steps": summary.get("sim_steps", ""),
        "eval_steps": summary.get("eval_steps", ""),
        "final_return": ev.get("mean_return", ""),
        "final_std": ev.get("std_return", ""),
        "best_return": best.get("eval_return", ""),
        "best_real_steps": best.get("real_steps", ""),
        "best_by": best.get("by", ""),
        "wall_seconds": summary.get("wall_seconds", ""),
        "run_dir": str(folder / "run"),
    }


def run_grid(
    grid: BenchGrid,
    sweep: str | os.PathLike[str],
    *,
    jobs: int | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
    configs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
) -> list[dict[str, Any]]:
    """Run every job of the grid that is not finished yet; write ``runs.csv`` and ``results.csv``.

    Args:
        grid: the parsed grid.
        sweep: the sweep folder (created; an existing one is resumed).
        jobs: runs at once (default: the number of cores).
        on_done: called with each run's row as it finishes (for progress).
        configs, seeds: run only these of the grid's configs and seeds (default: all);
            ``runs.csv`` and ``results.csv`` still cover every finished run of the grid.

    Returns:
        One row per run (see ``runs.csv``).
    """
    sweep = Path(sweep)
    sweep.mkdir(parents=True, exist_ok=True)
    grid_file = sweep / "grid.toml"
    if grid_file.is_file() and grid_file.read_text() != grid.source:
        raise InputError(
            f"{sweep}: holds a sweep of another grid ({grid_file} differs); use a new --out"
        )
    planned = plan_jobs(grid, configs, seeds)
    grid_file.write_text(grid.source)
    for env, seed in dict.fromkeys((job.env, job.seed) for job in planned):
        prepare_prior_data(sweep, env, seed)
    rows: list[dict[str, Any]] = []
    with ThreadPoolExecutor(max_workers=jobs or os.cpu_count() or 1) as pool:
        futures = [pool.submit(run_job, job, sweep, grid) for job in planned]
        for future in as_completed(futures):
            row = future.result()
            rows.append(row)
            if on_done is not None:
                on_done(row)

    # runs.csv covers the whole grid: this call's runs, and the others' finished ones.
    def key(r: dict[str, Any]) -> tuple[str, str, int]:
        return r["env"], r["config"], r["seed"]

    table = {key(r): r for _, r in finished_runs(grid, sweep)} | {key(r): r for r in rows}
    order = {(j.env.env_id, j.config, j.seed): i for i, j in enumerate(plan_jobs(grid))}
    rows.sort(key=lambda r: order[key(r)])
    _write_csv(sweep / "runs.csv", RUN_COLUMNS, sorted(table.values(), key=lambda r: order[key(r)]))
    collect_results(grid, sweep)
    return rows


def collect_results(grid: BenchGrid, sweep: Path) -> list[dict[str, Any]]:
    """Gather every evaluation of every run into ``results.csv`` (tidy, one row each)."""
    rows = []
    for job in plan_jobs(grid):
        for m in RunFolder(job.folder(sweep) / "run").read_metrics():
            if m.get("eval_return", "") == "":
                continue
            rows.append(
                {
                    "env": job.env.env_id,
                    "config": job.config,
                    "seed": job.seed,
                    **{k: m.get(k, "") for k in RESULT_COLUMNS[3:]},
                }
            )
    _write_csv(sweep / "results.csv", RESULT_COLUMNS, rows)
    return rows


def finished_runs(grid: BenchGrid, sweep: Path) -> list[tuple[Job, dict[str, Any]]]:
    """Each finished run of the grid (it has a ``summary.json``) with its ``runs.csv`` row.

    Read from the run folders, so it is current while the sweep is still running.
    """
    out = []
    for job in plan_jobs(grid):
        folder = job.folder(sweep)
        summary_path = folder / "summary.json"
        if summary_path.is_file():
            out.append((job, _run_row(job, folder, "done", json.loads(summary_path.read_text()))))
    return out


def sweep_summary(
    grid: BenchGrid, sweep: Path, rows: list[dict[str, Any]], report: dict[str, Any]
) -> dict[str, Any]:
    """The public JSON object of ``rehearsal bench --json``.

    Args:
        rows: the runs this call ran (:func:`run_grid`'s rows; none for a report only).
        report: what :func:`.report.write_report` (and :func:`export_sweep`) returned.

    Returns:
        ``sweep``, ``grid`` (its name), ``runs`` and ``failed`` (of this call's runs), and
        the report's keys.
    """
    failed = sum(1 for r in rows if r["status"] == "failed")
    return {"sweep": str(sweep), "grid": grid.name, "runs": len(rows), "failed": failed, **report}


def export_sweep(grid: BenchGrid, sweep: Path, dest: Path) -> dict[str, Any]:
    """Copy a sweep's results, without its data, to ``dest`` (small enough to commit).

    ``dest`` gets the grid, ``results.csv``, ``runs.csv`` (finished runs), the report and
    its plots, and of each finished run :data:`EXPORTED_RUN_FILES` under the same
    ``runs/ENV/CONFIG/seedK/`` paths, so ``rehearsal bench GRID --out COPY_OF_DEST``
    resumes the sweep: finished runs are skipped, the prior data is collected again
    (seeded, so the same), and the runs not finished in the sweep start over.

    Returns:
        ``{"export": dest, "runs": finished runs exported}``.
    """
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("grid.toml", "results.csv", "report.md"):
        if (sweep / name).is_file():
            shutil.copy2(sweep / name, dest / name)
    if (sweep / "plots").is_dir():
        shutil.copytree(sweep / "plots", dest / "plots", dirs_exist_ok=True)
    rows = []
    for job, row in finished_runs(grid, sweep):
        folder, target = job.folder(sweep), job.folder(dest)
        for rel in EXPORTED_RUN_FILES:
            if (folder / rel).is_file():
                (target / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(folder / rel, target / rel)
        row["run_dir"] = str(Path(row["run_dir"]).relative_to(sweep))
        rows.append(row)
    _write_csv(dest / "runs.csv", RUN_COLUMNS, rows)
    return {"export": str(dest), "runs": len(rows)}


def _write_csv(path: Path, columns: Iterable[str], rows: list[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)
