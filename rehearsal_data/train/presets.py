"""Named starting points for ``rehearsal train --preset NAME``.

A preset fills in the algorithm, its hyperparameters, the number of envs and a schedule;
any flag given explicitly wins. The resolved values (not the preset's name alone) are
written into the run's ``config.json``.

- ``paper-a2c`` — the paper's own setup (section 4.2): A2C with 4 envs, rl-zoo3's Hopper
  hyperparameters for A2C (which are untuned: ``normalize: true`` and SB3's defaults),
  and 50k real / 50k simulated steps per switch. Steps are transitions, as SB3 counts
  them (4 envs make 4 transitions per vector step).
- ``zoo-ppo-hopper`` — rl-zoo3's tuned PPO for Hopper (``normalize: true``, ``n_steps=512``,
  ``batch_size=32``, ...), the strong real-only reference in ``reference/anchors.md``,
  with the default fixed schedule.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rehearsal_data.errors import InputError

__all__ = ["PRESETS", "Preset", "get_preset", "resolve_config"]


@dataclass(frozen=True)
class Preset:
    """Values a preset sets (each one a :class:`~.config.TrainConfig` field)."""

    description: str
    algo: str
    n_envs: int
    schedule: str
    normalize: bool = True
    hyperparams: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)

    def fields(self) -> dict[str, Any]:
        """The preset as TrainConfig keyword arguments."""
        return {
            "algo": self.algo,
            "n_envs": self.n_envs,
            "schedule": self.schedule,
            "normalize": self.normalize,
            "hyperparams": dict(self.hyperparams),
            "policy_kwargs": dict(self.policy_kwargs),
        }


PRESETS: dict[str, Preset] = {
    "paper-a2c": Preset(
        description="The paper's setup: A2C, 4 envs, rl-zoo3 Hopper A2C hyperparameters "
        "(normalize + SB3 defaults), 50k real / 50k simulated steps per switch",
        algo="a2c",
        n_envs=4,
        schedule="real:50000,sim:50000",
    ),
    "zoo-ppo-hopper": Preset(
        description="rl-zoo3's tuned PPO for Hopper (normalize, n_steps=512, batch_size=32, ...)",
        algo="ppo",
        n_envs=1,
        schedule="real:2048,sim:8192",
        hyperparams={
            "n_steps": 512,
            "batch_size": 32,
            "n_epochs": 5,
            "gamma": 0.999,
            "gae_lambda": 0.99,
            "learning_rate": 9.80828e-05,
            "ent_coef": 0.00229519,
            "clip_range": 0.2,
            "max_grad_norm": 0.7,
            "vf_coef": 0.835671,
        },
        policy_kwargs={
            "log_std_init": -2,
            "ortho_init": False,
            "activation_fn": "relu",
            "net_arch": {"pi": [256, 256], "vf": [256, 256]},
        },
    ),
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``.

    Raises:
        InputError: an unknown name (the message lists the valid ones).
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(
            f"--preset: unknown preset {name!r}; valid presets: {sorted(PRESETS)}"
        ) from None


def resolve_config(preset: str | None, hp: dict[str, Any] | None = None, **explicit: Any) -> Any:
    """Build a :class:`~.config.TrainConfig` from a preset and explicit values (which win).

    Args:
        preset: a preset name or None.
        hp: hyperparameters merged over the preset's (``--hp KEY=VALUE``).
        **explicit: TrainConfig fields; a value of None means "not given".

    Raises:
        InputError: an unknown preset or field.
    """
    import dataclasses

    from rehearsal_data.train.config import TrainConfig

    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(explicit) - names)
    if unknown:
        raise InputError(f"unknown training options {unknown}; valid: {sorted(names)}")
    values: dict[str, Any] = get_preset(preset).fields() if preset else {}
    if preset:
        values["preset"] = preset
    given = {k: v for k, v in explicit.items() if v is not None}
    if "algo" in given and preset and given["algo"] != values["algo"]:
        # Another algorithm's hyperparameters would not fit: keep the preset's envs only.
        values["hyperparams"], values["policy_kwargs"] = {}, {}
    values.update(given)
    values["hyperparams"] = {**values.get("hyperparams", {}), **(hp or {})}
    return TrainConfig(**values)
