"""Child processes of the lab tools, benchmarks and tests: one way to start them, one way to stop them.

Every child gets the environment the daemons want (``OPENBLAS_NUM_THREADS=1``: threaded BLAS
only slows small matrices; ``PYTHONUNBUFFERED=1``: logs as they happen), its output in a log file,
no stdin, and dies with its parent, even one killed with SIGKILL (Linux ``PR_SET_PDEATHSIG``),
so a crashed run never leaves vehicles or daemons behind.  ``stop`` signals a group, waits for it
with one deadline, and kills what is still alive.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Iterable, Mapping

CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def die_with_parent() -> None:
    """For ``preexec_fn``: SIGTERM this child when its parent dies (Linux; elsewhere nothing)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def spawn(argv: list[str], log_path: Path | None, *, env: Mapping[str, str] | None = None, cwd: Path | str | None = None,
          append: bool = False, stdout=None) -> subprocess.Popen:
    """Start ``argv`` with its stdout and stderr in ``log_path`` (appended with ``append``), or to
    ``stdout`` (e.g. ``subprocess.PIPE``) when no log is given."""
    full_env = {**os.environ, **CHILD_ENV, **(env or {})}
    out = Path(log_path).open("ab" if append else "wb") if log_path is not None else stdout
    try:
        return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT if log_path is not None else None,
                                env=full_env, cwd=cwd, preexec_fn=die_with_parent)
    finally:
        if log_path is not None:
            out.close()  # the child holds its own descriptor


def stop(procs: Iterable[subprocess.Popen], sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> list[subprocess.Popen]:
    """Send ``sig`` to every live process, wait for all within one deadline, SIGKILL the rest.
    Returns the processes that had to be killed."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    deadline = time.monotonic() + timeout_s
    killed = []
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            killed.append(p)
    return killed
