"""Check the shipped systemd units with systemd's own tools (no systemd as PID 1 needed).

    python -m tests.systemd_units     # `make units`: verify both units, print the exposure figure

The units run ``/opt/companion/venv/bin/...`` as installed on a companion
computer.  ``systemd-analyze verify`` checks that ExecStart is executable,
so each unit is checked as a copy whose ExecStart points at this checkout's
virtualenv instead (nothing else changes), instantiated as ``@1``.  Verify
reports unknown keys and bad values only as warnings with exit status 0:
any line it prints about the unit counts as a failure here.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
UNITS = REPO / "systemd"
INSTALLED_BIN = "/opt/companion/venv/bin/"
EXPOSURE_TARGET = 2.5


@dataclass
class Checked:
    unit: str
    verify_problems: list[str]
    exposure: float


def available() -> bool:
    return shutil.which("systemd-analyze") is not None


def instance_copy(unit: Path, into: Path, bin_dir: Path | None = None) -> Path:
    """``into/<unit>`` with ExecStart on ``bin_dir`` (default: this interpreter's), plus its ``@1`` instance."""
    bin_dir = bin_dir or Path(sys.executable).parent
    text = unit.read_text()
    if INSTALLED_BIN not in text:
        raise AssertionError(f"{unit}: ExecStart does not use {INSTALLED_BIN}")
    (into / unit.name).write_text(text.replace(INSTALLED_BIN, f"{bin_dir}/"))
    instance = into / unit.name.replace("@.", "@1.")
    instance.symlink_to(unit.name)
    return instance


def check(unit: Path) -> Checked:
    with tempfile.TemporaryDirectory(prefix="units-") as tmp:
        inst = instance_copy(unit, Path(tmp))
        v = subprocess.run(["systemd-analyze", "verify", "--man=no", str(inst)], capture_output=True, text=True, timeout=60)
        problems = [line for line in (v.stdout + v.stderr).splitlines() if unit.stem.rstrip("@") in line or tmp in line]
        if v.returncode != 0:
            problems.append(f"systemd-analyze verify exited {v.returncode}")
        s = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager", str(inst)],
                           capture_output=True, text=True, timeout=60)
        m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", s.stdout + s.stderr)
        if m is None:
            raise AssertionError(f"no exposure figure from systemd-analyze security:\n{s.stdout}{s.stderr}")
        return Checked(unit.name, problems, float(m.group(1)))


def main() -> int:
    if not available():
        print("systemd units: not checked (systemd-analyze not installed)")
        return 0
    version = subprocess.run(["systemd-analyze", "--version"], capture_output=True, text=True).stdout.split("\n")[0]
    ok = True
    for unit in sorted(UNITS.glob("*.service")):
        c = check(unit)
        target = EXPOSURE_TARGET if unit.name == "companion@.service" else None
        within = target is None or c.exposure <= target
        print(f"systemd-analyze security {c.unit}: exposure {c.exposure:.1f}"
              + (f" (target <= {target:g}: {'met' if within else 'NOT MET'})" if target else "")
              + f"; verify: {'ok' if not c.verify_problems else 'PROBLEMS'} [{version}]")
        for line in c.verify_problems:
            print("    " + line)
        ok &= within and not c.verify_problems
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
