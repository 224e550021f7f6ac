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
off-policy rehearsal (:class:`~rehearsal_data.train.rollout_options.RolloutConfig`), a
``guard_NAME`` key one of the rehearsal guard (:class:`~rehearsal_data.train.guard.GuardConfig`),
all checked when the grid is loaded: an unknown name is refused with the nearest known one, a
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

This module is the grid: its schema (:class:`BenchGrid`, :func:`load_grid`) and its plan
(:func:`plan_jobs`). Running it is :mod:`.sweep` (each step a :mod:`.worker` call), its
results :mod:`.results` (``results.csv``, ``runs.csv``, the export) and its report
:mod:`.report`; ``run_grid``, ``collect_results``, ``export_sweep`` and
``sweep_summary`` still import from here.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rehearsal_data.errors import InputError
from rehearsal_data.options import option_text, options_from_keys
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.train.guard import GuardConfig
from rehearsal_data.train.rollout_options import RolloutConfig

__all__ = ["GRID_OPTIONS", "BenchGrid", "EnvSpec", "Job", "load_grid", "plan_jobs"]

#: Names that moved to :mod:`.sweep` (running a grid) and :mod:`.results` (its results),
#: still importable from here.
_MOVED = {
    "run_grid": "sweep",
    "run_job": "sweep",
    "prepare_prior_data": "sweep",
    "collect_results": "results",
    "finished_runs": "results",
    "sweep_summary": "results",
    "export_sweep": "results",
    "EXPORTED_RUN_FILES": "results",
    "RESULT_COLUMNS": "results",
    "RUN_COLUMNS": "results",
}


def __getattr__(name: str) -> Any:
    # Lazily, as .sweep and .results import this module for the grid and its jobs.
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(f"rehearsal_data.train.{_MOVED[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: The options dataclasses whose fields are keys of a grid's config, by prefix, with the
#: options their keys are laid over (the trainer's): ``sim_horizon`` ↔ ``--sim-horizon``.
GRID_OPTIONS: dict[str, tuple[type, Any]] = {
    "sim": (SimEnvConfig, SIM_PRESETS["default"]),
    "rollout": (RolloutConfig, RolloutConfig()),
    "guard": (GuardConfig, GuardConfig()),
}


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
