"""The report's learning curves."""

from __future__ import annotations

from pathlib import Path

from rehearsal_data.train.bench import load_grid
from rehearsal_data.train.report import load_results
from tests.train.bench_helpers import grid_file
from tests.train.report.helpers import fake_results


def test_a_grid_of_many_configs_gets_a_colour_each() -> None:
    from rehearsal_data.train.report import config_colours

    for n in (1, 10, 11, 20):
        assert len(set(config_colours(n))) == n  # the hopper-defences grid has 14
    assert len(config_colours(25)) == 25  # beyond 20 they repeat rather than fail


def test_plot_legend_counts_unfinished_seeds_apart(tmp_path: Path, monkeypatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rehearsal_data.train.report import plot_curves

    grid = load_grid(grid_file(tmp_path))
    fake_results(tmp_path)
    figures, close = [], plt.close
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to read its legend
    finished = {("Pendulum-v1", c, s) for c in ("real", "rehearse") for s in range(3)}
    finished.discard(("Pendulum-v1", "rehearse", 2))
    plot_curves(grid, load_results(tmp_path), tmp_path / "plots", finished)
    labels = figures[-1].axes[0].get_legend_handles_labels()[1]
    assert "real (3 seeds)" in labels and "rehearse (3 seeds, 1 unfinished)" in labels
    plot_curves(grid, load_results(tmp_path), tmp_path / "plots")  # no set: all finished
    assert "rehearse (3 seeds)" in figures[-1].axes[0].get_legend_handles_labels()[1]
    for fig in figures:
        close(fig)
