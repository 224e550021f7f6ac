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

__all__ = [
    "OPTION_PREFIXES",
    "PRESETS",
    "Preset",
    "config_from_keys",
    "get_preset",
    "parse_hyperparams",
    "resolve_config",
]

#: The options dataclasses inside a TrainConfig, by the prefix of their flat keys:
#: ``sim_horizon`` is ``sim_options.horizon``, ``rollout_ratio`` is ``rollouts.ratio``,
#: ``guard_mode`` is ``guard.mode``.
OPTION_PREFIXES = {"sim": "sim_options", "rollout": "rollouts", "guard": "guard"}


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


def parse_hyperparams(items: list[str] | None, name: str = "hp") -> dict[str, Any]:
    """``["n_steps=512", "learning_rate=lin_3e-4"]`` → ``{"n_steps": 512, "learning_rate": "lin_3e-4"}``.

    Each value is read as JSON, else kept as the string it is.

    Args:
        items: ``KEY=VALUE`` texts (a grid's ``hp`` list, ``rehearsal train --hp``).
        name: what the items were given as, for the message.

    Raises:
        InputError: an item without ``=`` or a key.
    """
    import json

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"{name} {item!r}: expected KEY=VALUE, e.g. {name} n_steps=512")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw  # a plain string such as lin_3e-4
        out[key.strip()] = value
    return out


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


def config_from_keys(keys: dict[str, Any], **fields: Any) -> Any:
    """A :class:`~.config.TrainConfig` from flat keys, as a bench grid's config gives them.

    The keys are the options of ``rehearsal train`` by name: TrainConfig's fields,
    ``preset``, ``hp`` (a list of ``KEY=VALUE`` texts, :func:`parse_hyperparams`), and
    the options of the simulator and of off-policy rehearsal under their prefixes
    (:data:`OPTION_PREFIXES`: ``sim_horizon = 50``). A TrainConfig field that starts
    with a prefix (``sim_eval_episodes``) stays the trainer's own.

    Args:
        keys: the flat keys and their values (TOML or JSON types; an option's text form,
            e.g. ``"none"``, is parsed as on the command line).
        **fields: TrainConfig fields set besides (the bench's env, dataset, budget, seed,
            run folder and artifact); they win over ``keys``.

    Raises:
        InputError: an unknown key or a bad value.
    """
    import typing

    from rehearsal_data.train.config import TrainConfig

    hints = typing.get_type_hints(TrainConfig)
    rest = dict(keys)
    preset = rest.pop("preset", None)
    hp = rest.pop("hp", None)
    hp = parse_hyperparams([hp] if isinstance(hp, str) else hp)
    for name, value in rest.items():
        # A whole number where a float is meant (refit_growth = 2) is that float, as the
        # command line reads it.
        if hints.get(name) is float and isinstance(value, int) and not isinstance(value, bool):
            rest[name] = float(value)
    for prefix, field_name in OPTION_PREFIXES.items():
        head = f"{prefix}_"
        given = {
            k[len(head) :]: rest.pop(k) for k in list(rest) if k.startswith(head) and k not in hints
        }
        if given:
            rest[field_name] = given
    return resolve_config(preset, hp=hp, **{**rest, **fields})
