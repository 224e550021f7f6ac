"""The fuzz suite's table of bad command lines (used by ``test_fuzz.py``).

Each case is the arguments of one ``rehearsal`` command line that must be refused, and
a piece of the one-line message it must be refused with (what names the culprit).
Placeholders name the suite's fixtures (``{ds}`` a Pendulum dataset, ``{art}`` an
artifact compiled from it, ...; see ``test_fuzz.fixtures``); a case may bring files of
its own, written into its working folder first (a grid, ...). A bug found by hand is
added here, so that it stays fixed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["CASES", "GRID", "Case"]


@dataclass(frozen=True)
class Case:
    """One bad command line: ``args`` must exit 2 with ``expect`` in one line on stderr."""

    args: tuple[str, ...]
    expect: str
    files: dict[str, str] = field(default_factory=dict)
    label: str = ""

    @property
    def id(self) -> str:
        line = " ".join(a if a else "''" for a in self.args)
        return f"{line} [{self.label}]" if self.label else line


def _c(line: str, expect: str, **files: str) -> Case:
    """A case from a command line split on spaces (``''`` is an empty argument)."""
    args = tuple("" if a == "''" else a for a in line.split(" "))
    return Case(args, expect, {k.replace("__", "."): v for k, v in files.items()})


#: A grid every bench case starts from, with one fault put in (see :func:`_grid`).
GRID = """\
name = "fuzz"
seeds = [0, 1]
budgets = [100]

[envs."Pendulum-v1"]
real_budget = 200
initial_steps = 200

[compile]
cells = 10

[configs.real]
schedule = "real-only"
hp = ["n_steps=100", "batch_size=50"]

[configs.rehearse]
algo = "ppo"
schedule = "real:100,sim:200"
sim_horizon = 10
"""


def _grid(expect: str, old: str | None = None, new: str = "", append: str = "") -> Case:
    """``bench g.toml`` of :data:`GRID` with ``old`` replaced by ``new`` and ``append`` added."""
    text = GRID if old is None else GRID.replace(old, new, 1)
    if old is not None and old not in GRID:
        raise ValueError(f"{old!r} is not in the grid")
    label = " ".join(f"{old or ''} -> {new}{append}".split())[:70]
    return Case(("bench", "g.toml", "--out", "sweep"), expect, {"g.toml": text + append}, label)


INGEST = [
    _c("ingest gym:Pendulum-v1 -d new --steps abc", "--steps 'abc'"),
    _c("ingest gym:Pendulum-v1 -d new --steps 0", "--steps"),
    _c("ingest gym:Pendulum-v1 -d new --steps -3", "--steps"),
    _c("ingest gym:Pendulum-v1 -d new --steps 2.5", "--steps '2.5'"),
    _c("ingest gym:Pendulum-v1 -d new --episodes 0", "--episodes"),
    _c("ingest gym:Pendulum-v1 -d new --episodes abc", "--episodes 'abc'"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --episodes 5", "--steps and --episodes"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --seed -1", "--seed"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --seed abc", "--seed 'abc'"),
    _c("ingest gym:NoSuchEnv-v0 -d new --steps 5", "NoSuchEnv-v0"),
    _c("ingest gym: -d new --steps 5", "gym:"),
    _c("ingest gym:CartPole-v1 -d {ds} --steps 5", "observation space"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --policy nosuch.zip", "nosuch.zip"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --policy {notes}", "notes.txt"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --policy {empty}", "empty"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --algo bogus", "--algo 'bogus'"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --policy {notes} --algo ppo", "notes.txt"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --vecnormalize nosuch.pkl", "--vecnormalize"),
    _c("ingest minari:nosuch/data-v0 -d new", "nosuch/data-v0"),
    _c("ingest nosuch.parquet -d new", "nosuch.parquet"),
    _c("ingest {notes} -d new", "notes.txt"),
    _c("ingest {garbage} -d new", "garbage.parquet"),
    _c("ingest {empty} -d new", "empty"),
    _c("ingest {pq} -d new --map bogus", "--map"),
    _c("ingest {pq} -d new --map =obs", "--map"),
    _c("ingest {pq} -d new --map nosuchcol=obs", "nosuchcol"),
    _c("ingest {pq} -d new --env CartPole-v1", "width"),
    _c("ingest {pq} -d new --env NoSuch-v0", "NoSuch-v0"),
    _c("ingest {pq} -d {cp}", "width"),
    _c("ingest {pq} -d {cp} --env Pendulum-v1", "env Pendulum-v1"),
    _c("ingest {csv} -d new", "bad.csv"),
    _c("ingest gym:Pendulum-v1 -d '' --steps 5", "-d: an empty value"),
    _c("ingest gym:Pendulum-v1 --dataset= --steps 5", "--dataset: an empty value"),
    _c("ingest '' -d new", "an empty argument"),
    _c("ingest gym:Pendulum-v1 -d {notes} --steps 5", "notes.txt"),
    _c("ingest gym:Pendulum-v1 -d {notes}/sub --steps 5", "Not a directory"),
    _c("ingest gym:Pendulum-v1 -d {art} --steps 5", "art"),
    _c("ingest gym:Pendulum-v1 -d {ds}@1 --steps 5", "@"),
    _c("ingest gym:Pendulum-v1 --steps 5", "--dataset: required"),
    _c("ingest", "SOURCE: required"),
    _c("ingest gym:Pendulum-v1 -d new --nope", "No such option: --nope"),
    _c("ingest gym:Pendulum-v1 -d new --ste 5", "--steps"),
    _c("ingest gym:Pendulum-v1 extra -d new", "unexpected extra argument"),
    _c("ingest bogus:thing -d new", "bogus:thing"),
    _c("ingest gym:Pendulum-v1 -d new --keep-info=yes", "--keep-info"),
    _c("ingest gym:Pendulum-v1 -d", "-d"),
    _c("ingest {pq} -d new --done-means bogus", "--done-means"),
    _c("ingest {pq} -d new --max-episode-steps 0", "--max-episode-steps"),
    _c("ingest {pq} -d new --max-episode-steps abc", "--max-episode-steps 'abc'"),
    _c("ingest {pq} -d new --next-obs bogus", "--next-obs"),
    _c("ingest {pq} -d new --spaces nosuch.toml", "nosuch.toml"),
    _c("ingest {pq} -d new --spaces {notes}", "notes.txt"),
    _c("ingest {pq} -d new --spaces {rand}", "rand.toml"),
    _c("ingest gym:Pendulum-v1 -d new --steps 5 --next-obs next-row", "--next-obs"),
]

DATASETS = [
    _c("datasets show nosuch", "nosuch"),
    _c("datasets show {ds}@99", "99"),
    _c("datasets show {ds}@abc", "abc"),
    _c("datasets show {ds}@-1", "-1"),
    _c("datasets show {ds}@", "@"),
    _c("datasets show {notes}", "notes.txt"),
    _c("datasets show {empty}", "empty"),
    _c("datasets show {art}", "art"),
    _c("datasets show ''", "an empty argument"),
    _c("datasets show", "PATH[@VERSION]: required"),
    _c("datasets show {ds} --json=1", "--json"),
    _c("datasets bogus", "No such command 'bogus'"),
    _c("datasets files nosuch", "nosuch"),
    _c("datasets files {ds}@99", "99"),
    _c("datasets files {ds}@abc", "abc"),
    _c("datasets files {notes}", "notes.txt"),
    _c("datasets files {art}", "art"),
    _c("datasets files ''", "an empty argument"),
    _c("datasets export {ds}", "--out"),
    _c("datasets export {ds} --out a.parquet --minari x/y-v0", "--out and --minari"),
    _c("datasets export {ds} --out {pq}", "ds.parquet"),
    _c("datasets export {ds} --out {notes}", "notes.txt"),
    _c("datasets export {ds} --out {notes}/x.parquet", "notes.txt"),
    _c("datasets export {ds} --out {empty}", "empty"),
    _c("datasets export {ds} --out out.csv", "out.csv"),
    _c("datasets export nosuch --out a.parquet", "nosuch"),
    _c("datasets export {ds}@99 --out a.parquet", "99"),
    _c("datasets export {ds} --out ''", "--out: an empty value"),
    _c("datasets export {ds} --minari ''", "--minari: an empty value"),
    _c("datasets export {ds} --minari bad:id", "bad:id"),
    _c("datasets export {ds} --minari noversion", "noversion"),
    _c("datasets export {art} --out a.parquet", "art"),
]

COMPILE = [
    _c("compile-sim nosuch --out a", "nosuch"),
    _c("compile-sim {ds}@99 --out a", "99"),
    _c("compile-sim {ds}", "--out: required"),
    _c("compile-sim --out a", "PATH[@VERSION]: required"),
    _c("compile-sim {ds} --out a --cells abc", "--cells"),
    _c("compile-sim {ds} --out a --cells 0", "cells"),
    _c("compile-sim {ds} --out a --cells -3", "cells"),
    _c("compile-sim {ds} --out a --cells 1000000", "cells"),
    _c("compile-sim {ds} --out a --cells ''", "--cells: an empty value"),
    _c("compile-sim {ds} --out a --discretizer bogus", "--discretizer 'bogus'"),
    _c("compile-sim {ds} --out a --scaling bogus", "--scaling 'bogus'"),
    _c("compile-sim {ds} --out a --seed -1", "--seed"),
    _c("compile-sim {ds} --out a --seed abc", "--seed 'abc'"),
    _c("compile-sim {ds} --out a --min-transitions -1", "min"),
    _c("compile-sim {ds} --out a --min-transitions abc", "--min-transitions 'abc'"),
    _c("compile-sim {ds} --out a --min-transitions nan", "min"),
    _c("compile-sim {ds} --out a --max-cells 0", "--max-cells"),
    _c("compile-sim {ds} --out a --max-cells -1", "--max-cells"),
    _c("compile-sim {ds} --out a --fit-sample 0", "fit"),
    _c("compile-sim {ds} --out a --discretizer auto --cells 10", "--cells"),
    _c("compile-sim {ds} --out a --parent nosuch", "nosuch"),
    _c("compile-sim {ds} --out a --parent {notes}", "notes.txt"),
    _c("compile-sim {ds} --out a --parent {empty}", "empty"),
    _c("compile-sim {cp} --out a --parent {art}", "--parent"),
    _c("compile-sim {ds} --out {notes}", "notes.txt"),
    _c("compile-sim {ds} --out {notes}/sub", "notes.txt"),
    _c("compile-sim {ds} --out {ds}", "ds"),
    _c("compile-sim {ds} --out {art} --cells 7", "art"),
    _c("compile-sim {notes} --out a", "notes.txt"),
    _c("compile-sim {art} --out a", "art"),
    _c("compile-sim {ds} --out ''", "--out: an empty value"),
]

INSPECT = [
    _c("inspect nosuch", "nosuch"),
    _c("inspect {notes}", "notes.txt"),
    _c("inspect {empty}", "empty"),
    _c("inspect {ds}", "ds"),
    _c("inspect", "ARTIFACT: required"),
    _c("inspect {art} --plot x.jpg", "--plot"),
    _c("inspect {art} --plot {notes}", "notes.txt"),
    _c("inspect {art} --plot {png}", "cover.png"),
    _c("inspect {art} --per-cell {notes}", "notes.txt"),
    _c("inspect {art} --per-cell {notes}/cells.csv", "notes.txt"),
    _c("inspect {art} --per-cell {empty}", "empty"),
    _c("inspect {art} --per-cell ''", "--per-cell: an empty value"),
    _c("inspect {art} --json=1", "--json"),
    _c("inspect {art} {ds}", "unexpected extra argument"),
    _c("inspect {art} --map x.jpg", "--map"),
    _c("inspect {art} --map {png}", "cover.png"),
    _c("inspect {art} --map {notes}/map.png", "notes.txt"),
    _c("inspect {art} --run {empty}", "--run"),
    _c("inspect {art} --map m.png --run {empty}", "--run"),
    _c("inspect {art} --map m.png --run nosuch", "--run"),
]

EVAL_SIM = [
    _c("eval-sim {art}", "--holdout"),
    _c("eval-sim nosuch --holdout {ds}", "nosuch"),
    _c("eval-sim {ds} --holdout {ds}", "ds"),
    _c("eval-sim {notes} --policy random", "notes.txt"),
    _c("eval-sim {art} --holdout nosuch", "nosuch"),
    _c("eval-sim {art} --holdout {cp}", "observation"),
    _c("eval-sim {art} --holdout {ds}@99", "99"),
    _c("eval-sim {art} --holdout {notes}", "notes.txt"),
    _c("eval-sim {art} --holdout {ds} --horizon 0", "--horizon"),
    _c("eval-sim {art} --holdout {ds} --horizon abc", "--horizon 'abc'"),
    _c("eval-sim {art} --holdout {ds} --env Pendulum-v1", "--env applies only with --policy"),
    _c("eval-sim {art} --holdout {ds} --episodes 3", "--episodes"),
    _c("eval-sim {art} --holdout {ds} --sim-start recent", "--sim-start"),
    _c("eval-sim {art} --policy random --episodes 0", "--episodes"),
    _c("eval-sim {art} --policy random --episodes abc", "--episodes 'abc'"),
    _c("eval-sim {art} --policy random --env CartPole-v1", "observation space"),
    _c("eval-sim {art} --policy random --env NoSuch-v0", "NoSuch-v0"),
    _c("eval-sim {art} --policy nosuch.zip", "nosuch.zip"),
    _c("eval-sim {art} --policy {notes}", "notes.txt"),
    _c("eval-sim {art} --policy {empty}", "empty"),
    _c("eval-sim {art} --policy random --seed -1", "--seed"),
    _c("eval-sim {art} --policy random --sim-horizon -1", "--sim-horizon"),
    _c("eval-sim {art} --policy random --sim-horizon abc", "--sim-horizon"),
    _c("eval-sim {art} --policy random --sim-lookup bogus", "--sim-lookup"),
    _c("eval-sim {art} --policy random --sim-k 0", "--sim-k"),
    _c("eval-sim {art} --policy random --sim-start bogus", "--sim-start"),
    _c("eval-sim {art} --policy random --horizon-steps 0", "--horizon-steps"),
    _c("eval-sim {art} --policy random --sim-horizon 5 --horizon-steps 5", "--horizon-steps"),
    _c("eval-sim {art} --policy random --vecnormalize nosuch.pkl", "--vecnormalize"),
    _c("eval-sim {art} --policy random --sim-pessimism halt", "--sim-pessimism"),
    _c("eval-sim {art} --policy '' ", "--policy: an empty value"),
]

_T = "train --env Pendulum-v1 --real-budget 200 --out run --schedule real-only"
_TS = f"{_T} --sim {{art}}"
TRAIN = [
    _c("train --real-budget 200 --out run", "--env"),
    _c("train --env NoSuch-v0 --real-budget 200 --out run --schedule real-only", "NoSuch-v0"),
    _c("train --env '' --out run", "--env: an empty value"),
    _c("train --env Pendulum-v1 --real-budget 0 --out run", "--real-budget"),
    _c("train --env Pendulum-v1 --real-budget -5 --out run", "--real-budget"),
    _c("train --env Pendulum-v1 --real-budget abc --out run", "--real-budget 'abc'"),
    _c(f"{_T} --schedule bogus", "--schedule"),
    _c(f"{_T} --schedule real:abc", "--schedule"),
    _c(f"{_T} --schedule real:0", "--schedule"),
    _c(f"{_T} --schedule real:100,sim:100", "--sim"),
    _c(f"{_T} --schedule adaptive:bogus=1", "--schedule"),
    _c(f"{_T} --algo bogus", "--algo"),
    _c(f"{_T} --device bogus", "--device"),
    _c(f"{_T} --device ''", "--device: an empty value"),
    _c(f"{_T} --hp n_steps=-5", "n_steps"),
    _c(f"{_T} --hp bogus", "--hp"),
    _c(f"{_T} --hp =3", "--hp"),
    _c(f"{_T} --hp no_such_hyperparameter=3", "no_such_hyperparameter"),
    _c(f"{_T} --seed -1", "--seed"),
    _c(f"{_T} --seed abc", "--seed 'abc'"),
    _c(f"{_T} --n-envs 0", "--n-envs"),
    _c(f"{_T} --n-envs 3", "--n-envs"),
    _c(f"{_T} --preset bogus", "--preset"),
    _c(f"{_T} --sim nosuch", "nosuch"),
    _c(f"{_T} --sim {{ds}}", "ds"),
    _c(f"{_T} --sim {{notes}}", "notes.txt"),
    _c("train --env CartPole-v1 --real-budget 200 --out run --sim {art}", "observation space"),
    _c(f"{_T} --dataset {{cp}}", "observation space"),
    _c(f"{_T} --dataset {{notes}}", "notes.txt"),
    _c(f"{_T} --dataset {{art}}", "art"),
    _c("train --env Pendulum-v1 --schedule real-only --out {notes}", "notes.txt"),
    _c("train --env Pendulum-v1 --schedule real-only --out {notes}/sub", "notes.txt"),
    _c("train --env Pendulum-v1 --schedule real-only --out {ds}", "ds"),
    _c("train --resume", "--resume"),
    _c("train --resume --out {empty}", "empty"),
    _c("train --resume --out nosuch", "nosuch"),
    _c(f"{_T} --normalizer-update bogus", "--normalizer-update"),
    _c(f"{_T} --refit-growth 0.5", "--refit-growth"),
    _c(f"{_T} --refit-growth abc", "--refit-growth 'abc'"),
    _c(f"{_T} --keep-best bogus", "--keep-best"),
    _c(f"{_T} --keep-best sim", "--keep-best"),
    _c(f"{_T} --bc-top 0", "--bc-top"),
    _c(f"{_T} --bc-top 2", "--bc-top"),
    _c(f"{_T} --bc-epochs 0", "--bc-epochs"),
    _c(f"{_T} --bc-init", "--bc-init"),
    _c(f"{_T} --eval-episodes -1", "--eval-episodes"),
    _c(f"{_T} --eval-every -1", "--eval-every"),
    _c(f"{_T} --well-covered 0", "--well-covered"),
    _c(f"{_T} --utd 2", "--utd"),
    _c(f"{_TS} --sim-horizon -1", "--sim-horizon"),
    _c(f"{_TS} --sim-lookup bogus", "--sim-lookup"),
    _c(f"{_TS} --sim-k abc", "--sim-k"),
    _c(f"{_TS} --algo sac --schedule real:100,sim:100", "--schedule"),
    _c(f"{_TS} --algo sac --rollout-ratio abc", "--rollout-ratio"),
    _c(f"{_TS} --schedule real:100,sim:200 --guard-mode bogus", "--guard-mode"),
    _c(f"{_TS} --schedule real:100,sim:200 --guard-mode rollback --guard-shrink 2", "--guard"),
    _c(
        f"{_TS} --schedule real:100,sim:200 --guard-mode rollback --guard-min-episodes 0", "--guard"
    ),
    _c(f"{_TS} --schedule real:100,sim:200 --guard-margin abc", "--guard-margin"),
    _c(
        f"{_TS} --schedule real:100,sim:200 --guard-mode counterfactual --guard-probe 1",
        "--guard-probe",
    ),
    _c(f"{_T} --normalize=3", "--normalize"),
    _c(f"{_T} --nope", "No such option: --nope"),
]

BENCH = [
    _c("bench nosuch.toml --out sweep", "nosuch.toml"),
    _c("bench {notes} --out sweep", "notes.txt"),
    _c("bench {rand} --out sweep", "rand.toml"),
    _c("bench {empty} --out sweep", "empty"),
    _c("bench g.toml", "--out: required", g__toml=GRID),
    _c("bench g.toml --out sweep --jobs -1", "--jobs '-1'", g__toml=GRID),
    _c("bench g.toml --out sweep --jobs abc", "--jobs 'abc'", g__toml=GRID),
    _c("bench g.toml --out sweep --config nosuch", "--config nosuch", g__toml=GRID),
    _c("bench g.toml --out sweep --seed 9", "--seed 9", g__toml=GRID),
    _c("bench g.toml --out {notes}", "notes.txt", g__toml=GRID),
    _c("bench g.toml --out {notes}/sub", "notes.txt", g__toml=GRID),
    _c("bench g.toml --out nosuch --report-only", "nosuch", g__toml=GRID),
    _c("bench g.toml --out sweep --report-only --config real", "--report-only", g__toml=GRID),
    _c("bench g.toml --out sweep --export sweep --report-only", "--", g__toml=GRID),
    _c("bench g.toml --out ''", "--out: an empty value", g__toml=GRID),
    _c("bench g.toml --out sweep --ray ''", "--ray: an empty value", g__toml=GRID),
    _c("bench g.toml --out sweep --ray-cpus-per-run 2", "only with --ray", g__toml=GRID),
    _c("bench g.toml --out sweep --ray --ray-cpus-per-run 0", "must be > 0", g__toml=GRID),
    _c("bench g.toml --out sweep --ray-cpus-per-run abc --ray", "--ray-cpus-per-run", g__toml=GRID),
    _c(
        "bench g.toml --out sweep --ray --jobs 1 --ray-cpus-per-run 2",
        "more than the local Ray's 1 CPUs",
        g__toml=GRID,
    ),
    _c("bench g.toml --out sweep --ray 127.0.0.1:1", "--out must be an absolute", g__toml=GRID),
    _c("bench g.toml --out sweep --ray --report-only", "--report-only runs none", g__toml=GRID),
    _grid("'seeds'", "seeds = [0, 1]\n", ""),
    _grid("'seeds'", "seeds = [0, 1]", "seeds = []"),
    _grid("'seeds'", "seeds = [0, 1]", 'seeds = ["a"]'),
    _grid("'seeds'", "seeds = [0, 1]", "seeds = [true]"),
    _grid("'seeds'", "seeds = [0, 1]", "seeds = [-1]"),
    _grid("'seeds'", "seeds = [0, 1]", "seeds = [0, 0]"),
    _grid("budgets", "budgets = [100]", "budgets = [-5]"),
    _grid("budgets", "budgets = [100]", 'budgets = "x"'),
    _grid("budgets", "budgets = [100]", "budgets = [1.5]"),
    _grid("budgets", "budgets = [100]", "budgets = [0]"),
    _grid("'name'", 'name = "fuzz"', "name = 3"),
    _grid("seed", "budgets = [100]", "budgets = [100]\nseed = 3"),
    _grid("budget", "budgets = [100]", "budget = [100]"),
    _grid("did you mean envs?", '[envs."Pendulum-v1"]', '[env."Pendulum-v1"]'),
    _grid("NoSuch-v0", '[envs."Pendulum-v1"]', '[envs."NoSuch-v0"]'),
    _grid("real_budget", "real_budget = 200\n", ""),
    _grid("real_budget", "real_budget = 200", "real_budget = 0"),
    _grid("real_budget", "real_budget = 200", 'real_budget = "a"'),
    _grid("initial_steps", "initial_steps = 200", "initial_steps = 0"),
    _grid("initial_steps", "initial_steps = 200", 'initial_steps = "a"'),
    _grid("did you mean initial_steps?", "initial_steps = 200", "initial_step = 200"),
    _grid("did you mean plateau?", "initial_steps = 200", "initial_steps = 200\nplatau = 3"),
    _grid("plateau", "initial_steps = 200", 'initial_steps = 200\nplateau = "x"'),
    _grid(
        "did you mean initial_policy?",
        "initial_steps = 200",
        'initial_steps = 200\ninitial_polcy = "random"',
    ),
    _grid(
        "nosuch.zip", "initial_steps = 200", 'initial_steps = 200\ninitial_policy = "nosuch.zip"'
    ),
    _grid("initial_policy", "initial_steps = 200", "initial_steps = 200\ninitial_policy = 3"),
    _grid("'envs'", '[envs."Pendulum-v1"]\nreal_budget = 200\ninitial_steps = 200\n', ""),
    _grid("did you mean cells?", "cells = 10", "cels = 10"),
    _grid("cells", "cells = 10", "cells = 0"),
    _grid("cells", "cells = 10", 'cells = "many"'),
    _grid("discretizer", "cells = 10", 'cells = 10\ndiscretizer = "bogus"'),
    _grid("compile", "[compile]\ncells = 10", "compile = 3"),
    _grid("did you mean schedule?", 'schedule = "real-only"', 'schedul = "real-only"'),
    _grid("schedule", 'schedule = "real-only"', 'schedule = "bogus"'),
    _grid("schedule", 'schedule = "real:100,sim:200"', 'schedule = "real:0,sim:200"'),
    _grid("algo", 'schedule = "real-only"', 'schedule = "real-only"\nalgo = "bogus"'),
    _grid("preset", 'schedule = "real-only"', 'schedule = "real-only"\npreset = "bogus"'),
    _grid("hp", 'hp = ["n_steps=100", "batch_size=50"]', 'hp = ["n_steps"]'),
    _grid("n_envs", 'schedule = "real-only"', 'schedule = "real-only"\nn_envs = 0'),
    _grid("eval_episodes", 'schedule = "real-only"', 'schedule = "real-only"\neval_episodes = -1'),
    _grid("did you mean sim_horizon?", "sim_horizon = 10", "sim_horzion = 10"),
    _grid("sim_horizon", "sim_horizon = 10", "sim_horizon = -1"),
    _grid(
        "did you mean guard_mode?", "sim_horizon = 10", 'sim_horizon = 10\nguard_mde = "rollback"'
    ),
    _grid("guard_mode", "sim_horizon = 10", 'sim_horizon = 10\nguard_mode = "bogus"'),
    _grid("'seed'", "sim_horizon = 10", "sim_horizon = 10\nseed = 3"),
    _grid("'seeds'", "sim_horizon = 10", "sim_horizon = 10\nseeds = [9]"),
    _grid("configs", "[configs.real]", "[config.real]"),
    _grid("configs.x", "", "", append="\n[configs]\nx = 3\n"),
    _grid("did you mean cells?", "", "", append="\n[configs.rehearse.compile]\ncels = 4\n"),
    _grid("cells", "", "", append="\n[configs.rehearse.compile]\ncells = -4\n"),
    _grid("compile", "sim_horizon = 10", "sim_horizon = 10\ncompile = 3"),
    _grid("not valid TOML", 'name = "fuzz"', 'name = "fuzz'),
    _grid("not valid TOML", 'name = "fuzz"', 'name = "fuzz"\nname = "again"'),
]

RUN = [
    _c("run nosuch --env Pendulum-v1", "nosuch"),
    _c("run {notes} --env Pendulum-v1", "notes.txt"),
    _c("run {empty} --env Pendulum-v1", "empty"),
    _c("run {art} --env Pendulum-v1", "art"),
    _c("run random --env NoSuch-v0", "NoSuch-v0"),
    _c("run random --env nosuchmod:Env", "nosuchmod"),
    _c("run random --env Pendulum-v1 --episodes 0", "--episodes"),
    _c("run random --env Pendulum-v1 --episodes abc", "--episodes 'abc'"),
    _c("run random --env Pendulum-v1 --seed -1", "--seed"),
    _c("run random --env Pendulum-v1 --seed 4294967295", "--seed"),
    _c("run random --env Pendulum-v1 --algo bogus", "--algo 'bogus'"),
    _c("run random --env Pendulum-v1 --record {notes}", "notes.txt"),
    _c("run random --env Pendulum-v1 --record {art}", "art"),
    _c("run random --env Pendulum-v1 --record {ds}@1", "@VERSION"),
    _c("run random --env CartPole-v1 --record {ds}", "observation space"),
    _c("run {notes} --env Pendulum-v1 --algo ppo", "notes.txt"),
    _c("run '' --env Pendulum-v1", "an empty argument"),
    _c("run random", "--env: required"),
    _c("run", "POLICY: required"),
    _c("run random --env Pendulum-v1 --nope", "No such option: --nope"),
]

CASES: list[Case] = [*INGEST, *DATASETS, *COMPILE, *INSPECT, *EVAL_SIM, *TRAIN, *BENCH, *RUN]
