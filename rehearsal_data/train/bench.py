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
(:mod:`.worker`); up to ``jobs`` runs go at once (one per core by default), or each run
is a Ray task on a local Ray or a cluster (:mod:`.sweep_ray`). The sweep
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
import difflib
import os
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rehearsal_data.errors import InputError
from rehearsal_data.options import option_text, options_from_keys
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.train.guard import GuardConfig
from rehearsal_data.train.rollout_options import RolloutConfig
from rehearsal_data.train.schedules import is_real_only

__all__ = [
    "ENV_KEYS",
    "GRID_OPTIONS",
    "RESERVED_KEYS",
    "TOP_KEYS",
    "BenchGrid",
    "EnvSpec",
    "Job",
    "load_grid",
    "plan_jobs",
]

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
        return is_real_only(self.flags.get("schedule"))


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


def _int_list(value: Any, minimum: int | None = None) -> bool:
    """Whether ``value`` is a non-empty list of integers (booleans are not integers here),
    each at least ``minimum`` if given."""
    return (
        isinstance(value, list)
        and bool(value)
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        and (minimum is None or min(value) >= minimum)
    )


def _whole(value: Any, minimum: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


#: The keys of a grid's top level and of each ``[envs.ID]`` table.
TOP_KEYS = ("name", "seeds", "budgets", "envs", "compile", "configs")
ENV_KEYS = tuple(f.name for f in dataclasses.fields(EnvSpec) if f.name != "env_id")
#: The keys the bench sets itself for every run: a config may not set them.
RESERVED_KEYS = ("env", "env_id", "sim", "dataset", "out", "seed", "real_budget", "json", "resume")


def _refuse_unknown(table: dict[str, Any], known: Iterable[str], where: str) -> None:
    """``WHERE: platau: unknown key; did you mean plateau?`` for a key not in ``known``."""
    known = sorted(known)
    for key in table:
        if key not in known:
            near = difflib.get_close_matches(key, known, n=1)
            hint = f"did you mean {near[0]}?" if near else f"known keys: {', '.join(known)}"
            raise InputError(f"{where}: {key}: unknown key; {hint}")


def _config_keys() -> list[str]:
    """The keys a config may hold besides the ``sim_*``/``rollout_*`` options."""
    from rehearsal_data.train.config import TrainConfig
    from rehearsal_data.train.presets import OPTION_PREFIXES

    # The fields the prefixed keys fill (sim_options from sim_*) are not keys themselves.
    fields = {f.name for f in dataclasses.fields(TrainConfig)} - set(OPTION_PREFIXES.values())
    return sorted((fields | {"preset", "hp", "compile", "seeds"}) - set(RESERVED_KEYS))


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
    prefixes = tuple(f"{prefix}_" for prefix in GRID_OPTIONS)
    plain = {k: v for k, v in flags.items() if not k.startswith(prefixes) or k in trainer_fields}
    _refuse_unknown(plain, _config_keys(), where)


def _read_grid(path: Path) -> tuple[str, dict[str, Any]]:
    """The grid file's text and its TOML tables."""
    if not path.is_file():
        raise InputError(f"{path}: no such grid file")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a TOML grid (not UTF-8 text: byte {exc.start})") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None


def _env_spec(env_id: str, spec: Any, at: str) -> EnvSpec:
    """One ``[envs.ID]`` table, checked: keys, values, the env id and the prior policy."""

    if not isinstance(spec, dict):
        raise InputError(f"{at}: expected a table")
    _refuse_unknown(spec, ENV_KEYS, at)
    budget = _require(spec, "real_budget", int, at)
    if budget < 1:
        raise InputError(f"{at}: 'real_budget' must be at least 1, got {budget}")
    initial = spec.get("initial_steps", 10_000)
    if not _whole(initial, 1):
        raise InputError(f"{at}: 'initial_steps' must be an integer >= 1, got {initial!r}")
    policy = spec.get("initial_policy", "random")
    if not isinstance(policy, str) or not policy:
        raise InputError(f"{at}: 'initial_policy' must be 'random' or a model path, got {policy!r}")
    if policy != "random" and not Path(policy).exists():
        raise InputError(f"{at}: 'initial_policy' {policy!r}: no such model file or run folder")
    plateau = spec.get("plateau")
    if plateau is not None and (isinstance(plateau, bool) or not isinstance(plateau, int | float)):
        raise InputError(f"{at}: 'plateau' must be a number, got {plateau!r}")
    return EnvSpec(
        env_id=env_id,
        real_budget=budget,
        initial_steps=initial,
        initial_policy=policy,
        plateau=None if plateau is None else float(plateau),
    )


def _check_compile(flags: Any, parent: str, where: str) -> dict[str, Any]:
    """A ``compile`` table (of ``parent``, named ``where``): ``rehearsal compile-sim``
    flags (CompileConfig), checked."""
    from rehearsal_data.sim.compiler import CompileConfig

    if not isinstance(flags, dict):
        raise InputError(f"{parent}: 'compile' must be a table of `rehearsal compile-sim` flags")
    _refuse_unknown(flags, [f.name for f in dataclasses.fields(CompileConfig)], where)
    try:
        CompileConfig.from_dict({"seed": 0, **flags})
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return dict(flags)


def _check_config(
    grid: BenchGrid, cname: str, where: str, action_spaces: Mapping[str, Any]
) -> None:
    """Build the TrainConfig of each of the config's runs, as the sweep will, and check it.

    There is no artifact yet, so a config without ``algo`` (``"auto"``) is checked with
    the algorithm its runs' artifact will give it, from the env's action space."""
    from rehearsal_data.train.config import algo_for
    from rehearsal_data.train.presets import config_from_keys

    flags = grid.configs[cname]
    real_only = is_real_only(flags.get("schedule"))
    for env in grid.envs:
        fields = {
            "env_id": env.env_id,
            "real_budget": env.real_budget,
            "seed": grid.seeds_of(cname)[0],
            "out": "RUN",
            "dataset": "DATA",
            "sim": None if real_only else "SIM",
        }
        try:
            config = config_from_keys(flags, **fields)
            if not real_only and "algo" not in flags and "preset" not in flags:
                algo = algo_for(
                    action_spaces[env.env_id], flags.get("schedule"), config.hyperparams
                )
                config = config_from_keys({**flags, "algo": algo}, **fields)
            config.validate()
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None


def load_grid(path: str | os.PathLike[str]) -> BenchGrid:
    """Read and check a grid file, all of it, before any run starts.

    Every key at every level is checked (an unknown one is refused with the nearest
    known one), and every value as the run would check it: the env ids are made, each
    config becomes its runs' :class:`~rehearsal_data.train.config.TrainConfig` and is
    validated, each ``[compile]`` table its :class:`~rehearsal_data.sim.compiler.CompileConfig`.

    Raises:
        InputError: a missing or unreadable file, bad TOML, an unknown, missing or
            ill-typed key, a bad value (named, with its table).
    """
    path = Path(path)
    text, data = _read_grid(path)
    where = str(path)
    _refuse_unknown(data, TOP_KEYS, where)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise InputError(f"{where}: 'name' must be a non-empty string, got {name!r}")
    seeds = _require(data, "seeds", list, where)
    if not _int_list(seeds, minimum=0) or len(set(seeds)) != len(seeds):
        raise InputError(
            f"{where}: 'seeds' must be a non-empty list of distinct integers >= 0, got {seeds!r}"
        )
    budgets = data.get("budgets", [])
    if budgets != [] and not _int_list(budgets, minimum=1):
        raise InputError(f"{where}: 'budgets' must be a list of integers >= 1, got {budgets!r}")
    envs_table = _require(data, "envs", dict, where)
    if not envs_table:
        raise InputError(f"{where}: [envs] names no env")
    envs = [
        _env_spec(env_id, spec, f"{where} [envs.{env_id!r}]") for env_id, spec in envs_table.items()
    ]
    compile_flags = _check_compile(data.get("compile", {}), where, f"{where} [compile]")
    configs = _require(data, "configs", dict, where)
    if not configs:
        raise InputError(f"{where}: [configs] names no config")
    config_compile: dict[str, dict[str, Any]] = {}
    config_seeds: dict[str, tuple[int, ...]] = {}
    for cname, flags in configs.items():
        at = f"{where} [configs.{cname}]"
        if not isinstance(flags, dict):
            raise InputError(f"{at}: expected a table of `rehearsal train` flags")
        if "compile" in flags:
            own = flags.pop("compile")
            _check_compile(
                {**compile_flags, **own} if isinstance(own, dict) else own,
                at,
                f"{where} [configs.{cname}.compile]",
            )
            config_compile[cname] = dict(own)
        if "seeds" in flags:
            own_seeds = flags.pop("seeds")
            if not _int_list(own_seeds) or not set(own_seeds) <= set(seeds):
                raise InputError(
                    f"{at}: 'seeds' must be a non-empty list of the "
                    f"grid's seeds {seeds}, got {own_seeds!r}"
                )
            config_seeds[cname] = tuple(own_seeds)
        for reserved in RESERVED_KEYS:
            if reserved in flags:
                raise InputError(f"{at}: '{reserved}' is set by the bench for every run; remove it")
        _check_option_keys(flags, at)
    grid = BenchGrid(
        name=name,
        seeds=tuple(seeds),
        envs=tuple(envs),
        configs={k: dict(v) for k, v in configs.items()},
        compile=compile_flags,
        config_compile=config_compile,
        config_seeds=config_seeds,
        budgets=tuple(budgets),
        source=text,
    )
    from rehearsal_data.data.env_spec import resolve_env

    action_spaces = {}
    for env in grid.envs:  # an unknown id is refused here, not in a run
        made = resolve_env(env.env_id, flag=f"{where} [envs.{env.env_id!r}]: env ").make()
        action_spaces[env.env_id] = made.action_space
        made.close()
    for cname in grid.configs:
        _check_config(grid, cname, f"{where} [configs.{cname}]", action_spaces)
    return grid


def plan_jobs(
    grid: BenchGrid,
    configs: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    envs: Iterable[str] | None = None,
) -> list[Job]:
    """Every (env, config, seed) of the grid, seed-major; or only those of ``configs``,
    ``seeds`` and ``envs`` (env ids).

    Seed-major order means a sweep cut short still has every config at the first seeds.

    Raises:
        InputError: a name in ``configs``, a seed in ``seeds`` or an id in ``envs`` the grid
            does not have.
    """
    only_configs = _pick(configs, list(grid.configs), "config")
    only_seeds = _pick(seeds, list(grid.seeds), "seed")
    only_envs = _pick(envs, [e.env_id for e in grid.envs], "env")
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
        if seed in grid.seeds_of(cname)
        and cname in only_configs
        and seed in only_seeds
        and env.env_id in only_envs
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
