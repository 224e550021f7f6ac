"""What the benchmarks share: a measurement in a child process of its own, and its peak memory.

A fresh Python process per measurement means the peak resident memory it reports is that
measurement's alone (a process's peak never goes down), and one run's caches and imports
do not flatter the next. The child prints one JSON object as its last line of output;
the parent reads it back with :func:`run_child`.

Example::

    # in the child (python benchmarks/x.py --child ...)
    print(json.dumps({"seconds": s, "peak_rss_mb": peak_rss_mb()}))
    # in the parent
    figures = run_child([__file__, "--child", ...])
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
from typing import Any

__all__ = [
    "last_json",
    "peak_rss_mb",
    "reset_peak_rss",
    "rss_mb",
    "run_child",
    "run_python",
]


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, in MB (Linux reports ``ru_maxrss`` in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rss_mb() -> dict[str, float]:
    """``{"VmRSS": now, "VmHWM": peak}`` in MB, from ``/proc/self/status`` (Linux)."""
    mb = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(("VmRSS:", "VmHWM:")):
                key, value = line.split(":")
                mb[key] = int(value.split()[0]) / 1024
    return mb


def reset_peak_rss() -> None:
    """Reset the peak mark (``VmHWM``) to the current resident memory (Linux), so that
    :func:`rss_mb`'s peak is the next call's alone."""
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")


def run_python(args: list[str], check: bool = True) -> subprocess.CompletedProcess[str]:
    """``python ARGS...`` in a fresh process with this interpreter; output captured as text.

    Args:
        args: a script and its arguments, or ``["-c", CODE, ...]``.
        check: raise ``CalledProcessError`` when the child fails.
    """
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, check=check)


def last_json(stdout: str) -> Any:
    """The JSON value a child printed as its last line."""
    return json.loads(stdout.strip().splitlines()[-1])


def run_child(args: list[str]) -> Any:
    """Run ``python ARGS...`` in a fresh process and return the JSON it printed last.

    Raises:
        subprocess.CalledProcessError: the child failed (its stderr is on the exception).
    """
    return last_json(run_python(args).stdout)
