"""The report of ``rehearsal eval-sim``: fidelity on held-out data and a policy's check.

One library call builds the public JSON object, so a notebook gets what ``--json``
prints::

    from rehearsal_data.sim.eval_sim import eval_sim_report, measured_options
    report = eval_sim_report("runs/sim", holdout="data/hopper@4", config=measured_options())
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rehearsal_data.errors import InputError
from rehearsal_data.options import parse_options
from rehearsal_data.sim.options import SIM_PRESETS, SimEnvConfig

__all__ = ["UNTRAINED", "eval_sim_report", "measured_options"]

#: A policy that is not a run's is measured in the trainer's simulator over full episodes
#: from real episode starts, so that its simulated return compares with the real env's.
UNTRAINED = dataclasses.replace(SIM_PRESETS["default"], start="episode_starts", horizon=None)


def measured_options(
    trained: SimEnvConfig | None = None, given: Mapping[str, Any] | None = None
) -> SimEnvConfig:
    """The simulator as it is trained in, under the options ``given``.

    Args:
        trained: the options a run judged its policies with
            (:func:`rehearsal_data.train.run.judged_sim_options`); None: :data:`UNTRAINED`.
        given: options by field name, as a flag or a dict gives them; they win.

    A run that started at its last real phase's states (``"states"``) is measured from the
    most recent ones, the nearest thing without that phase.

    Raises:
        OptionError: a bad or unknown option, named by its field.
    """
    config = parse_options(SimEnvConfig, dict(given or {}), base=trained or UNTRAINED)
    return config.with_start_states(None)


def eval_sim_report(
    artifact: str | Path,
    *,
    holdout: str | None = None,
    horizon: int = 100,
    policy: str | None = None,
    env_id: str | None = None,
    episodes: int | None = None,
    config: SimEnvConfig | None = None,
    seed: int = 0,
    algo: str | None = None,
    vecnormalize: str | None = None,
) -> dict[str, Any]:
    """The public JSON object of ``eval-sim``: ``artifact_id``, ``path``, and the
    fidelity figures on ``holdout`` (:func:`.fidelity.fidelity_from_store`) and/or
    ``policy``'s check (:func:`.policy_check.policy_check`).

    Args:
        artifact: the artifact directory.
        holdout: held-out real transitions, ``PATH[@VERSION]``.
        horizon: the longest open-loop horizon on ``holdout``.
        policy: what ``ingest --policy`` takes; ``env_id``, ``episodes``, ``algo``,
            ``vecnormalize`` as :func:`.policy_check.policy_check` takes them.
        config: the simulator's options (:func:`measured_options`).
        seed: seeds the draws (and episode ``i`` of ``policy`` is reset with seed + i).

    Raises:
        InputError: not an artifact, neither ``holdout`` nor ``policy``, or bad input to
            either part.
    """
    from rehearsal_data.sim.tables import load_tables

    if holdout is None and policy is None:
        raise InputError("eval-sim: expected a holdout dataset and/or a policy")
    tables, loaded = load_tables(Path(artifact))
    report: dict[str, Any] = {"artifact_id": tables.artifact_id, "path": str(artifact)}
    if holdout is not None:
        from rehearsal_data.sim.fidelity import fidelity_from_store

        report.update(
            fidelity_from_store(
                tables,
                holdout,
                horizon=horizon,
                config=config,
                seed=seed,
                compiled_from=loaded.manifest.get("dataset") if loaded is not None else None,
            )
        )
    if policy is not None:
        from rehearsal_data.sim.policy_check import DEFAULT_EPISODES, policy_check

        check = policy_check(
            tables,
            policy,
            env_id=env_id,
            episodes=DEFAULT_EPISODES if episodes is None else episodes,
            config=config,
            seed=seed,
            algo=algo,
            vecnormalize=vecnormalize,
        )
        report["policy"] = check.to_dict()
    return report
