import contextlib
import io
import logging
import os
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
SCENARIOS = CONFIGS / "scenarios"

# A loaded 2-core CI machine: no per-example deadlines.
settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci")


@pytest.fixture
def repo() -> Path:
    return REPO


def run_companion(*args: str) -> subprocess.CompletedProcess:
    """``python -m companion ARGS`` run in this process: its exit status, stdout and stderr.

    For the commands that only read files and print (config errors, ``identify``): what they check
    is the CLI's logic, and a fresh interpreter (about a second of imports) adds nothing to that.
    Its log records at WARNING and up go to the stderr captured here, as ``_setup_logging`` would
    send them; an exception that escapes ``main`` fails the test (a process would print a traceback).
    How ``python -m companion`` itself starts and exits stays checked in a process
    (tests/test_cli_simulate.py)."""
    from companion.cli import main

    out, err = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    handler.setLevel(logging.WARNING)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(list(args))
            except SystemExit as exc:  # argparse's usage errors
                rc = exc.code if isinstance(exc.code, int) else 1
    finally:
        root.removeHandler(handler)
    return subprocess.CompletedProcess(["companion", *args], rc, out.getvalue(), err.getvalue())
