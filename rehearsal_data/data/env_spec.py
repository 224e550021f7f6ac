"""What ``--env`` and ``ingest gym:`` name: a Gymnasium id, or the user's own env in code.

Every command that opens a real env reads its name here, so ``ingest gym:SPEC``,
``train --env``, ``eval-sim --env``, ``run --env`` and the episode limit ``compile-sim``
records all accept the same forms:

=========================  ================================================================
``Pendulum-v1``            a registered Gymnasium id (``gym.make``)
``module:EnvId``           Gymnasium's own form: import ``module`` (it registers the id),
                           then ``gym.make("EnvId")``
``module:Class``           a ``gymnasium.Env`` subclass in ``module``, built with no arguments
``module:factory``         a callable in ``module`` that returns a ``gymnasium.Env``
=========================  ================================================================

In ``module:NAME``, NAME is looked up as an attribute of the module first (dots reach
inside it: ``module:RigEnv.simulated``), else as an id the module registered. The module
is imported from ``sys.path``; the ``rehearsal`` command puts the current folder first on
it, as ``python -m`` does, so a module of the folder it runs in is found.

Resolving a spec (:func:`resolve_env`) imports and checks, but builds nothing: an env
may be a connection to hardware, so it is opened only when asked (:meth:`EnvMaker.make`),
once per call. A spec that names nothing usable is bad input (:class:`InputError`, one
line naming the spec and why); an env whose own constructor raises is a failure at run
time (:class:`RehearsalError`, with the cause).

Example:
    >>> from rehearsal_data.data.env_spec import make_env, resolve_env
    >>> env = make_env("Pendulum-v1")
    >>> maker = resolve_env("examples.own_system.rig_env:RigEnv")
    >>> maker.kind, maker.label
    ('class', 'examples.own_system.rig_env:RigEnv')
    >>> env = maker.make()
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym

from rehearsal_data.data.spaces import check_supported
from rehearsal_data.errors import InputError, RehearsalError

__all__ = ["EnvFactory", "EnvLike", "EnvMaker", "episode_limit", "make_env", "resolve_env"]

#: Something that builds an env when called with no arguments.
EnvFactory = Callable[[], gym.Env[Any, Any]]
#: What the library takes for an env: a spec (see the module's table) or a factory.
EnvLike = str | EnvFactory

#: The forms of a spec, for error messages.
FORMS = "a registered Gymnasium id (e.g. Pendulum-v1), module:Class or module:factory"


@dataclass(frozen=True)
class EnvMaker:
    """A resolved env spec: builds a fresh env on each :meth:`make`.

    Attributes:
        label: the spec as given (``"Pendulum-v1"``, ``"rig:RigEnv"``), or
            ``module:qualname`` of a factory passed as an object; datasets record it as
            their env id.
        kind: ``"registered"`` (a Gymnasium id), ``"class"`` or ``"factory"``.
        target: the registered id, the class or the factory.
        flag: how messages name where the spec came from (``"--env "``, ``"gym:"``).
    """

    label: str
    kind: Literal["registered", "class", "factory"]
    target: Any
    flag: str = "--env "

    @property
    def registered_id(self) -> str | None:
        """The Gymnasium id, when the spec names one."""
        return self.target if self.kind == "registered" else None

    def make(self) -> gym.Env[Any, Any]:
        """Build the env and check that rehearsal can model its spaces.

        Raises:
            InputError: a registered id whose env is unavailable here (a missing extra),
                a factory that returned something else than a ``gymnasium.Env``, or
                spaces rehearsal cannot model (Box observations; Box or Discrete actions).
            RehearsalError: the env's constructor (or the factory) raised.
        """
        where = f"{self.flag}{self.label}"
        try:
            env = gym.make(self.target) if self.kind == "registered" else self.target()
        except (gym.error.Error, ImportError) as exc:
            if self.kind != "registered":  # the user's own code failed: a run-time failure
                raise RehearsalError(f"{where}: making the env failed ({_cause(exc)})") from exc
            raise InputError(f"{where}: unknown or unavailable env id ({_cause(exc)})") from None
        except Exception as exc:
            raise RehearsalError(f"{where}: making the env failed ({_cause(exc)})") from exc
        if not isinstance(env, gym.Env):
            _close_quietly(env)
            raise InputError(
                f"{where}: the factory returned a {type(env).__name__}, not a gymnasium.Env"
            )
        try:
            check_supported(env.observation_space, env.action_space)
        except InputError as exc:
            env.close()
            raise InputError(f"{where}: {exc}") from None
        return env

    def __call__(self) -> gym.Env[Any, Any]:
        """:meth:`make`, so that a maker serves wherever a factory does."""
        return self.make()


def resolve_env(spec: EnvLike, flag: str = "--env ") -> EnvMaker:
    """What ``spec`` names, checked without building an env.

    Args:
        spec: a spec in one of the module's forms, or a factory (a callable returning a
            ``gymnasium.Env``, or the env class itself).
        flag: the prefix messages put before the spec: ``"--env "``, ``"gym:"``.

    Raises:
        InputError: an empty spec, an unregistered id, a module that cannot be imported,
            a missing attribute, or an attribute that is neither an env class nor a
            factory callable with no arguments.
    """
    if not isinstance(spec, str):
        if not callable(spec):
            raise InputError(f"env {spec!r}: expected {FORMS}, or a factory")
        name = getattr(spec, "__qualname__", type(spec).__qualname__)
        label = f"{getattr(spec, '__module__', '?')}:{name}"
        return _from_object(spec, label, flag)
    if not spec.strip():
        raise InputError(f"{flag}{spec!r}: no env given; expected {FORMS}")
    module_name, colon, name = spec.rpartition(":")
    where = f"{flag}{spec}"
    if not colon:
        return _registered(spec, spec, where, flag)
    if not module_name or not name:
        raise InputError(f"{where}: expected module:NAME (both parts), or {FORMS}")
    module = _import(module_name, where)
    obj = _attribute(module, name)
    if obj is not None:
        return _from_object(obj, spec, flag)
    if _is_registered(name):
        return EnvMaker(spec, "registered", name, flag)
    raise InputError(
        f"{where}: module {module_name!r} has no attribute {name!r} and registers no env id "
        f"{name!r}; expected {FORMS}"
    )


def make_env(spec: EnvLike, flag: str = "--env ") -> gym.Env[Any, Any]:
    """Resolve ``spec`` and build its env: ``resolve_env(spec, flag).make()``.

    Raises:
        InputError, RehearsalError: as :func:`resolve_env` and :meth:`EnvMaker.make`.
    """
    return resolve_env(spec, flag).make()


def episode_limit(spec: str | None) -> int | None:
    """The episode limit Gymnasium registered for ``spec`` (``max_episode_steps``), else None.

    Builds no env. A registered id has its spec's limit. A class or factory has the limit
    its module registered it with (``gym.register("Rig-v0", entry_point=RigEnv,
    max_episode_steps=200)``: the id whose entry point it is), if one and only one; else
    none, and its env ends its episodes itself. A spec that cannot be resolved here (a
    dataset made on another machine) has none known.
    """
    if not spec:
        return None
    try:
        maker = resolve_env(spec)
    except InputError:
        return None
    if maker.registered_id is not None:
        limit = gym.spec(maker.registered_id).max_episode_steps
        return None if limit is None else int(limit)
    target = maker.target
    path = f"{getattr(target, '__module__', '')}:{getattr(target, '__qualname__', '')}"
    limits = {
        int(registered.max_episode_steps)
        for registered in gym.registry.values()
        if registered.max_episode_steps is not None
        and (registered.entry_point is target or registered.entry_point == path)
    }
    return limits.pop() if len(limits) == 1 else None


def _registered(env_id: str, label: str, where: str, flag: str) -> EnvMaker:
    try:
        gym.spec(env_id)
    except gym.error.Error as exc:
        raise InputError(f"{where}: unknown or unavailable env id ({_cause(exc)})") from None
    return EnvMaker(label, "registered", env_id, flag)


def _is_registered(env_id: str) -> bool:
    try:
        gym.spec(env_id)
    except gym.error.Error:
        return False
    return True


def _import(module_name: str, where: str) -> Any:
    try:
        return importlib.import_module(module_name)
    except Exception as exc:  # ImportError, or the module's own code raised on import
        raise InputError(f"{where}: cannot import module {module_name!r} ({_cause(exc)})") from None


def _attribute(module: Any, name: str) -> Any:
    obj = module
    for part in name.split("."):
        if not part.isidentifier() or not hasattr(obj, part):
            return None
        obj = getattr(obj, part)
    return obj


def _from_object(obj: Any, label: str, flag: str) -> EnvMaker:
    where = f"{flag}{label}"
    if inspect.isclass(obj):
        if not issubclass(obj, gym.Env):
            raise InputError(
                f"{where}: {obj.__name__} is a class but not a gymnasium.Env subclass; "
                f"expected {FORMS}"
            )
        kind: Literal["class", "factory"] = "class"
    elif isinstance(obj, gym.Env):
        raise InputError(
            f"{where}: an env instance, not a class or factory; expose the class, or a "
            "function that builds the env, so that rehearsal opens it when it needs it"
        )
    elif callable(obj):
        kind = "factory"
    else:
        raise InputError(
            f"{where}: a {type(obj).__name__}, neither a gymnasium.Env class nor a factory "
            f"function; expected {FORMS}"
        )
    missing = _required_parameters(obj)
    if missing:
        raise InputError(
            f"{where}: its {'constructor' if kind == 'class' else 'factory'} needs "
            f"{', '.join(missing)}; rehearsal calls it with no arguments (wrap it in a "
            "function that passes them: module:factory)"
        )
    return EnvMaker(label, kind, obj, flag)


def _required_parameters(fn: Any) -> list[str]:
    """The parameters ``fn()`` would miss (none when its signature cannot be read)."""
    try:
        signature = inspect.signature(fn)
    except (TypeError, ValueError):
        return []
    return [
        p.name
        for p in signature.parameters.values()
        if p.default is p.empty
        and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]


def _close_quietly(obj: Any) -> None:
    """Close a refused factory result if it can be closed (it is refused already)."""
    close = getattr(obj, "close", None)
    if callable(close):
        with contextlib.suppress(Exception):
            close()


def _cause(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"
