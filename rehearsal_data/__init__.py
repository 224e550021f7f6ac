"""rehearsal: train control policies with less real data.

Importing the package registers the data-driven simulator with Gymnasium::

    import gymnasium as gym
    import rehearsal_data  # noqa: F401  (registers rehearsal/Sim-v0)

    env = gym.make("rehearsal/Sim-v0", artifact="runs/sim")

The package has three wings, one per verb, importing one way (``train`` → ``sim`` →
``data``): :mod:`rehearsal_data.data` (store, sources, recorder), :mod:`rehearsal_data.sim`
(discretizers, action index, compiler, artifact, env, coverage, fidelity) and
:mod:`rehearsal_data.train` (schedules, trainer, bench).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from rehearsal_data.errors import InputError, RehearsalError

try:
    __version__ = version("rehearsal")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0"

__all__ = ["InputError", "RehearsalError", "__version__"]


def _register_envs() -> None:
    # Entry points are strings, so registering imports nothing heavy.
    import gymnasium as gym

    if "rehearsal/Sim-v0" not in gym.registry:
        gym.register(
            id="rehearsal/Sim-v0",
            entry_point="rehearsal_data.sim.env:RehearsalEnv",
            vector_entry_point="rehearsal_data.sim.vector_env:RehearsalVectorEnv",
            disable_env_checker=False,
        )


_register_envs()
