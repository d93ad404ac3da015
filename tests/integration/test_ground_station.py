"""A ground station as a new user connects one: MAVProxy (PyPI ``MAVProxy``, a real process) pointed at a
daemon's GCS link, ``--master=udpout:127.0.0.1:14600 --target-component=191``.

A ``sim-vehicle`` and ``companion --sysid 1`` with the shipped configuration, MAVProxy driven through its
stdin, all three in a network namespace of their own (``netns.Lan``: the default ports 14540, 14550,
14600 and the team bus 14660 never meet a demo, another test or a developer's SITL).  MAVProxy asks a
component for its parameter file over MAVLink FTP first; the daemon's NAK makes it fall back to
PARAM_REQUEST_LIST at once instead of after its FTP timeout (10 retries of 1 s).  Then ``param set
ENC_RADIUS 3`` is flown, ``-1`` refused, and the phase changes and the refusal show in MAVProxy's
message panel (its ``AP:`` lines) as STATUSTEXT from component 191.  Every wait polls a condition.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest

from companion import processes
from tests.integration.harness import Proc, final_stats, wait_for
from tests.integration.netns import Lan, Machine, Unavailable

pytestmark = pytest.mark.timeout(240)

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
SYSID, GCS_PORT = 1, 14600  # the shipped config's GCS link: udpin:127.0.0.1:{gcs_port}, 14600 + sysid - 1
# MAVProxy gives up on an unanswered FTP request after 10 retries 1 s apart (mavproxy_ftp.py, 1.8.75), then
# asks by PARAM_REQUEST_LIST: 10.1-11.1 s here from its first packet without the NAK, 1.0-1.1 s with it (measured).
FALLBACK_BOUND_S = 8.0


@pytest.fixture
def machine():
    if not MAVPROXY.exists():
        pytest.skip(f"MAVProxy is not installed ({MAVPROXY}; pip install '.[test]')")
    lan = Lan(1, loss_pct=0.0)
    try:
        lan.up()
    except Unavailable as exc:
        pytest.skip(f"cannot create a network namespace here: {exc}")
    try:
        yield lan.machines[0]
    finally:
        lan.down()
        assert not lan.leftovers(), f"network namespaces / links left behind: {lan.leftovers()}"


class MavProxy:
    """MAVProxy as a user runs it, its console on stdin/stdout (no GUI modules, no --non-interactive)."""

    def __init__(self, procs, tmp: Path, m: Machine) -> None:
        self.log_path = tmp / "mavproxy.log"
        env = {**os.environ, **processes.CHILD_ENV, "HOME": str(tmp)}  # no ~/.mavinit.scr of the developer's
        argv = [*m.exec_prefix(), sys.executable, str(MAVPROXY), f"--master=udpout:127.0.0.1:{GCS_PORT}",
                f"--target-system={SYSID}", "--target-component=191", f"--state-basedir={tmp / 'mavproxy'}"]
        with self.log_path.open("wb") as out:
            popen = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=tmp,
                                     preexec_fn=processes.die_with_parent)
        self.proc = Proc("mavproxy", popen, self.log_path)
        procs.all.append(self.proc)  # killed at teardown if still running

    def out(self) -> str:
        return self.log_path.read_text(errors="replace")

    def command(self, line: str) -> None:
        assert self.proc.popen.stdin is not None
        self.proc.popen.stdin.write(line.encode() + b"\n")
        self.proc.popen.stdin.flush()

    def until(self, pattern: str, timeout_s: float, what: str, watch: tuple[Proc, ...] = (), resend: str | None = None) -> re.Match:
        """Wait for ``pattern`` in MAVProxy's output (``resend``: a command given again every second meanwhile)."""
        found: list[re.Match] = []
        last = [0.0]

        def seen() -> bool:
            if resend is not None and time.monotonic() - last[0] >= 1.0:
                last[0] = time.monotonic()
                self.command(resend)
            m = re.search(pattern, self.out())
            if m:
                found.append(m)
            return m is not None

        try:
            wait_for(seen, timeout_s, what, watch=(self.proc, *watch))
        except AssertionError as exc:
            raise AssertionError(f"{exc}\nMAVProxy's output:\n{self.out()[-3000:]}") from None
        return found[0]

    def stop(self) -> None:
        """End of input: MAVProxy shuts down (unloading its modules, then exit status 1, always: mavproxy.py's last line)."""
        assert self.proc.popen.stdin is not None
        self.proc.popen.stdin.close()
        rc = self.proc.popen.wait(timeout=15.0)
        assert rc == 1 and "Unloading module" in self.out(), (rc, self.out()[-2000:])


def _logged_at(log: str, text: str) -> float:
    """The wall time of the first log line containing ``text`` (the daemon's log format)."""
    for line in log.splitlines():
        if text in line:
            return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
    raise AssertionError(f"no log line with {text!r}")


def test_mavproxy_gets_the_parameters_at_once_sets_the_radius_and_shows_the_companions_messages(machine, procs, tmp_path):
    wrap = machine.exec_prefix()
    gs = MavProxy(procs, tmp_path, machine)  # first, as a GCS left running: it sees the daemon's whole start
    gs.until(r"Waiting for heartbeat", 60, "MAVProxy to start")
    vehicle = procs.spawn("sim-vehicle-1", "-m", "sim_vehicle", "--sysid", str(SYSID), wrap=wrap)
    daemon = procs.spawn("companion-1", "-m", "companion", "--sysid", str(SYSID), wrap=wrap)  # configs/companion.yaml
    watch = (vehicle, daemon)

    gs.until(r"Received 4 parameters", 30, "MAVProxy to receive the companion's parameters", watch)
    received_wall = time.time()
    heard_wall = _logged_at(daemon.log(), "ground station heard on the GCS link")
    fallback_s = received_wall - heard_wall
    print(f"MAVProxy: {fallback_s:.2f} s from its first packet reaching the daemon to the four ENC_* parameters")
    assert "FTP: request timed out" not in gs.out()
    assert fallback_s < FALLBACK_BOUND_S, f"{fallback_s:.1f} s: MAVProxy waited for its FTP timeout\n{gs.out()[-2000:]}"
    gs.command("param show ENC_*")
    for name, value in (("ENC_RADIUS", r"2\.0"), ("ENC_RATE", r"0\.15"), ("ENC_FOLLOW", r"0\.0"), ("ENC_MIS_SEQ", r"0\.0")):
        gs.until(rf"{name}\s+{value}", 10, f"MAVProxy to show {name}", watch)

    gs.until(r"AP: phase climb -> encircle", 60, "the engagement in MAVProxy's message panel", watch)
    gs.command("param set ENC_RADIUS 3")
    wait_for(lambda: "accepted ENC_RADIUS = 3 from 255/" in daemon.log(), 20, "the daemon to take ENC_RADIUS 3", watch=(*watch, gs.proc))
    gs.until(r"ENC_RADIUS\s+3\.0\b", 20, "MAVProxy to read ENC_RADIUS 3 back", watch, resend="param show ENC_RADIUS")
    wait_for(lambda: re.search(r"status: phase encircle; .*mission 1 \(from 1\): r 3\.00 m", daemon.log()) is not None, 30,
             "the daemon to fly mission 1 on the 3 m circle", watch=(*watch, gs.proc))

    gs.command("param set ENC_RADIUS -1")
    gs.until(r"AP: refused: radius: -1 m is outside mission\.limits \[1, 30\] m", 20, "the refusal in MAVProxy's message panel", watch)

    assert daemon.stop() == 0
    gs.until(r"AP: phase encircle -> stopping", 20, "the hand-back in MAVProxy's message panel", (vehicle,))
    gs.stop()
    assert vehicle.stop() == 0
    stats = final_stats(daemon, "companion")
    m = stats["mission"]
    assert m["seq"] == 1 and m["update_accepted"] == 1 and m["update_refused"] >= 1, m
    assert m["ftp_nak"] >= 1 and m["param_lists"] >= 1, m
    print("MAVProxy's message panel:\n" + "\n".join(line for line in gs.out().splitlines() if "AP: " in line))
