"""``rehearsal eval-sim ARTIFACT``: fidelity on held-out data, and whether a policy
exploits the simulator (one library call, :func:`rehearsal_data.sim.eval_sim.eval_sim_report`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from cli._common import ENV_FORMS, JsonFlag, check_artifact, emit_json, handle_errors, stdout
from cli._options import Given, with_options
from rehearsal_data.errors import InputError
from rehearsal_data.sim.eval_sim import UNTRAINED
from rehearsal_data.sim.options import SimEnvConfig

__all__ = ["eval_sim_command", "register"]

#: The options the fidelity figures (--holdout) do not use.
_POLICY_ONLY = ("start", "recent_n", "horizon", "time_limit")
#: eval-sim's names of these options before they were the --sim-* ones (still accepted).
_OLD_FLAGS = {
    "lookup": "--lookup",
    "next_obs": "--next-obs",
    "k": "--k",
    "uncertainty_weights": "--uncertainty-weights",
    "start": "--start",
    "horizon": "--horizon-steps",
}


@handle_errors
@with_options(
    SimEnvConfig,
    "sim",
    into="sim_options",
    defaults=UNTRAINED,
    default_note="the model a --policy run judged its policies in, else",
    panel="Simulator options",
    exclude=(
        "pessimism",
        "penalty_coef",
        "halt_threshold",
        "halt_reward",
    ),  # u is measured, not acted on
    aliases=_OLD_FLAGS,
)
def eval_sim_command(
    artifact: Annotated[
        Path, typer.Argument(help="An artifact directory made by 'rehearsal compile-sim'.")
    ],
    holdout: Annotated[
        str | None,
        typer.Option(
            "--holdout",
            metavar="PATH[@VERSION]",
            help="Held-out real transitions (a dataset): one-step and open-loop fidelity.",
        ),
    ] = None,
    policy: Annotated[
        str | None,
        typer.Option(
            "--policy",
            metavar="random|MODEL.zip|RUN_DIR",
            help="A policy to run in the simulator (as for 'ingest --policy'; a model acts "
            "deterministically, with its normalizer): returns and the uncertainty u it sees.",
        ),
    ] = None,
    env: Annotated[
        str | None,
        typer.Option(
            "--env",
            metavar="ENV",
            help="--policy: also run it in this real env (the artifact's spaces) and report "
            f"the u the simulator would assign to each real step. ENV is {ENV_FORMS}.",
        ),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes", metavar="N", help="--policy: episodes in each env. [default: 5]"
        ),
    ] = None,
    algo: Annotated[
        str | None,
        typer.Option(
            "--algo", help="--policy: the model's SB3 class (default: read from the zip)."
        ),
    ] = None,
    vecnormalize: Annotated[
        Path | None,
        typer.Option(
            "--vecnormalize",
            metavar="PATH",
            help="--policy: an SB3 VecNormalize pickle the model was trained with "
            "(unpickled: only a file you trust).",
        ),
    ] = None,
    json_out: JsonFlag = False,
    horizon: Annotated[
        int, typer.Option("--horizon", help="--holdout: longest open-loop horizon, in steps.")
    ] = 100,
    sim_options: Given = Given(),  # the --sim-* options, one per SimEnvConfig field
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            help="Seed of the draws among tied transitions; --policy: episode i is reset "
            "with seed + i.",
        ),
    ] = 0,
) -> None:
    """How faithful a simulator is: on held-out real transitions (--holdout), each figure
    beside a trivial baseline, and for a policy (--policy) in the simulator and the real env."""
    if holdout is None and policy is None:
        raise InputError("eval-sim: expected --holdout PATH[@VERSION] and/or --policy POLICY")
    if policy is None:
        only_policy = [("--env", env), ("--episodes", episodes), ("--algo", algo),
                       ("--vecnormalize", vecnormalize)]  # fmt: skip
        only_policy += [
            (sim_options.flags[f], sim_options.values[f])
            for f in _POLICY_ONLY
            if f in sim_options.flags
        ]
        for flag, value in only_policy:
            if value is not None:
                raise InputError(f"{flag} applies only with --policy")
    if horizon < 1:
        raise InputError(f"--horizon: expected an integer >= 1, got {horizon}")
    if seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, got {seed}")
    if episodes is not None and episodes < 1:
        raise InputError(f"--episodes: expected an integer >= 1, got {episodes}")
    if sim_options.flags.get("horizon") == "--horizon-steps":
        steps = str(sim_options.values["horizon"])  # the old name took H >= 1 only
        if not (steps.isdigit() and int(steps) >= 1):
            raise InputError(f"--horizon-steps: expected an integer >= 1, got {steps}")
    from rehearsal_data.sim.eval_sim import eval_sim_report, measured_options
    from rehearsal_data.train.run import judged_sim_options

    trained = judged_sim_options(policy) if policy is not None else None
    config = measured_options(trained, sim_options.values)
    check_artifact(artifact)
    report = eval_sim_report(
        artifact,
        holdout=holdout,
        horizon=horizon,
        policy=policy,
        env_id=env,
        episodes=episodes,
        config=config,
        seed=seed,
        algo=algo,
        vecnormalize=None if vecnormalize is None else str(vecnormalize),
    )
    if json_out:
        emit_json(report)
        return
    if holdout is not None:
        _print_fidelity(report)
    if policy is not None:
        _print_policy(report["policy"])


def _combined(opts: dict[str, Any]) -> str:
    """How the lookup's k nearest are combined, when they are (``", linear fit of 32"``)."""
    if opts.get("combine", "draw") == "draw":
        return f", drawn among {opts['k']}" if opts["k"] > 1 else ""
    return f", {'weighted mean' if opts['combine'] == 'weighted' else 'linear fit'} of {opts['k']}"


def _print_fidelity(report: dict[str, Any]) -> None:
    one, opts = report["one_step"], report["options"]
    stdout.print(
        f"artifact {report['artifact_id']} ({opts['lookup']} lookup{_combined(opts)}, "
        f"{opts['next_obs']} next obs) "
        f"on {report['holdout']['path']}@{report['holdout']['version']}: "
        f"{one['transitions']} of {report['holdout']['transitions']} held-out transitions in covered cells "
        f"({100 * one['covered_share']:.1f}%)"
        + (
            f"; only transitions added after version {report['holdout']['after_version']}, "
            "which the artifact was compiled from"
            if report["holdout"]["after_version"] is not None
            else ""
        )
    )
    table = Table(title="one step")
    for col in ("figure", "simulator", "baseline", "baseline is"):
        table.add_column(col)
    for key, label in (
        ("next_obs_error", "next-obs error (scaled L2)"),
        ("reward_mae", "reward error (MAE)"),
        ("termination_agreement", "termination agreement"),
        ("action_distance", "nearest-action distance"),
    ):
        if key in one:
            fig = one[key]
            table.add_row(label, _num(fig["sim"]), _num(fig["baseline"]), fig["baseline_name"])
    stdout.print(table)
    ends = one.get("terminations")
    if ends and ends["real"]:
        stdout.print(
            f"terminations: the simulator ended {_num(100 * ends['caught'])}% of the "
            f"{ends['real']} held-out steps that ended their episode, and "
            f"{_num(100 * ends['false_alarms'])}% of the others"
        )
    if "uncertainty" in one:
        unc = one["uncertainty"]
        ranks = Table(
            title=f"does u rank the errors? (u median {_num(unc['u']['median'])}, 90th "
            f"percentile {_num(unc['u']['p90'])}; weights {unc['weights']})"
        )
        for col in ("figure", "Spearman with next-obs error", "with reward error"):
            ranks.add_column(col)
        for name, rho in unc["rank_correlation"].items():
            ranks.add_row(
                name.replace("_", " "), _num(rho["next_obs_error"]), _num(rho["reward_error"])
            )
        stdout.print(ranks)
    loop = Table(title=f"open loop ({report['open_loop']['episodes']} episodes)")
    for col in (
        "h",
        "episodes",
        "sim running",
        "obs error",
        "baseline",
        "return error",
        "baseline",
    ):
        loop.add_column(col)
    for row in report["open_loop"]["horizons"]:
        loop.add_row(
            str(row["h"]),
            str(row["episodes"]),
            f"{100 * row['sim_running']:.0f}%",
            _num(row["obs_error"]["sim"]),
            _num(row["obs_error"]["baseline"]),
            _num(row["return_error"]["sim"]),
            _num(row["return_error"]["baseline"]),
        )
    stdout.print(loop)


def _print_policy(p: dict[str, Any]) -> None:
    parts = [("simulator", p["sim"])] + ([("real", p["real"])] if p["real"] is not None else [])
    stdout.print(
        f"policy {p['source'].get('policy', '?')}: {p['episodes']} episodes each of at most "
        f"{p['max_steps']} steps, simulated from {p['start']} with the {p['lookup']} lookup"
        + (f", real in {p['env_id']}" if p["env_id"] else "")
        + f"; episode i reset with seed {p['seed']} + i",
        soft_wrap=True,
    )
    table = Table(title="policy in the simulator" + (" and the real env" if p["real"] else ""))
    table.add_column("figure")
    for name, _ in parts:
        table.add_column(name)

    def row(label: str, get: Any) -> None:
        table.add_row(label, *(get(part) for _, part in parts))

    row("return mean (min / max)", lambda s: _spread(s["return"]))
    row("length mean (min / max)", lambda s: _spread(s["length"]))
    row("u median", lambda s: _u(s, "median"))
    row("u 90th percentile", lambda s: _u(s, "p90"))
    row("u 99th percentile", lambda s: _u(s, "p99"))
    row("u max", lambda s: _u(s, "max"))
    for tau in p["thresholds"]:
        key = f"{tau:g}"
        row(
            f"u > {key}: steps (episodes)",
            lambda s, key=key: (
                "-"
                if s["above"][key] is None
                else f"{100 * s['above'][key]:.1f}% ({100 * s['episodes_above'][key]:.0f}%)"
            ),
        )
    row("mean action distance", lambda s: _num(s["action_distance"]["mean"]))
    row(
        "stitch distance median / p90",
        lambda s: f"{_num(s['stitch_distance']['median'])} / {_num(s['stitch_distance']['p90'])}",
    )
    if p["real"] is not None:
        row("uncovered steps (no u)", lambda s: str(s["uncovered_steps"]))
    row("episode ends", lambda s: ", ".join(f"{r} {n}" for r, n in s["end_reasons"].items()))
    stdout.print(table)
    stdout.print(p["verdict"], soft_wrap=True)


def _spread(stats: dict[str, Any]) -> str:
    return f"{_num(stats['mean'])} ({_num(stats['min'])} / {_num(stats['max'])})"


def _u(summary: dict[str, Any], key: str) -> str:
    u = summary["uncertainty"]
    return "-" if u is None else f"{u[key]:.3f}"


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def register(app: typer.Typer) -> None:
    """Add ``eval-sim`` to the main app."""
    app.command("eval-sim")(eval_sim_command)
