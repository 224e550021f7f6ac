"""A step of a bench run as a library call in a process of its own.

``rehearsal bench`` (:mod:`.bench`) runs each (env, config, seed) as up to three steps —
collect the prior data, compile the first artifact, train — each one call of a function
below, in a fresh Python process::

    python -m rehearsal_data.train.worker TASK 'REQUEST'

so that a run's memory, threads and crashes are its own, and its stderr is the run's
log. ``TASK`` is ``ingest``, ``compile`` or ``train``; ``REQUEST`` is a JSON object of
the keyword arguments of the function of that name, which a notebook may call directly.
The process prints the function's JSON result as the last line of its stdout and exits
0; on bad input it prints ``error: MESSAGE`` on stderr and exits 2, on a failure at run
time it exits 1. Library logic only: the command line is not involved.
"""

from __future__ import annotations

import ctypes
import json
import os
import shlex
import signal
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rehearsal_data.errors import InputError, RehearsalError
from rehearsal_data.jsonable import dumps

__all__ = [
    "MODULE",
    "PARENT_ENV",
    "TASKS",
    "command",
    "compile_first",
    "describe",
    "follow_parent",
    "ingest",
    "main",
    "train",
]

#: The module a worker process runs (``python -m``).
MODULE = "rehearsal_data.train.worker"

#: The environment variable holding the pid of the process that started the worker
#: (set by the sweep): the worker dies with it (:func:`follow_parent`).
PARENT_ENV = "REHEARSAL_WORKER_PARENT"


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def ingest(source: str, dataset: str, options: dict[str, Any]) -> dict[str, Any]:
    """Ingest ``source`` into ``dataset`` (:func:`rehearsal_data.data.sources.ingest`).

    Args:
        source: e.g. ``gym:Pendulum-v1``.
        dataset: the dataset folder (created on first ingest).
        options: :class:`~rehearsal_data.data.sources.IngestOptions` fields.

    Returns:
        The ``ingest --json`` object. Notes go to stderr as ``note: ...``.
    """
    from rehearsal_data.data.sources import IngestOptions
    from rehearsal_data.data.sources import ingest as ingest_source

    result = ingest_source(source, Path(dataset), IngestOptions(**options))
    for note in result.notes:
        _log(f"note: {note}")
    return result.to_json()


def compile_first(dataset: str, out: str, config: dict[str, Any]) -> dict[str, Any]:
    """Compile the latest version of ``dataset`` into the artifact ``out``.

    Args:
        config: :class:`~rehearsal_data.sim.compiler.CompileConfig` fields.

    Returns:
        The ``compile-sim --json`` object (:meth:`SimArtifact.summary`). Warnings go to
        stderr as ``warning: ...``.
    """
    from rehearsal_data.data.store import TransitionStore
    from rehearsal_data.sim.compiler import CompileConfig, compile_sim

    cfg = CompileConfig.from_dict(config)
    store = TransitionStore.open(Path(dataset))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        artifact = compile_sim(store, None, Path(out), cfg)
    for warning in caught:
        _log(f"warning: {' '.join(str(warning.message).split())}")
    return artifact.summary()


def train(
    out: str, resume: bool = False, keys: dict[str, Any] | None = None, **fields: Any
) -> dict[str, Any]:
    """Train one run (:class:`~.trainer.Trainer`), or resume it from its last checkpoint.

    Args:
        out: the run folder.
        resume: continue the run in ``out`` (its ``config.json``; ``keys`` and ``fields``
            are then not used).
        keys: the run's options as flat keys (:func:`.presets.config_from_keys`).
        **fields: TrainConfig fields besides (``env_id``, ``dataset``, ``sim``, ...).

    Returns:
        The run's summary (the ``train --json`` object). The trainer's log goes to stderr.
    """
    from rehearsal_data.train.config import TrainConfig
    from rehearsal_data.train.presets import config_from_keys
    from rehearsal_data.train.trainer import Trainer

    if resume:
        config = TrainConfig.load(Path(out) / "config.json")
        _log(f"note: resuming {out}; its config.json is used")
    else:
        config = config_from_keys(keys or {}, out=out, **fields)
    return Trainer(config, resume=resume, log=_log).run()


#: What ``python -m rehearsal_data.train.worker TASK`` calls.
TASKS: dict[str, Callable[..., dict[str, Any]]] = {
    "ingest": ingest,
    "compile": compile_first,
    "train": train,
}


def command(task: str, request: dict[str, Any]) -> list[str]:
    """The command line of a worker process that runs ``TASKS[task](**request)``.

    The same interpreter, so a sweep runs the installed rehearsal it was started from.
    """
    if task not in TASKS:
        raise ValueError(f"unknown worker task {task!r}; expected one of {sorted(TASKS)}")
    return [sys.executable, "-m", MODULE, task, dumps(request)]


def describe(cmd: Sequence[str]) -> str:
    """``cmd`` as a shell would take it (quoted), for a log."""
    return shlex.join(cmd)


def follow_parent() -> None:
    """Die with the process named by :data:`PARENT_ENV`, if set (Linux).

    A sweep killed with ``kill -9``, or a Ray worker that died (its task retried by Ray),
    must not leave a step running on in the run folder that the next attempt resumes:
    two trainers would write one run. Linux's parent-death signal ends the step with its
    parent; a parent already gone before it was set ends the step now.
    """
    parent = os.environ.pop(PARENT_ENV, None)  # for this process only, not its children
    if not parent or not sys.platform.startswith("linux"):
        return
    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if str(os.getppid()) != parent:
        os.kill(os.getpid(), signal.SIGKILL)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one task; returns the exit code (0 done, 2 bad input, 1 failure)."""
    follow_parent()
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2 or args[0] not in TASKS:
        _log(f"usage: python -m {MODULE} {{{','.join(TASKS)}}} 'JSON REQUEST'")
        return 2
    try:
        request = json.loads(args[1])
        if not isinstance(request, dict):
            raise InputError(f"the request must be a JSON object, got {args[1]!r}")
        result = TASKS[args[0]](**request)
    except json.JSONDecodeError as exc:
        _log(f"error: the request is not valid JSON ({exc})")
        return 2
    except InputError as exc:
        _log(f"error: {' '.join(str(exc).split())}")
        return 2
    except RehearsalError as exc:
        _log(f"error: {' '.join(str(exc).split())}")
        return 1
    sys.stdout.write(dumps(result) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
