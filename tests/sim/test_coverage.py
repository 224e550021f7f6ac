"""Coverage per cell: exact on the line world, the artifact's arrays agree, CSV and PNG."""

from __future__ import annotations

import csv

import numpy as np

from rehearsal_data.sim.coverage import (
    cell_coverage,
    coverage_report,
    plot_coverage,
    write_per_cell_csv,
)
from rehearsal_data.sim.tables import SimTables
from tests.sim.simenv_helpers import compiled, line_tables

# Cell 0: one action; cell 1: obs 0.8 and 1.2, actions +1, -1, -1 (two distinct);
# cell 2: one row into cell 3 (which has no rows: a dead end); cell 4: a terminal row.
DATA = [
    (0.0, 1.0, 1.0, 1.0, False, 0, 0),
    (0.8, 1.0, 2.0, 2.0, False, 0, 1),
    (1.2, -1.0, 4.0, 0.0, False, 1, 0),
    (1.2, -1.0, 6.0, 0.0, False, 1, 1),
    (2.0, 1.0, 0.0, 3.0, False, 2, 0),
    (4.0, 0.5, 9.0, 4.0, True, 3, 0),
]


def test_per_cell_figures_are_exact() -> None:
    cov = cell_coverage(line_tables(DATA))
    assert cov.transitions.tolist() == [1, 3, 1, 0, 1]
    assert cov.distinct_actions.tolist() == [1, 2, 1, 0, 1]
    assert cov.dead_ends.tolist() == [0, 0, 1, 0, 0]
    np.testing.assert_allclose(cov.mean_reward, [1.0, 4.0, 0.0, np.nan, 9.0])
    np.testing.assert_allclose(cov.terminal_share, [0.0, 0.0, 0.0, np.nan, 1.0])
    # Cell 1's mean is 3.2/3; its farthest observation is 0.8.
    np.testing.assert_allclose(cov.radius, [0.0, 3.2 / 3 - 0.8, 0.0, np.nan, 0.0])
    assert cov.reached.tolist() == [True, True, True, True, True]


def test_report_shares_and_counts() -> None:
    report = coverage_report(line_tables(DATA))
    assert report["cells"] == 5 and report["transitions"] == 6
    cov = report["coverage"]
    assert cov["cells_with_at_least"] == {"1": 0.8, "2": 0.2, "3": 0.0, "4": 0.0}
    assert cov["empty_cells"] == 1 and cov["dead_end_cells"] == 1
    assert cov["dead_end_transitions"] == 1
    assert cov["terminal_transitions"] == 1 and cov["terminal_cells"] == 1
    assert cov["transitions_per_cell"]["max"] == 3


def test_csv_one_row_per_cell_and_png(tmp_path) -> None:
    tables = line_tables(DATA)
    assert write_per_cell_csv(tables, tmp_path / "cells.csv") == 5
    with (tmp_path / "cells.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["cell"] for r in rows] == ["0", "1", "2", "3", "4"]
    assert rows[1]["distinct_actions"] == "2" and rows[3]["mean_reward"] == ""
    png = plot_coverage(tables, tmp_path / "plots" / "coverage.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_compilers_arrays_match_the_computed_ones(tmp_path) -> None:
    artifact = compiled(tmp_path, "Pendulum-v1", steps=800, cells=15)
    from_artifact = cell_coverage(SimTables.from_artifact(artifact))
    fields = {
        k: getattr(artifact, k) for k in ("obs", "action", "reward", "next_obs", "terminated")
    }
    recomputed = cell_coverage(
        SimTables(
            **fields,
            episode_id=artifact.episode_id,
            step=artifact.step,
            cell=artifact.cell,
            next_cell=artifact.next_cell,
            cell_offsets=artifact.cell_offsets,
            scale_obs=artifact.scale_obs,
            scale_action=artifact.scale_action,
            assign_cells=artifact.assign_cells,
            search=artifact.search,
            observation_space=artifact.observation_space,
            action_space=artifact.action_space,
        )
    )
    for name in ("transitions", "distinct_actions", "dead_ends", "mean_reward", "terminal_share"):
        np.testing.assert_array_equal(getattr(from_artifact, name), getattr(recomputed, name))
    np.testing.assert_allclose(from_artifact.radius, recomputed.radius, rtol=1e-5)
    assert from_artifact.transitions.sum() == 800
    assert coverage_report(SimTables.from_artifact(artifact))["artifact_id"] == artifact.artifact_id
