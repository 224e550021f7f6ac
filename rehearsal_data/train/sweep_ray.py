"""A sweep's runs as Ray tasks: ``rehearsal bench --ray [ADDRESS]``.

:class:`RayBackend` is a :class:`~.sweep.Backend`: each run of the grid is one Ray task
(one CPU by default, ``cpus_per_run``) that calls :func:`~.sweep.run_steps`, the very
steps the local pool runs, each a worker process of its own on the node Ray chose. So the
sweep folder, ``runs.csv``, ``results.csv``, the report and exports, the ``--config`` /
``--seed`` filters and resume are those of a local sweep, and a run of a given seed gives
the same results on either backend.

- **Where**: a local Ray started for the sweep (``address`` None or ``"local"``, as Ray
  names it: ``ray.init(num_cpus=jobs)``, shut down after the sweep), or an existing
  cluster at ``address`` (``HOST:PORT`` as ``ray start --head`` prints it, or ``auto``).
  A Ray already initialized in this process (a notebook's) is used as it is and left
  running.
- **Run folders** live under the sweep folder, which every node must see at the same
  absolute path: on a cluster, ``--out`` is a folder of a shared filesystem (NFS, Lustre,
  a cloud file share) that every node mounts. The driver refuses a relative ``--out``
  with an address, and a task on a node that does not see the sweep folder fails with
  that node's name. The driver collects the prior data and writes the results there too;
  nothing is shipped back but each run's status and summary.
- **Retries**: a task whose worker process or node dies is run again by Ray (up to
  ``max_retries`` times); the run's own resume then continues it from its last
  checkpoint (a run step dies with the worker that started it, so no two attempts ever
  write one run). A run that fails in its own right (a step exiting non-zero) is not
  retried: its row says ``failed`` and its log why, as with the local pool.

Ray is an optional extra (``pip install "rehearsal[ray]"``), imported only here, only when
a :class:`RayBackend` is entered.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from rehearsal_data.errors import InputError
from rehearsal_data.train.bench import BenchGrid, Job
from rehearsal_data.train.results import run_row
from rehearsal_data.train.sweep import run_steps

__all__ = ["DEFAULT_MAX_RETRIES", "LOCAL", "RayBackend", "import_ray", "run_task", "shared_sweep"]

#: How many times Ray runs a task again whose worker or node died (Ray's own default).
DEFAULT_MAX_RETRIES = 3

#: The local Ray's object store: a task returns a run's status and summary (kilobytes),
#: so the store is kept far below Ray's default of 30% of the memory.
_LOCAL_OBJECT_STORE_BYTES = 128 * 1024**2


def import_ray() -> Any:
    """The ``ray`` module, or a one-line refusal naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise InputError(
            '--ray: Ray is not installed; install the extra: pip install "rehearsal[ray]"'
        ) from None
    return ray


#: The address of a local Ray started for the sweep (Ray's own name for it).
LOCAL = "local"


def shared_sweep(sweep: Path, address: str | None) -> Path:
    """The sweep folder as the tasks are given it: absolute.

    On a cluster (an ``address`` but :data:`LOCAL`) it must already be absolute, a path
    that every node mounts; a local Ray shares this machine's filesystem, so a relative
    one is resolved.
    """
    if address not in (None, LOCAL) and not sweep.is_absolute():
        raise InputError(
            f"--out {sweep}: with --ray ADDRESS, --out must be an absolute path on a "
            "shared filesystem that every node of the cluster mounts"
        )
    return sweep.resolve()


def run_task(job: Job, sweep: str, grid: BenchGrid) -> tuple[str, dict[str, Any]]:
    """The body of a run's Ray task, on whichever node Ray placed it: the run's steps."""
    folder = Path(sweep)
    if not (folder / "grid.toml").is_file():
        raise InputError(
            f"--out {sweep}: no sweep folder there on Ray node {socket.gethostname()}; "
            "on a cluster --out must be on a shared filesystem that every node mounts "
            "at the same path"
        )
    return run_steps(job, folder, grid)


def _check_reachable(address: str) -> None:
    """Refuse an address that is not ``HOST:PORT`` or that nothing answers at, in seconds
    (``ray.init`` would wait minutes for a cluster that is not there)."""
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise InputError(
            f"--ray {address}: expected HOST:PORT (the address `ray start --head` prints) or auto"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as exc:
        raise InputError(
            f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc})"
        ) from None


@dataclass
class RayBackend:
    """Each run a Ray task (see the module docstring).

    Args:
        address: an existing cluster's address; None or :data:`LOCAL` starts a local Ray
            for the sweep.
        num_cpus: the local Ray's CPUs (default: one per core), so runs at once are
            ``num_cpus / cpus_per_run``; not used with an address.
        cpus_per_run: the CPUs a run's task asks Ray for (Ray's ``num_cpus``).
        max_retries: how many times a task whose worker or node died is run again.
    """

    address: str | None = None
    num_cpus: int | None = None
    cpus_per_run: float = 1.0
    max_retries: int = DEFAULT_MAX_RETRIES
    _ray: Any = field(default=None, init=False, repr=False)
    _connected: bool = field(default=False, init=False, repr=False)

    @property
    def local(self) -> bool:
        """Whether the sweep starts a Ray of its own on this machine."""
        return self.address in (None, LOCAL)

    def check(self) -> None:
        """The checks made before anything starts: the options, that Ray is installed, and
        that a cluster's address is well-formed and answers."""
        if not self.cpus_per_run > 0:
            raise InputError(f"--ray-cpus-per-run: must be > 0, got {self.cpus_per_run}")
        if not self.local and self.num_cpus is not None:
            raise InputError(
                f"--jobs: the cluster at --ray {self.address} has the CPUs it has; "
                "--jobs sizes only a local Ray"
            )
        if self.local and self.cpus_per_run > self._local_cpus():
            raise InputError(
                f"--ray-cpus-per-run {self.cpus_per_run}: more than the local Ray's "
                f"{self._local_cpus()} CPUs (--jobs)"
            )
        import_ray()
        if not self.local:
            _check_reachable(str(self.address))

    def _local_cpus(self) -> int:
        return self.num_cpus or os.cpu_count() or 1

    def __enter__(self) -> Self:
        self.check()
        ray = import_ray()
        if ray.is_initialized():  # this process's own Ray (a notebook's): used, left running
            self._ray = ray
            return self
        if self.local:
            ray.init(
                address=LOCAL,
                num_cpus=self._local_cpus(),
                include_dashboard=False,
                object_store_memory=_LOCAL_OBJECT_STORE_BYTES,
                log_to_driver=False,  # each run's log is its train.log
                logging_level=logging.WARNING,
            )
        else:
            address = str(self.address)
            try:
                ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
            except (ConnectionError, ValueError) as exc:
                raise InputError(f"--ray {address}: {' '.join(str(exc).split())}") from None
        self._ray, self._connected = ray, True
        return self

    def __exit__(self, *exc: object) -> None:
        # A local Ray stops; a cluster stays up, this driver disconnects from it (Ray
        # then ends the tasks it still ran, which the next call resumes).
        if self._connected:
            self._ray.shutdown()
            self._connected = False

    def run(self, jobs: Sequence[Job], sweep: Path, grid: BenchGrid) -> Iterator[dict[str, Any]]:
        """Submit one task per job; yield each run's row as its task ends."""
        ray = self._ray
        if ray is None:
            raise RuntimeError("RayBackend.run outside its `with` block")
        root = str(shared_sweep(sweep, self.address))
        task = ray.remote(
            num_cpus=self.cpus_per_run, max_retries=self.max_retries, retry_exceptions=False
        )(run_task)
        pending = {
            task.options(name=f"{job.env.env_id} {job.config} seed{job.seed}").remote(
                job, root, grid
            ): job
            for job in jobs
        }
        try:
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                job = pending.pop(ref)
                yield run_row(job, job.folder(sweep), *self._result(ref, job, sweep))
        finally:
            for ref in pending:  # interrupted: the runs in flight resume on the next call
                ray.cancel(ref, force=True)

    def _result(self, ref: Any, job: Job, sweep: Path) -> tuple[str, dict[str, Any]]:
        exceptions = self._ray.exceptions
        try:
            status, summary = self._ray.get(ref)
        except exceptions.RayTaskError as exc:  # the task raised: as the local pool would
            if isinstance(exc.cause, Exception):
                raise exc.cause from None
            raise
        except exceptions.RayError as exc:  # its worker or node died past the retries
            folder = job.folder(sweep)
            folder.mkdir(parents=True, exist_ok=True)
            with open(folder / "train.log", "a") as fh:
                reason = " ".join(str(exc).split())
                fh.write(f"ray: the run's task failed after {self.max_retries} retries: {reason}\n")
            return "failed", {}
        return status, summary
