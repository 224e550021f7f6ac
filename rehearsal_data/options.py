"""Options declared once: each field of a frozen dataclass carries its help and parser.

A component's options (the simulated env's
:class:`~rehearsal_data.sim.options.SimEnvConfig`, ...) are one frozen dataclass. Each
field is declared with :func:`option`, which keeps in the field's metadata what every
surface needs beside the type and the default: the help text, and how a value from
outside (a flag's text, a TOML or JSON value) becomes the field's value. From the fields
alone come the ``--PREFIX-NAME`` flags (``cli/_options.py``), the ``PREFIX_NAME`` keys of
a bench grid (:func:`options_from_keys`) and the dict a run's ``config.json`` records
(:func:`option_values`), so adding an option is adding a field.

The allowed values of a ``Literal`` field are read from its type; a field's validation
stays in the dataclass's ``__post_init__``, which raises :class:`OptionError` naming the
field (``option horizon: expected ...``); the CLI turns the field into its flag.

Example::

    @dataclass(frozen=True)
    class RolloutConfig:
        every: int = option(250, help="Real steps between rollout rounds.")
        mode: Literal["fifo", "reservoir"] = option("fifo", help="How the buffer forgets.")

        def __post_init__(self) -> None:
            check_choices(self)

    cfg = parse_options(RolloutConfig, {"every": 100})            # OptionError on a bad one
    cfg, rest = options_from_keys(RolloutConfig, table, "rollout", where="grid.toml")
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from rehearsal_data.errors import InputError

__all__ = [
    "Option",
    "OptionError",
    "check_choices",
    "did_you_mean",
    "option",
    "option_text",
    "option_values",
    "options_from_keys",
    "options_of",
    "parse_options",
]


class OptionError(InputError):
    """A bad value (or name) of one option; the message names the field.

    Attributes:
        field: the dataclass field.
        detail: what was expected and what came (the message without the field).
        owner: the options dataclass, once known (:func:`parse_options` sets it), so that
            the CLI can name the flag of this class's field, not another's of that name.
    """

    def __init__(
        self, field: str, detail: str, owner: type | None = None, label: str | None = None
    ) -> None:
        self.field, self.detail, self.owner = field, detail, owner
        self.label = label or f"option {field}"
        super().__init__(f"{self.label}: {detail}")

    def within(self, name: str) -> OptionError:
        """The same error named as a field of ``name`` (``sim_options.horizon: ...``)."""
        return OptionError(self.field, self.detail, self.owner, f"{name}.{self.field}")


@dataclass(frozen=True)
class Option:
    """One declared option: a dataclass field and what its metadata says about it.

    Attributes:
        name: the field's name (``recent_n``; flag ``--PREFIX-recent-n``, key ``PREFIX_recent_n``).
        type: the field's type hint (resolved).
        default: the field's default.
        help: one line for ``--help``, without the default (each surface adds its own).
        choices: the allowed values of a ``Literal`` type (``None`` aside), else ``()``.
        parse: turns a value from outside (a flag's text, a TOML or JSON value) into the
            field's value, raising ``ValueError("expected ...")``; None: taken as it is.
        metavar: how ``--help`` shows the value (default: the choices, ``a|b``).
    """

    name: str
    type: Any
    default: Any
    help: str
    choices: tuple[Any, ...] = ()
    parse: Callable[[Any], Any] | None = None
    metavar: str | None = None

    @property
    def kinds(self) -> tuple[Any, ...]:
        """The members of the field's type other than None (``int | None`` → ``(int,)``)."""
        return tuple(a for a in _union_args(self.type) if a is not type(None))

    def key(self, prefix: str) -> str:
        """Its key in a flat table: ``PREFIX_NAME``."""
        return f"{prefix}_{self.name}"

    def flag(self, prefix: str) -> str:
        """Its command-line flag: ``--PREFIX-NAME`` with dashes."""
        return "--" + self.key(prefix).replace("_", "-")


def option(
    default: Any = dataclasses.MISSING,
    *,
    help: str,
    parse: Callable[[Any], Any] | None = None,
    metavar: str | None = None,
    exposed: bool = True,
) -> Any:
    """A dataclass field declared as an option (see :class:`Option` for the arguments).

    Args:
        exposed: False for a field the library fills in itself (no flag, no grid key,
            not recorded by :func:`option_values`), e.g. the start states the trainer
            gathers at run time.
    """
    metadata = {"help": help, "parse": parse, "metavar": metavar, "exposed": exposed}
    return dataclasses.field(default=default, metadata=metadata)


@functools.cache
def options_of(cls: type) -> tuple[Option, ...]:
    """The exposed options of the dataclass ``cls``, in field order.

    Fields declared with plain ``dataclasses.field(metadata={"help": ...})`` count too.
    """
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if not f.init or not meta.get("exposed", True):
            continue
        hint = hints[f.name]
        out.append(
            Option(
                name=f.name,
                type=hint,
                default=f.default,
                help=str(meta.get("help", "")),
                choices=_literal_choices(hint),
                parse=meta.get("parse"),
                metavar=meta.get("metavar"),
            )
        )
    return tuple(out)


def check_choices(obj: Any) -> None:
    """Refuse a value outside its ``Literal`` field's choices (call from ``__post_init__``).

    Raises:
        OptionError: ``option NAME: expected one of [...], got ...``.
    """
    cls: type = type(obj)
    for opt in options_of(cls):
        value = getattr(obj, opt.name)
        optional = len(opt.kinds) < len(_union_args(opt.type))
        if opt.choices and value not in opt.choices and not (value is None and optional):
            raise OptionError(
                opt.name, f"expected one of {list(opt.choices)}, got {value!r}", type(obj)
            )


def parse_options(cls: type, values: Mapping[str, Any], base: Any = None) -> Any:
    """Options from outside values by field name, over ``base`` (or the field defaults).

    Each value goes through its field's parser (``"none"`` → None, ``"1,1,1"`` → a tuple,
    ...), then the dataclass validates the whole.

    Raises:
        OptionError: an unknown name (with the nearest known one) or a bad value, naming
            the field, with ``owner`` set to ``cls``.
    """
    known = {opt.name: opt for opt in options_of(cls)}
    parsed: dict[str, Any] = {}
    for name, value in values.items():
        opt = known.get(name)
        if opt is None:
            raise OptionError(
                name, f"unknown option{did_you_mean(name, known)} (valid: {sorted(known)})", cls
            )
        if opt.parse is not None:
            try:
                value = opt.parse(value)
            except (TypeError, ValueError) as exc:
                raise OptionError(name, f"{exc}, got {value!r}", cls) from None
        parsed[name] = value
    try:
        return dataclasses.replace(base, **parsed) if base is not None else cls(**parsed)
    except OptionError as exc:
        if exc.owner is None:
            exc.owner = cls
        raise


def options_from_keys(
    cls: type,
    table: Mapping[str, Any],
    prefix: str,
    *,
    base: Any = None,
    also: Iterable[str] = (),
    where: str = "",
) -> tuple[Any, dict[str, Any]]:
    """Split a flat table (a bench grid's config) into ``PREFIX_NAME`` keys and the rest.

    Args:
        cls: the options dataclass.
        table: keys and values, e.g. ``{"sim_horizon": 50, "schedule": "real-only"}``.
        prefix: the keys' prefix without the underscore (``"sim"``).
        base: the options the keys are laid over (default: the field defaults).
        also: other valid keys that start with the prefix but are not these options
            (``sim_eval_episodes``, a field of the trainer's own).
        where: what the table is, for the messages (``"grid.toml [configs.a]"``).

    Returns:
        ``(options, rest)``: the options built from the prefixed keys (checked as
        :func:`parse_options` checks them) and the keys that are not theirs.

    Raises:
        InputError: ``WHERE: sim_horzion: unknown key; did you mean sim_horizon?``, or a
            bad value under its key.
    """
    head, others = f"{prefix}_", set(also)
    names = {opt.name for opt in options_of(cls)}
    at = f"{where}: " if where else ""
    mine: dict[str, Any] = {}
    rest: dict[str, Any] = {}
    for key, value in table.items():
        if not key.startswith(head) or key in others:
            rest[key] = value
            continue
        if key[len(head) :] not in names:
            valid = [head + n for n in names] + [k for k in others if k.startswith(head)]
            raise InputError(f"{at}{key}: unknown key{did_you_mean(key, valid)}")
        mine[key[len(head) :]] = value
    try:
        return parse_options(cls, mine, base), rest
    except OptionError as exc:
        raise InputError(f"{at}{head}{exc.field}: {exc.detail}") from None


def option_values(obj: Any) -> dict[str, Any]:
    """The exposed options of ``obj`` as plain JSON types (tuples become lists)."""
    cls: type = type(obj)
    return {opt.name: _plain(getattr(obj, opt.name)) for opt in options_of(cls)}


def option_text(value: Any) -> str:
    """A value as a flag takes it: None → ``none``, a sequence → ``a,b,c``, else ``str``."""
    if value is None:
        return "none"
    if isinstance(value, list | tuple):
        return ",".join(option_text(v) for v in value)
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def did_you_mean(name: str, valid: Iterable[str]) -> str:
    """``"; did you mean horizon?"`` for the nearest of ``valid``, or ``""``."""
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    return f"; did you mean {close[0]}?" if close else ""


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, list | tuple) else value


def _union_args(hint: Any) -> tuple[Any, ...]:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint)
    return (hint,)


def _literal_choices(hint: Any) -> tuple[Any, ...]:
    """The values of a ``Literal[...]`` (or ``Literal[...] | None``) hint, else ``()``."""
    parts = [a for a in _union_args(hint) if a is not type(None)]
    if not parts or any(typing.get_origin(a) is not typing.Literal for a in parts):
        return ()
    return tuple(v for a in parts for v in typing.get_args(a))
