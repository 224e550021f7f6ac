"""A sweep's results: ``results.csv`` (every evaluation), ``runs.csv`` (every run), the
``--json`` object, and the export of a sweep without its data (see :mod:`.bench`)."""

from __future__ import annotations

import csv
import json
import re
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rehearsal_data.train.bench import BenchGrid, Job, plan_jobs
from rehearsal_data.train.run import RunFolder

__all__ = [
    "EXPORTED_RUN_FILES",
    "RESULT_COLUMNS",
    "RUN_COLUMNS",
    "collect_results",
    "export_sweep",
    "finished_runs",
    "run_row",
    "shareable",
    "sweep_summary",
    "write_csv",
]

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


def run_row(job: Job, folder: Path, status: str, summary: dict[str, Any]) -> dict[str, Any]:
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
    write_csv(sweep / "results.csv", RESULT_COLUMNS, rows)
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
            out.append((job, run_row(job, folder, "done", json.loads(summary_path.read_text()))))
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


#: An absolute path into a run folder of a sweep (this one, or the earlier sweep a run was
#: copied from): group 1 is its part from ``runs/`` on.
_RUN_PATH = re.compile(r"""(?<![\w.-])/[^\s"'`]*?/(runs/[^/\s"'`]+/[^/\s"'`]+/seed\d+)""")
#: A step's command line in a run's log: group 1 the interpreter's folder.
_INTERPRETER = re.compile(r"^\$ (\S*/)(python[\d.]*) ", re.MULTILINE)


def shareable(text: str, sweep: Path) -> str:
    """``text`` of an exported file without this machine's paths: a path into a run folder
    becomes relative to the sweep (``runs/ENV/CONFIG/seedK/...``, where the export puts
    it), as does any other absolute path into the sweep; the sweep's own path becomes its
    name, and the interpreter of a logged step its name."""
    root = sweep.resolve()
    text = _RUN_PATH.sub(r"\1", text)
    text = text.replace(f"{root}/", "").replace(str(root), root.name)
    return _INTERPRETER.sub(r"$ \2 ", text)


def _copy_shareable(source: Path, target: Path, sweep: Path) -> None:
    """Copy ``source`` to ``target``, its text made :func:`shareable` (other files as they are)."""
    if source.suffix in (".json", ".log", ".md", ".toml"):
        with open(source, newline="") as fh:  # line ends (and a log's \r) as they are
            text = shareable(fh.read(), sweep)
        with open(target, "w", newline="") as fh:
            fh.write(text)
        shutil.copystat(source, target)
    else:
        shutil.copy2(source, target)


def export_sweep(grid: BenchGrid, sweep: Path, dest: Path) -> dict[str, Any]:
    """Copy a sweep's results, without its data, to ``dest`` (small enough to commit).

    ``dest`` gets the grid, ``results.csv``, ``runs.csv`` (finished runs), the report and
    its plots, and of each finished run :data:`EXPORTED_RUN_FILES` under the same
    ``runs/ENV/CONFIG/seedK/`` paths, their text without this machine's paths
    (:func:`shareable`), so ``rehearsal bench GRID --out COPY_OF_DEST``
    resumes the sweep: finished runs are skipped, the prior data is collected again
    (seeded, so the same), and the runs not finished in the sweep start over.

    Returns:
        ``{"export": dest, "runs": finished runs exported}``.
    """
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("grid.toml", "results.csv", "report.md"):
        if (sweep / name).is_file():
            _copy_shareable(sweep / name, dest / name, sweep)
    if (sweep / "plots").is_dir():
        shutil.copytree(sweep / "plots", dest / "plots", dirs_exist_ok=True)
    rows = []
    for job, row in finished_runs(grid, sweep):
        folder, target = job.folder(sweep), job.folder(dest)
        for rel in EXPORTED_RUN_FILES:
            if (folder / rel).is_file():
                (target / rel).parent.mkdir(parents=True, exist_ok=True)
                _copy_shareable(folder / rel, target / rel, sweep)
        row["run_dir"] = str(Path(row["run_dir"]).relative_to(sweep))
        rows.append(row)
    write_csv(dest / "runs.csv", RUN_COLUMNS, rows)
    return {"export": str(dest), "runs": len(rows)}


def write_csv(path: Path, columns: Iterable[str], rows: list[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)
