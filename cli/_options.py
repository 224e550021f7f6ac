"""Command-line options generated from an options dataclass (:mod:`rehearsal_data.options`).

One decorator gives a command a ``--PREFIX-NAME`` option per field of the dataclass, with
the field's help and the default the command lays them over, and hands the command what
was given (by field name, as typed: the library parses it). A library error that names
one of these fields (:class:`~rehearsal_data.options.OptionError`) is reported under the
flag that was typed. Typer reads a command's parameters from ``inspect.signature``, which
honours ``__signature__``: the generated options are put there.

Example::

    @handle_errors
    @with_options(SimEnvConfig, "sim", into="sim_options", defaults=SIM_PRESETS["default"])
    def train_command(..., sim_options: Given) -> None:
        config = TrainConfig(..., sim_options=sim_options.values)
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, TypeVar

import typer
from rich.markup import escape

from rehearsal_data.errors import InputError
from rehearsal_data.options import Option, OptionError, option_text, options_of

__all__ = ["Given", "option_parameters", "with_options"]

F = TypeVar("F", bound=Callable[..., Any])


@dataclass(frozen=True)
class Given:
    """The generated options a command was given.

    Attributes:
        values: field name → value as typed (text for a field with a parser); only the
            options given.
        flags: field name → the flag it was given by (an alias, if that was used).
    """

    values: dict[str, Any] = field(default_factory=dict)
    flags: dict[str, str] = field(default_factory=dict)


def option_parameters(
    cls: type,
    prefix: str,
    *,
    defaults: Any = None,
    default_note: str | None = None,
    panel: str | None = None,
    exclude: Iterable[str] = (),
    aliases: Mapping[str, str] | None = None,
) -> list[inspect.Parameter]:
    """One keyword parameter ``PREFIX_NAME`` (flag ``--PREFIX-NAME``) per option of ``cls``.

    Args:
        cls: the options dataclass.
        prefix: the flags' prefix (``"sim"``).
        defaults: an instance whose values ``--help`` shows as the defaults (the command
            lays the given options over it); None: the field defaults.
        default_note: said before the default in ``--help`` (``"a run's own, else"``).
        panel: the ``--help`` panel the options are listed in.
        exclude: fields the command takes no flag for.
        aliases: field → an old flag name, accepted as a hidden alias.

    Every parameter defaults to None ("not given").
    """
    skip = set(exclude)
    params = []
    for opt in options_of(cls):
        if opt.name in skip:
            continue
        default = getattr(defaults, opt.name) if defaults is not None else opt.default
        shown = (
            option_text(default)
            if default_note is None
            else f"{default_note} {option_text(default)}"
        )
        info = typer.Option(
            opt.flag(prefix),
            # Escaped: --help renders rich markup, where "[default: x]" is a tag.
            help=f"{opt.help} {escape(f'[default: {shown}]')}",
            metavar=_metavar(opt),
            show_default=False,
            rich_help_panel=panel,
        )
        params.append(_param(opt.key(prefix), _flag_type(opt), info))
        alias = (aliases or {}).get(opt.name)
        if alias is not None:
            hidden = typer.Option(alias, metavar=_metavar(opt), hidden=True)
            params.append(_param(_alias_name(opt, prefix), _flag_type(opt), hidden))
    return params


def with_options(
    cls: type,
    prefix: str,
    *,
    into: str,
    defaults: Any = None,
    default_note: str | None = None,
    panel: str | None = None,
    exclude: Iterable[str] = (),
    aliases: Mapping[str, str] | None = None,
) -> Callable[[F], F]:
    """Give a command the options of ``cls`` as ``--PREFIX-NAME`` flags.

    The command's parameter named ``into`` is replaced by the generated options; the
    command receives them there as a :class:`Given`. The other arguments are those of
    :func:`option_parameters`.

    Raises (from the command):
        InputError: a library :class:`OptionError` of one of these fields that was
            given, named by the flag that was typed (``--sim-horizon: expected ...``); an
            option given both by its flag and its alias.
    """
    exclude = tuple(exclude)
    generated = option_parameters(
        cls, prefix, defaults=defaults, default_note=default_note, panel=panel,
        exclude=exclude, aliases=aliases,
    )  # fmt: skip
    names = {p.name for p in generated}
    opts = [o for o in options_of(cls) if o.name not in exclude]

    def decorate(fn: F) -> F:
        signature = inspect.signature(fn, eval_str=True)
        if into not in signature.parameters:
            raise TypeError(f"{fn.__name__} has no parameter {into!r} to receive the options")
        params: list[inspect.Parameter] = []
        for param in signature.parameters.values():
            if param.name == into:
                params.extend(p.replace(kind=param.kind) for p in generated)
            else:
                params.append(param)

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            given = _collect(opts, prefix, aliases or {}, kwargs)
            for name in names:
                kwargs.pop(name, None)
            try:
                return fn(*args, **kwargs, **{into: given})
            except OptionError as exc:
                # Only a field given here is named by its flag: one read from elsewhere
                # (a run's config.json) keeps the library's name for it.
                flag = given.flags.get(exc.field)
                if flag is not None and exc.owner is not None and issubclass(exc.owner, cls):
                    raise InputError(f"{flag}: {exc.detail}") from None
                raise

        wrapper.__signature__ = signature.replace(parameters=params)  # type: ignore[attr-defined]
        wrapper.__annotations__ = {
            p.name: p.annotation for p in params if p.annotation is not inspect.Parameter.empty
        }
        return typing.cast(F, wrapper)

    return decorate


def _collect(
    opts: list[Option], prefix: str, aliases: Mapping[str, str], kwargs: dict[str, Any]
) -> Given:
    values: dict[str, Any] = {}
    flags: dict[str, str] = {}
    for opt in opts:
        value = kwargs.get(opt.key(prefix))
        alias = aliases.get(opt.name)
        old = kwargs.get(_alias_name(opt, prefix)) if alias is not None else None
        if value is not None and old is not None:
            raise InputError(
                f"{alias}: the old name of {opt.flag(prefix)}; give one of them, not both"
            )
        if value is not None:
            values[opt.name], flags[opt.name] = value, opt.flag(prefix)
        elif old is not None:
            values[opt.name], flags[opt.name] = old, str(alias)
    return Given(values, flags)


def _alias_name(opt: Option, prefix: str) -> str:
    return f"{opt.key(prefix)}__alias"


def _param(name: str, annotation: Any, info: Any) -> inspect.Parameter:
    return inspect.Parameter(
        name,
        inspect.Parameter.POSITIONAL_OR_KEYWORD,
        default=None,
        annotation=Annotated[annotation, info],
    )


def _metavar(opt: Option) -> str | None:
    if opt.metavar is not None:
        return opt.metavar
    return "|".join(map(str, opt.choices)) if opt.choices else None


def _flag_type(opt: Option) -> Any:
    """What the flag's text is converted to before the library sees it.

    Choices and fields with a parser stay text: the library checks them and says what it
    expected in one line, naming the flag (a click choice error would print the usage).
    """
    if opt.parse is None and not opt.choices and opt.kinds in ((int,), (float,), (bool,)):
        return opt.kinds[0] | None
    return str | None
