"""Coverage per cell: exact on the line world, the artifact's arrays agree, CSV and PNG."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from rehearsal_data.sim import coverage_plots
from rehearsal_data.sim.cell_geometry import action_gap, cell_geometry, dimension_coverage
from rehearsal_data.sim.coverage import (
    cell_coverage,
    coverage_report,
    write_per_cell_csv,
)
from rehearsal_data.sim.coverage_plots import plot_coverage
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
    assert float(rows[1]["centre_0"]) == pytest.approx(3.2 / 3)
    assert float(rows[1]["radius_mean"]) == pytest.approx((2 * (1.2 - 3.2 / 3) + 3.2 / 3 - 0.8) / 3)
    assert float(rows[0]["action_gap"]) == pytest.approx(65 / 64)
    assert rows[3]["centre_0"] == rows[3]["radius_mean"] == rows[3]["action_gap"] == ""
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


def test_centres_and_radii_are_exact() -> None:
    geometry = cell_geometry(line_tables(DATA))
    np.testing.assert_allclose(geometry.centre[:, 0], [0.0, 3.2 / 3, 2.0, np.nan, 4.0])
    # The line world's scaling is the identity: scaled centres are the same.
    np.testing.assert_allclose(geometry.centre_scaled, geometry.centre)
    far, near = 3.2 / 3 - 0.8, 1.2 - 3.2 / 3  # cell 1: 0.8 is far, the two 1.2 near
    np.testing.assert_allclose(geometry.radius, [0.0, far, 0.0, np.nan, 0.0])
    np.testing.assert_allclose(geometry.radius_mean, [0.0, (far + 2 * near) / 3, 0.0, np.nan, 0.0])


def test_action_gap_is_the_mean_distance_from_spread_probes_to_the_nearest_stored() -> None:
    gap = action_gap(line_tables(DATA))
    # 64 unscrambled Sobol points in 1-D are k/64: probes -1 + 2k/64 over the Box [-1, 1].
    probes = -1 + 2 * np.arange(64) / 64
    assert gap is not None
    assert gap[0] == pytest.approx(np.mean(np.abs(probes - 1.0)))  # one stored action, +1
    # Cell 1 holds +1 and -1: each probe is nearest to the one on its side.
    assert gap[1] == pytest.approx(np.mean(np.minimum(np.abs(probes - 1), np.abs(probes + 1))))
    assert gap[4] == pytest.approx(np.mean(np.abs(probes - 0.5)))
    assert np.isnan(gap[3])


def test_discrete_actions_have_no_action_gap() -> None:
    tables = line_tables(
        [(0.0, 1, 1.0, 1.0, False, 0, 0), (1.0, 0, 1.0, 0.0, True, 0, 1)],
        action_space=spaces.Discrete(2),
    )
    assert action_gap(tables) is None
    assert coverage_report(tables)["coverage"]["action_gap"] is None


def test_dimension_coverage_against_the_space() -> None:
    tables = line_tables(DATA)
    (dim,) = dimension_coverage(tables)
    obs = np.array([row[0] for row in DATA])
    assert (dim["dim"], dim["min"], dim["max"]) == (0, 0.0, 4.0)
    assert dim["q50"] == pytest.approx(np.quantile(obs, 0.5))
    assert dim["q05"] == pytest.approx(np.quantile(obs, 0.05))
    assert (dim["low"], dim["high"]) == (-10.0, 10.0) and dim["share_of_range"] == pytest.approx(
        0.2
    )
    assert coverage_report(tables)["coverage"]["dimensions"] == [dim]


def test_unbounded_dimensions_have_no_share(tmp_path) -> None:
    artifact = compiled(tmp_path, "Pendulum-v1", steps=300, cells=6)
    tables = SimTables.from_artifact(artifact)
    dims = dimension_coverage(tables)
    assert [d["high"] for d in dims] == [1.0, 1.0, 8.0]  # Pendulum is bounded
    tables.observation_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    dims = dimension_coverage(tables)
    assert all(d["low"] is None and d["share_of_range"] is None for d in dims)


def capture_figures(monkeypatch) -> list:
    figures: list = []

    def keep(fig, path: Path) -> Path:
        figures.append(fig)
        fig.savefig(path)
        return Path(path)

    monkeypatch.setattr(coverage_plots, "_save", keep)
    return figures


def test_the_second_panel_differs_for_box_actions(tmp_path, monkeypatch) -> None:
    figures = capture_figures(monkeypatch)
    coverage_plots.plot_coverage(line_tables(DATA), tmp_path / "box.png")
    discrete = line_tables(
        [(0.0, 1, 1.0, 1.0, False, 0, 0), (1.0, 0, 1.0, 0.0, True, 0, 1)],
        action_space=spaces.Discrete(2),
    )
    coverage_plots.plot_coverage(discrete, tmp_path / "discrete.png")
    titles = [[ax.get_title() for ax in fig.axes] for fig in figures]
    assert titles[0][1].startswith("action gap per cell")
    assert titles[1][1] == "distinct actions per cell"
    assert titles[0][4].startswith("per-dimension coverage")
    # The action gap panel holds the cells' gaps (one bar per occupied cell in all).
    heights = [p.get_height() for p in figures[0].axes[1].patches]
    assert sum(heights) == 4


def test_state_map_projects_centres_and_overlays_visited(tmp_path, monkeypatch) -> None:
    figures = capture_figures(monkeypatch)
    artifact = compiled(tmp_path, "Pendulum-v1", steps=300, cells=6)
    tables = SimTables.from_artifact(artifact)
    visited = tables.obs[:25]
    png = coverage_plots.plot_state_map(tables, tmp_path / "map.png", visited, "run states")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    left, right = figures[0].axes[:2]  # the colour bars come after the two panels
    assert left.get_title() == "transitions per cell" and right.get_title().startswith("action gap")
    centres, overlay = left.collections
    assert len(centres.get_offsets()) == 6 and len(overlay.get_offsets()) == 25
    # The overlay is where the same projection puts the visited states.
    (projected,), _ = coverage_plots.project_2d(tables, tables.scale_obs(visited))
    np.testing.assert_allclose(overlay.get_offsets(), projected, rtol=1e-6)
    np.testing.assert_allclose(
        np.sort(centres.get_array()), np.sort(cell_coverage(tables).transitions)
    )


def test_state_map_of_one_observation_dimension(tmp_path) -> None:
    png = coverage_plots.plot_state_map(line_tables(DATA), tmp_path / "map.png")
    assert png.stat().st_size > 0
