"""``rehearsal bench``: run a grid of training runs and report returns with CIs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli._common import JsonFlag, check_folder, emit_json, fail, handle_errors, progress, stderr

#: Options whose value may be left out, and what they then take: ``--ray`` alone is
#: ``--ray local`` (a local Ray for the sweep; Ray's own name for it). Filled in by
#: :mod:`cli.main` before parsing, as typer has no options with an optional value.
OPTIONAL_VALUES = {"--ray": "local"}


def register(app: typer.Typer) -> None:
    """Add ``bench`` to the main app."""
    app.command("bench")(bench)


@handle_errors
def bench(
    grid: Annotated[
        Path,
        typer.Argument(help="The grid file (TOML): envs, seeds, configs; see benchmarks/grids/."),
    ],
    out: Annotated[
        Path, typer.Option("--out", help="The sweep folder; an existing one is resumed.")
    ],
    jobs: Annotated[
        int,
        typer.Option(
            "--jobs",
            min=0,
            help="Runs at once (0: one per core); with --ray, the local Ray's CPUs.",
        ),
    ] = 0,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            metavar="[ADDRESS]",
            help="Run each run as a Ray task (needs the extra: pip install "
            '"rehearsal\\[ray]"): alone, on a local Ray started for the sweep; with '
            "ADDRESS (HOST:PORT or auto), on that cluster, whose nodes all mount --out "
            "(an absolute path on a shared filesystem).",
        ),
    ] = None,
    ray_cpus_per_run: Annotated[
        float | None,
        typer.Option(
            "--ray-cpus-per-run", help="With --ray: the CPUs each run's task asks for (1)."
        ),
    ] = None,
    configs: Annotated[
        list[str] | None,
        typer.Option(
            "--config",
            help="Run only this config of the grid (repeat for several); the report "
            "still covers every finished run.",
        ),
    ] = None,
    seeds: Annotated[
        list[int] | None,
        typer.Option("--seed", help="Run only this seed of the grid (repeat for several)."),
    ] = None,
    envs: Annotated[
        list[str] | None,
        typer.Option("--env", help="Run only this env of the grid (repeat for several)."),
    ] = None,
    report_only: Annotated[
        bool,
        typer.Option("--report-only", help="Only rebuild the report from the runs done so far."),
    ] = False,
    export: Annotated[
        Path | None,
        typer.Option(
            "--export",
            help="Also copy the results without the data (report, CSVs, each finished "
            "run's summary, config and metrics) to this folder; a copy of it resumes.",
        ),
    ] = None,
    json_out: JsonFlag = False,
) -> None:
    """Run every (env, config, seed) of GRID not finished yet, then write the report.

    Each run is one `rehearsal train` process; finished runs are skipped and killed
    ones resumed, so the same command picks a sweep up where it stopped. With --ray
    each run is a Ray task, with the same results.
    """
    from rehearsal_data.train.bench import load_grid, plan_jobs
    from rehearsal_data.train.report import write_report
    from rehearsal_data.train.results import collect_results, export_sweep, sweep_summary
    from rehearsal_data.train.sweep import Backend, LocalPool, check_continues, run_grid

    check_folder("--out", out)
    backend: Backend = LocalPool(jobs or None)
    if ray is not None:
        from rehearsal_data.train.sweep_ray import RayBackend, shared_sweep

        if report_only:
            raise fail("--ray runs the grid's runs; --report-only runs none")
        backend = RayBackend(
            address=ray,
            num_cpus=jobs or None,
            cpus_per_run=1.0 if ray_cpus_per_run is None else ray_cpus_per_run,
        )
        shared_sweep(out, ray)
        backend.check()
    elif ray_cpus_per_run is not None:
        raise fail("--ray-cpus-per-run: only with --ray")
    if export is not None:
        check_folder("--export", export)
        if export.resolve() == out.resolve():
            raise fail(f"--export {export}: must differ from --out")
    spec = load_grid(grid)
    rows: list[dict] = []
    if report_only:
        if configs or seeds or envs:
            raise fail("--config, --seed and --env choose runs to run; --report-only runs none")
        if not out.is_dir():
            raise fail(f"--out {out}: no sweep folder there")
        # A report under this grid's config names must be of runs it would run as they ran.
        check_continues(spec, out)
        collect_results(spec, out)
    else:
        total = len(plan_jobs(spec, configs, seeds, envs))
        out.mkdir(parents=True, exist_ok=True)  # a folder that cannot be made: before any run
        with progress(f"bench {spec.name}", total) as advance:

            def done(row: dict) -> None:
                advance(1)
                final = row["final_return"]
                shown = f"{final:.1f}" if isinstance(final, int | float) else "–"
                stderr.print(
                    f"{row['status']}: {row['env']} {row['config']} seed {row['seed']} → {shown}"
                )

            rows = run_grid(
                spec, out, backend=backend, on_done=done, configs=configs, seeds=seeds, envs=envs
            )
    report = write_report(spec, out)
    if export is not None:
        report.update(export_sweep(spec, out, export))
    summary = sweep_summary(spec, out, rows, report)
    if json_out:
        emit_json(summary)
    else:
        print(Path(report["report"]).read_text())
    if summary["failed"]:
        raise typer.Exit(1)
