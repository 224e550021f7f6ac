"""``rehearsal train``: rehearse in a simulator between short real sessions (one library call)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from cli._common import ENV_FORMS, JsonFlag, emit_json, handle_errors
from cli._options import Given, with_options
from cli._progress import train_progress
from rehearsal_data.errors import InputError
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.train.guard import GuardConfig
from rehearsal_data.train.rollout_options import RolloutConfig
from rehearsal_data.train.run import RunFolder

__all__ = ["register"]

_SIM = "Simulator options (recorded in config.json)"
_ROLLOUT = "Off-policy rehearsal: SAC/TD3 with --sim (recorded in config.json)"
_GUARD = "Do no harm: judge each rehearsal by the real episodes after it (recorded in config.json)"
_ALGO = "Algorithm"
_EVAL = "Evaluation"


def _flag_of(field: str) -> str:
    """A TrainConfig field's flag: ``real_budget`` → ``--real-budget``."""
    return {"hyperparams": "--hp", "rollouts": "--rollout-*", "guard": "--guard-mode"}.get(
        field, "--" + field.replace("_", "-")
    )


def _named_by_flags(fn: Any) -> Any:
    """Re-raise the library's messages, which name TrainConfig fields in backticks
    (```real_budget``: ...``), with the flags a user typed (``--real-budget: ...``)."""
    import functools
    import re

    from rehearsal_data.train.config import TrainConfig

    fields = {f for f in TrainConfig.__dataclass_fields__}

    def as_flags(text: str) -> str:
        return re.sub(
            r"`([a-z_]+)`",
            lambda m: _flag_of(m.group(1)) if m.group(1) in fields else m.group(0),
            text,
        )

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            if "`" not in str(exc):
                raise
            raise InputError(as_flags(str(exc))) from None

    return wrapper


@handle_errors
@_named_by_flags
@with_options(SimEnvConfig, "sim", into="sim_options", defaults=SIM_PRESETS["default"], panel=_SIM)
@with_options(RolloutConfig, "rollout", into="rollout_options", panel=_ROLLOUT)
@with_options(GuardConfig, "guard", into="guard_options", panel=_GUARD)
def train_command(
    sim: Annotated[
        str | None, typer.Option("--sim", help="The artifact to rehearse in (from compile-sim).")
    ] = None,
    env: Annotated[
        str | None,
        typer.Option(
            "--env",
            metavar="ENV",
            help=f"The real env: {ENV_FORMS} [default: the env the --sim "
            "artifact's, else the --dataset's, data came from].",
        ),
    ] = None,
    algo: Annotated[
        str | None,
        typer.Option(
            help="auto (the default: sac on a --sim artifact with Box actions, else ppo), "
            "ppo, a2c, sac or td3. With --sim, PPO and A2C rehearse in simulated phases; "
            "SAC and TD3 learn from real data, or with --rollout-ratio > 0 also from "
            "branched rollouts, whose simulator defaults differ from those shown: "
            "--sim-combine linear --sim-k 32 --sim-terminate tree.",
            rich_help_panel=_ALGO,
        ),
    ] = None,
    real_budget: Annotated[
        int | None, typer.Option(help="Real transitions to spend, exactly [default: 100000].")
    ] = None,
    schedule: Annotated[
        str | None,
        typer.Option(
            help="real:2048,sim:8192 (default), real-only[:N], or adaptive[:key=value,...]."
        ),
    ] = None,
    dataset: Annotated[
        str | None,
        typer.Option(help="Where real transitions are recorded [default: the artifact's dataset]."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="The run folder [default: runs/train-ENV-seedS].")
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the run in --out from its last checkpoint.")
    ] = False,
    seed: Annotated[int, typer.Option(help="Seeds the algorithm, the envs and the simulator.")] = 0,
    preset: Annotated[
        str | None,
        typer.Option(
            help="paper-a2c or zoo-ppo-hopper; explicit flags win.", rich_help_panel=_ALGO
        ),
    ] = None,
    n_envs: Annotated[
        int | None,
        typer.Option(help="Parallel envs (real and sim) [default: 1].", rich_help_panel=_ALGO),
    ] = None,
    hp: Annotated[
        list[str] | None,
        typer.Option(
            "--hp",
            help="SB3 hyperparameter KEY=VALUE (JSON value), repeatable.",
            rich_help_panel=_ALGO,
        ),
    ] = None,
    device: Annotated[str, typer.Option(help="torch device.", rich_help_panel=_ALGO)] = "cpu",
    normalize: Annotated[
        bool | None,
        typer.Option(
            "--normalize/--no-normalize", help="Shared obs/reward normalizer [default: on]."
        ),
    ] = None,
    normalize_reward: Annotated[
        bool | None, typer.Option("--normalize-reward/--no-normalize-reward")
    ] = None,
    normalizer_update: Annotated[str | None, typer.Option(help="real (default) or both.")] = None,
    normalizer_init: Annotated[
        bool | None,
        typer.Option(
            "--normalizer-init/--no-normalizer-init", help="Start stats from the artifact."
        ),
    ] = None,
    utd: Annotated[
        int | None,
        typer.Option(
            help="SAC/TD3: gradient steps per real step (train_freq=1) [SB3's: 1].",
            rich_help_panel=_ALGO,
        ),
    ] = None,
    rollout_options: Given = Given(),  # the --rollout-* options, one per RolloutConfig field
    guard_options: Given = Given(),  # the --guard-* options, one per GuardConfig field
    sim_options: Given = Given(),  # the --sim-* options, one per SimEnvConfig field
    recompile: Annotated[
        bool | None,
        typer.Option(
            "--recompile/--no-recompile", help="Recompile after each real phase [default: on]."
        ),
    ] = None,
    refit_growth: Annotated[
        float | None,
        typer.Option(
            help="Refit the cells at a recompile once the data has grown this many times "
            "since they were fitted [0: never].",
        ),
    ] = None,
    eval_episodes: Annotated[
        int | None,
        typer.Option(
            help="Deterministic real episodes per evaluation; real evaluation is opt-in "
            "with --sim [0 with --sim, 10 without].",
            rich_help_panel=_EVAL,
        ),
    ] = None,
    eval_budget: Annotated[
        int | None,
        typer.Option(
            help="Real evaluation steps the run may spend, apart from --real-budget; "
            "evaluation stops at it [--real-budget when evaluating for real].",
            rich_help_panel=_EVAL,
        ),
    ] = None,
    separate_eval_env: Annotated[
        bool | None,
        typer.Option(
            "--separate-eval-env/--no-separate-eval-env",
            help="Open a fresh real env per evaluation instead of evaluating on the run's "
            "own between phases [off].",
            rich_help_panel=_EVAL,
        ),
    ] = None,
    eval_every: Annotated[
        int | None,
        typer.Option(
            help="Min real steps between evaluations (0: every cycle).", rich_help_panel=_EVAL
        ),
    ] = None,
    sim_eval_episodes: Annotated[
        int | None,
        typer.Option(
            help="Simulated episodes per evaluation (they pick --keep-best sim) [5].",
            rich_help_panel=_EVAL,
        ),
    ] = None,
    sim_eval_lookup: Annotated[
        str | None,
        typer.Option(
            help="How those simulated episodes answer a step: same (as training), or as a "
            "simulator preset's model (its lookup, next-obs rule, k, combine, termination): "
            "paper, default, offpolicy [same].",
            rich_help_panel=_EVAL,
        ),
    ] = None,
    keep_best: Annotated[
        str | None,
        typer.Option(
            help="Keep the best evaluated policy in RUN_DIR/best, picked by: sim (its "
            "simulated return; costs no real trial), real, auto (real if the run "
            "evaluates for real, else sim), off [auto].",
            rich_help_panel=_EVAL,
        ),
    ] = None,
    well_covered: Annotated[
        int | None,
        typer.Option(help="Distinct actions a well-covered cell holds [4].", rich_help_panel=_EVAL),
    ] = None,
    bc_init: Annotated[
        bool | None,
        typer.Option("--bc-init/--no-bc-init", help="Behaviour-clone on the dataset first."),
    ] = None,
    bc_top: Annotated[
        float | None, typer.Option(help="BC on the best-returning fraction of episodes.")
    ] = None,
    bc_epochs: Annotated[int | None, typer.Option(help="BC passes over the data [10].")] = None,
    json_output: JsonFlag = False,
) -> None:
    """Train a policy on --env, rehearsing in --sim between real phases; every real step is recorded."""
    from rehearsal_data.train.config import OFF_POLICY, TrainConfig
    from rehearsal_data.train.envs import recorded_env_id
    from rehearsal_data.train.presets import parse_hyperparams, resolve_config
    from rehearsal_data.train.trainer import Trainer

    if resume:
        if out is None:
            raise InputError("--resume: give the run folder with --out RUN_DIR")
        config = TrainConfig.load(out / "config.json")
        print(
            f"note: resuming {out}; its config.json is used, other flags are ignored",
            file=sys.stderr,
        )
    else:
        if env is None:
            recorded = recorded_env_id(sim, dataset)
            if recorded is None:
                raise InputError(
                    "--env: required (neither --sim nor --dataset names the env its data "
                    "came from), e.g. --env Hopper-v5"
                )
            env, where = recorded
            print(f"note: --env {env}, the env {where} was made from", file=sys.stderr)
        config = resolve_config(
            preset,
            hp=parse_hyperparams(hp, name="--hp"),
            env_id=env, sim=sim, algo=algo, real_budget=real_budget, schedule=schedule, dataset=dataset,
            out=str(out or Path("runs") / f"train-{env.replace('/', '_').replace(':', '_')}-seed{seed}"), seed=seed,
            n_envs=n_envs, device=device, normalize=normalize, normalize_reward=normalize_reward,
            normalizer_update=normalizer_update, normalizer_init=normalizer_init,
            sim_options=sim_options.values, rollouts=rollout_options.values or None, guard=guard_options.values or None, utd=utd,
            recompile=recompile, refit_growth=refit_growth, eval_episodes=eval_episodes, eval_budget=eval_budget,
            separate_eval_env=separate_eval_env, eval_every=eval_every,
            sim_eval_episodes=sim_eval_episodes, sim_eval_lookup=sim_eval_lookup, keep_best=keep_best, well_covered=well_covered,
            bc_init=bc_init, bc_top=bc_top,
            bc_epochs=bc_epochs,
        )  # fmt: skip
    notes: list[str] = []
    if not resume and algo in (None, "auto") and preset is None and sim is not None:
        how = (
            "the default on Box actions: it learns from real data and the simulator "
            "evaluates it (--rollout-ratio 0.5 rehearses through rollouts)"
            if config.algo in OFF_POLICY and not config.rehearses_off_policy
            else "the default here"
        )
        notes.append(f"note: --algo {config.algo}, {how}")

    def log(line: str) -> None:
        # The note comes with the run's first line, so bad input stays a one-line refusal.
        while notes:
            print(notes.pop(0), file=sys.stderr)
        print(line, file=sys.stderr)

    trainer = Trainer(config, resume=resume, log=log)
    with train_progress(config.real_budget) as display:
        trainer.on_real_steps = display.real_steps
        trainer.on_sim_steps = display.sim_steps
        summary = trainer.run()
    if json_output:
        emit_json(summary)
        return
    _print_summary(summary, config)


def _print_summary(s: dict[str, Any], config: Any) -> None:
    ev = s["eval"]
    ret = (
        "n/a"
        if ev.get("mean_return") is None
        else f"{ev['mean_return']:.1f} ± {ev['std_return']:.1f}"
    )
    velocity = (
        f", mean forward velocity {ev['mean_velocity']:.3f}"
        if ev.get("mean_velocity") is not None
        else ""
    )
    cost, sim_cost = s["real_cost"], s["sim_cost"]
    sim_ev = s.get("sim_eval")
    final = (
        f"final evaluation on {config.env_name}: return {ret} over {ev.get('episodes', 0)} "
        f"deterministic episodes{velocity}"
        if ev.get("episodes")
        else f"final evaluation on {config.env_name}: none on the real system (--eval-episodes 0)"
    )
    if sim_ev:
        final += (
            f"; in the simulator {sim_ev['mean_return']:.1f} over {sim_ev['episodes']} episodes"
        )
    lines = [
        f"run {s['run_dir']}: {s['phases']} phases",
        f"real steps {cost['total_steps']}: {cost['train_steps']} training (recorded; budget "
        f"{cost['train_budget']}), {cost['eval_steps']} evaluation (budget {cost['eval_budget']})",
        f"simulated steps {sim_cost['train_steps'] + sim_cost['eval_steps']}: "
        f"{sim_cost['train_steps']} training, {sim_cost['eval_steps']} evaluation",
        final,
        f"dataset    {s['dataset']} (now at version {s['dataset_version']})",
    ]
    lines += _eval_table(RunFolder(Path(s["run_dir"])).read_metrics())
    if s.get("best"):
        b = s["best"]
        scores = [
            f"return {b['eval_return']:.1f}" if b.get("eval_return") is not None else "",
            f"in the sim {b['sim_eval_return']:.1f}"
            if b.get("sim_eval_return") is not None
            else "",
        ]
        lines.append(
            f"best       {b['path']}: evaluated at {b['real_steps']} real steps, "
            f"{', '.join(x for x in scores if x)} (picked by the {b['by']} evaluation)"
        )
    if s["artifact_id"]:
        lines.append(
            f"simulator  {s['artifact_path']} ({s['artifacts_compiled']} recompiled; started from "
            f"{s['initial_artifact_id'][:12]})"
        )
    lines += [
        f"metrics    {s['metrics']}   learning curve {s['learning_curve']}",
        f"tensorboard --logdir {Path(s['run_dir']) / 'tb'}",
        "next:",
        f"  rehearsal datasets show {s['dataset']}",
    ]
    if s["artifact_id"]:
        lines.append(f"  rehearsal inspect {s['artifact_path']}")
    lines.append(
        f"  rehearsal train --env {config.env_name} --schedule real-only --real-budget {s['real_steps']} "
        f"--out {s['run_dir']}-real-only   # the same budget without rehearsal"
    )
    print("\n".join(lines))


def _eval_table(metrics: list[dict[str, str]]) -> list[str]:
    """The run's evaluations, one line each (real steps, return, velocity, the simulator's)."""
    rows = [r for r in metrics if r["kind"] == "eval"]
    if not rows:
        return []
    out = [
        "evaluations (deterministic; return on the real env, - where not evaluated for real):",
        "  real steps  sim steps     return   velocity  in the sim",
    ]
    for r in rows:
        ret = f"{float(r['eval_return']):10.1f}" if r["eval_return"] else "         -"
        velocity = f"{float(r['eval_velocity']):9.3f}" if r["eval_velocity"] else "        -"
        sim = f"{float(r['sim_eval_return']):10.1f}" if r["sim_eval_return"] else "         -"
        out.append(
            f"  {int(r['real_steps']):10d} {int(r['sim_steps']):10d} {ret}  {velocity}  {sim}"
        )
    return out


def register(app: typer.Typer) -> None:
    """Add ``train`` to the main app."""
    app.command("train")(train_command)
