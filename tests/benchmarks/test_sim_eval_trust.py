"""``benchmarks/sim_eval_trust.py``: rank correlation and the sim-kept policy, from metrics.csv."""

from __future__ import annotations

from pathlib import Path

import pytest

from rehearsal_data.train.run import RunFolder
from tests.benchmarks.scripts import load_script


@pytest.fixture(scope="module")
def trust():
    return load_script("sim_eval_trust")


def _run(root: Path, grid: str, config: str, seed: int, evals: list[tuple[float, float]]) -> None:
    folder = RunFolder(root / grid / "runs" / "Pendulum-v1" / config / f"seed{seed}" / "run")
    folder.path.mkdir(parents=True)
    for i, (real, sim) in enumerate(evals):
        folder.append_metrics(
            {"phase": i, "kind": "eval", "real_steps": 100 * i, "eval_return": real,
             "sim_eval_return": sim}
        )  # fmt: skip
        folder.append_metrics({"phase": i, "kind": "real", "real_steps": 100 * (i + 1)})


def test_rank_correlation_and_the_real_return_of_the_sim_kept_policy(trust, tmp_path) -> None:
    # The simulator ranks the first run's policies exactly, the second's backwards.
    _run(tmp_path, "g", "good", 0, [(-900, -800), (-500, -400), (-200, -100)])
    _run(tmp_path, "g", "bad", 0, [(-900, -100), (-500, -400), (-200, -800)])
    _run(tmp_path, "copy", "good", 0, [(-900, -800), (-500, -400), (-200, -100)])  # same run
    runs = trust.runs_of([tmp_path / "copy", tmp_path / "g"])
    assert [(g, c) for g, _, c, _, _ in runs] == [("copy", "good"), ("g", "bad")]
    by_config = {t.config: t for t in (trust.run_trust(*r) for r in runs)}
    good, bad = by_config["good"], by_config["bad"]
    assert good.spearman == pytest.approx(1.0) and bad.spearman == pytest.approx(-1.0)
    assert (good.kept, good.best, good.share) == (-200, -200, 1.0)
    assert (bad.kept, bad.best, bad.share) == (-900, -200, 0.0)  # the worst policy kept
    (row,) = trust.env_table([good, bad], tolerance=0.1)
    assert row["env"] == "Pendulum-v1" and row["runs"] == 2 and row["evaluations"] == 6
    assert row["spearman_median"] == pytest.approx(0.0)
    assert row["kept_mean"] == -550 and row["best_mean"] == -200
    assert (row["within_tolerance"], row["with_range"]) == (1, 2)


def test_a_run_without_simulated_evaluations_is_left_out(trust, tmp_path) -> None:
    folder = RunFolder(tmp_path / "g" / "runs" / "Pendulum-v1" / "real" / "seed0" / "run")
    folder.path.mkdir(parents=True)
    folder.append_metrics({"phase": 0, "kind": "eval", "real_steps": 0, "eval_return": -900})
    (spec,) = trust.runs_of([tmp_path / "g"])
    assert trust.run_trust(*spec) is None
