"""``benchmarks/ensemble_fit.py``: the ensemble's held-out errors by fit length."""

from __future__ import annotations

import argparse

import pytest

from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.tables import tables_of
from tests.benchmarks.scripts import load_script
from tests.train.trainer_helpers import make_sim

fits = load_script("ensemble_fit")


def test_a_fit_spec_reads_epochs_patience_and_size() -> None:
    assert fits.parse_fit("60:5")["max_epochs"] == 60
    spec = fits.parse_fit("200:20:64x2")
    assert (spec["patience"], spec["hidden"], spec["layers"]) == (20, 64, 2)
    with pytest.raises(argparse.ArgumentTypeError, match="EPOCHS"):
        fits.parse_fit("60")
    with pytest.raises(argparse.ArgumentTypeError, match="HIDDEN"):
        fits.parse_fit("60:5:wide")


def test_a_longer_fit_has_smaller_held_out_errors(tmp_path) -> None:
    _, sim = make_sim(tmp_path, steps=1200, cells=20)
    t = tables_of(SimArtifact.load(sim))
    short = fits.held_out_errors(t, fits.parse_fit("1:1:32x2"), seed=0)
    long = fits.held_out_errors(t, fits.parse_fit("40:40:32x2"), seed=0)
    assert (short["epochs"], long["epochs"]) == (1, 40)
    assert long["state_error"] < 0.5 * short["state_error"]
    assert long["reward_error"] < short["reward_error"]
    assert len(long["state_error_by_dim"]) == t.obs_dim and long["held_out"] == 120
