"""The run's current simulator: its artifact, recompiles, and the envs built on it.

The trainer sees one object that knows which artifact is current, how to recompile it
from the dataset's new version (warm-started: the compiler reuses the parent's scaling
and discretizer and records it as parent), and how to build the training and evaluation
simulators with the run's options.

``--sim-start states`` starts simulated episodes at the real states the policy visited in
the last real phase (the rows whose source tag is that phase's); before the first real
phase there are none, and it starts from the ``recent_n`` most recent stored states
instead.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rehearsal_data.data.store import TransitionStore
from rehearsal_data.sim.artifact import SimArtifact
from rehearsal_data.sim.dynamics import WORST_CASE_STEPS, episode_limit
from rehearsal_data.sim.env import RehearsalEnv
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig
from rehearsal_data.sim.tables import tables_of
from rehearsal_data.train.config import TrainConfig
from rehearsal_data.train.envs import SimEnvs
from rehearsal_data.train.normalize import SharedNormalizer

__all__ = ["Simulator"]


class Simulator:
    """The artifact in use and what the trainer builds from it.

    Args:
        artifact: the loaded artifact.
        config: the run's config (simulator options, envs, seed, coverage threshold).
    """

    def __init__(self, artifact: SimArtifact, config: TrainConfig) -> None:
        self.artifact = artifact
        self.config = config
        self.start_states: np.ndarray | None = None
        self._envs: SimEnvs | None = None

    @classmethod
    def open(cls, path: str | Path, config: TrainConfig, _folder: Any = None) -> Simulator:
        """Load (and verify) the artifact at ``path``."""
        return cls(SimArtifact.load(path), config)

    artifact_id = property(lambda self: self.artifact.artifact_id)
    path = property(lambda self: Path(self.artifact.path))
    transitions = property(lambda self: len(self.artifact.reward))

    @property
    def spaces(self) -> tuple[Any, Any]:
        """``(observation_space, action_space)`` the artifact was compiled for."""
        return self.artifact.observation_space, self.artifact.action_space

    @property
    def dataset_path(self) -> Path | None:
        """The dataset the artifact was compiled from (its manifest's), or None."""
        dataset = self.artifact.manifest.get("dataset") or {}
        path = dataset.get("path") if isinstance(dataset, dict) else dataset
        return Path(path) if path else None

    def normalizer_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(obs, reward, episode_id, step)`` of the artifact's transitions."""
        a = self.artifact
        return a.obs, a.reward, a.episode_id, a.step

    # ------------------------------------------------------------------ recompiling

    def recompile(self, store: TransitionStore, out_dir: Path) -> float:
        """Compile the dataset's latest version into ``out_dir`` with this artifact as parent.

        Warm-started (the parent's scaling and cells reused), unless the dataset has grown
        to ``refit_growth`` times the transitions those were fitted on: then they are
        fitted anew (:meth:`needs_refit`), so cells keep pace with the data.

        Returns:
            The compile time in seconds.
        """
        from rehearsal_data.sim.compiler import CompileConfig, compile_sim

        started = time.monotonic()
        compile_config = CompileConfig.from_dict(self.artifact.manifest["config"])
        refit = self.needs_refit(store.count()[0])
        self.artifact = compile_sim(
            store, None, out_dir, compile_config, parent=self.artifact, refit=refit
        )
        self._close_envs()
        return time.monotonic() - started

    @property
    def fit_transitions(self) -> int:
        """Transitions the current artifact's scaling and cells were fitted on."""
        m = self.artifact.manifest
        return int(m.get("fit_transitions", m["transitions"]))

    def needs_refit(self, transitions: int) -> bool:
        """Whether a recompile over ``transitions`` rows should fit its cells anew."""
        growth = self.config.refit_growth
        return growth > 0 and transitions >= growth * self.fit_transitions

    def set_last_real_tag(self, store: TransitionStore, tag: str | None) -> None:
        """Remember the states the last real phase visited (for ``start="states"``)."""
        if self.config.sim_options.start != "states" or tag is None:
            return
        data = store.read_numpy(columns=["obs", "source"])
        mask = data["source"] == tag
        if mask.any():
            self.start_states = data["obs"][mask]
            self._close_envs()

    # ------------------------------------------------------------------ envs

    def sim_config(self) -> SimEnvConfig:
        """The training simulator's options (``start="states"`` resolved)."""
        return self.config.sim_options.with_start_states(self.start_states)

    def eval_config(self) -> SimEnvConfig:
        """Options for the sim-vs-real gap: the training lookup (or the preset's that
        ``sim_eval_lookup`` names), but full episodes from real episode starts and no
        pessimism, so its return compares with the real env's."""
        base = self.sim_config()
        if self.config.sim_eval_lookup != "same":
            base = base.with_model_of(SIM_PRESETS[self.config.sim_eval_lookup])
        return dataclasses.replace(
            base,
            start="episode_starts",
            start_states=None,
            horizon=None,
            time_limit="artifact",
            pessimism="none",
        )

    def envs(
        self, normalizer: SharedNormalizer | None, real_spaces: tuple[Any, Any], seed: int
    ) -> SimEnvs:
        """The batched training simulator (built once per artifact and start states)."""
        if self._envs is None:
            cfg = self.config
            self._envs = SimEnvs(
                self.artifact,
                cfg.n_envs,
                self.sim_config(),
                normalizer,
                update=cfg.normalizer_update == "both",
                seed=seed,
                real_spaces=real_spaces,
                well_covered=cfg.well_covered,
            )
        return self._envs

    def eval_env(self) -> gym.Env[Any, Any]:
        """A single simulated env for deterministic evaluation."""
        return RehearsalEnv(self.artifact, config=self.eval_config())

    def eval_episode_limit(self) -> int:
        """Steps an evaluation episode in the simulator may last: its time limit, else
        :data:`~rehearsal_data.sim.dynamics.WORST_CASE_STEPS` (the rule the simulated
        env and ``eval-sim --policy`` share)."""
        return episode_limit(tables_of(self.artifact), self.eval_config()) or WORST_CASE_STEPS

    def _close_envs(self) -> None:
        if self._envs is not None:
            self._envs.close()
            self._envs = None
