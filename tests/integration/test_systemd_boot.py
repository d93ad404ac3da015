"""The flight install under a real systemd: a minimal Debian booted with systemd-nspawn.

``make systemd-test`` (marker ``systemd_boot``; ``make test`` deselects it). The
module's fixture (``tests/integration/nspawn.py``) debootstraps a Debian 12
root once (cached between runs), copies it, installs this checkout in the
copy by running the README's own **Install** block with chroot (sysusers,
``python3 -m venv /opt/companion/venv``, ``pip install`` of the checkout with
no extras, configs into /etc/companion, units into /etc/systemd/system),
enables ``sim-vehicle@1`` and ``companion@1`` and boots it: systemd is PID 1,
the network is the container's own loopback. Then, in order:

- READY and STATUS: ``companion@1`` is active (a Type=notify service is not
  before READY=1) and its StatusText reaches "phase encircle, team 1";
- the vehicle encircles, judged from the vehicle's own GCS stream (its truth,
  not the daemon's view), heard by ``gcs_listen.py`` in the container's network
  namespace: OFFBOARD, armed, at the configured altitude, on the circle, at
  the configured angular rate;
- the running daemon's confinement, read from its /proc: user and groups,
  NoNewPrivs, seccomp, no capabilities, the read-only system and the writable
  directories, hidden homes;
- ``systemd-analyze security companion@1.service`` inside: the exposure figure
  (<= 2.5, as ``make units`` checks offline on the host);
- SIGSTOP of the daemon's main process: systemd's watchdog aborts it (the
  journal shows the timeout and faulthandler's stacks), restarts it
  (NRestarts + 1), the vehicle holds meanwhile (its failover) and never lands,
  and the new daemon takes it back to encircling;
- ``systemctl stop companion@1``: result success, exit 0, no kill; the vehicle
  holds in AUTO.LOITER, armed, at altitude; the emulator's final stats agree.

Every wait polls a condition with a deadline. The container is powered off
(or killed) and its run directory removed whatever happens; the journal and
console are kept in pytest's temporary directory (the path is printed).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests import systemd_units
from tests.integration import nspawn

pytestmark = [
    pytest.mark.systemd_boot,
    pytest.mark.skipif(nspawn.unavailable() is not None, reason=f"systemd boot test: {nspawn.unavailable()}"),
    pytest.mark.timeout(1800),  # the first test carries the fixture: debootstrap and pip on a slow mirror
]

UNIT = "companion@1"
VEHICLE_UNIT = "sim-vehicle@1"
ENCIRCLING = "phase encircle, team 1"
# The cascaded plant flies on an estimate that wanders from its truth (docs/emulator.md: 1.90-2.07 m over 10
# seeds on the 2 m circle); measured here 1.91-2.03 m over 5 s windows.
RADIUS_TOL_M = 0.15
ALTITUDE_TOL_M = 0.20
RATE_TOL_RAD_S = 0.015  # measured 0.1467-0.1549 over 5 s windows at 0.15
WINDOW_S = 5.0


def log(msg: str) -> None:
    print(f"systemd-boot: {msg}", flush=True)


def wait_until(check, timeout_s: float, what: str, poll_s: float = 0.5):
    """Poll ``check() -> (ok, detail)`` until ok; fail at the deadline with the last detail."""
    deadline = time.monotonic() + timeout_s
    detail = None
    while True:
        ok, detail = check()
        if ok:
            return detail
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}; last: {detail}")
        time.sleep(poll_s)


@pytest.fixture(scope="module")
def booted(tmp_path_factory):
    run = tmp_path_factory.mktemp("systemd-boot")
    logdir = run / "logs"
    logdir.mkdir()
    root = run / "root"
    container = None
    failed = True
    try:
        t0 = time.monotonic()
        base, reused = nspawn.base_root(logdir / "debootstrap.log")
        log(f"Debian {nspawn.SUITE} root {'reused from the cache' if reused else 'debootstrapped'} ({base}): "
            f"{time.monotonic() - t0:.1f} s")
        for step, dt in nspawn.install(base, root, logdir / "install.log", (VEHICLE_UNIT, UNIT)).items():
            log(f"{step}: {dt:.1f} s")
        venv = root / "opt/companion/venv"
        assert (venv / "bin/companion").exists() and (venv / "bin/sim-vehicle").exists()
        assert not (venv / "bin/pytest").exists(), "the flight install must not pull the test extras"
        container = nspawn.Container(root, logdir, f"companion-boot-{os.getpid()}")
        container.booted_at = t0 = time.monotonic()
        container.boot()

        def booted_up():
            r = container.run("systemctl", "is-system-running", timeout_s=20, check=False)
            state = r.stdout.strip()
            return state in ("running", "degraded"), state or r.stderr.strip()

        state = wait_until(booted_up, 180, "the container's boot to finish")
        log(f"boot (systemd-nspawn to is-system-running = {state}): {time.monotonic() - t0:.1f} s")
        if state == "degraded":
            log("failed units: " + container.run("systemctl", "--failed", "--no-legend", check=False).stdout.strip())
        container.config = yaml.safe_load((root / "etc/companion/companion.yaml").read_text())
        failed = False
        yield container
    finally:
        problems = container.close() if container is not None else []
        problems += [f"mount left: {m}" for m in nspawn.umount_all_under(run)]
        shutil.rmtree(root, ignore_errors=True)
        log(f"container torn down; logs (journal, console, debootstrap, install) in {logdir}")
        if problems and not failed:
            raise AssertionError("; ".join(problems))


def _show(c, *props):
    return c.show(UNIT, *props)


def _encircling_status(c):
    s = _show(c, "ActiveState", "StatusText", "MainPID")
    return s.get("ActiveState") == "active" and s.get("StatusText") == ENCIRCLING, s


def orbit_problems(heard: dict, cfg: dict) -> list[str]:
    """Why what the vehicle said in one window is not encircling ([] if it is)."""
    mission, altitude = cfg["mission"], cfg["vehicle"]["altitude_m"]
    hb, pos = heard["heartbeats"], heard["positions"]
    problems = []
    if len(hb) < 2:
        problems.append(f"{len(hb)} heartbeats")
    elif any((h[3], h[4]) != ("OFFBOARD", True) for h in hb):
        problems.append(f"modes {sorted({(h[3], h[4]) for h in hb})}")
    if len(pos) < 100:
        return problems + [f"{len(pos)} positions"]
    p = np.array(pos)
    t, n, e = p[:, 0], p[:, 1] - mission["target"]["north_m"], p[:, 2] - mission["target"]["east_m"]
    if t[-1] - t[0] < WINDOW_S - 1.0:
        problems.append(f"only {t[-1] - t[0]:.1f} s of positions")
    r = np.hypot(n, e)
    if np.max(np.abs(r - mission["radius_m"])) > RADIUS_TOL_M:
        problems.append(f"radius {r.min():.3f}-{r.max():.3f} m")
    alt = -p[:, 3]
    if np.max(np.abs(alt - altitude)) > ALTITUDE_TOL_M:
        problems.append(f"altitude {alt.min():.2f}-{alt.max():.2f} m")
    rate = np.polyfit(t - t[0], np.unwrap(np.arctan2(e, n)), 1)[0]
    if abs(rate - mission["rate_rad_s"]) > RATE_TOL_RAD_S:
        problems.append(f"rate {rate:.4f} rad/s")
    return problems or [f"ok: radius {r.min():.3f}-{r.max():.3f} m, altitude {alt.min():.2f}-{alt.max():.2f} m, "
                        f"rate {rate:.4f} rad/s over {t[-1] - t[0]:.1f} s"]


def wait_encircling(c, timeout_s: float = 120.0) -> str:
    def window():
        res = orbit_problems(c.listen(WINDOW_S), c.config)
        return res[0].startswith("ok:"), res

    return wait_until(window, timeout_s, "the vehicle to encircle (its GCS stream)", poll_s=0)[0]


def test_ready_then_status_encircle(booted):
    c = booted
    s = _show(c, "Type", "NotifyAccess", "WatchdogUSec", "ActiveState")
    assert (s["Type"], s["NotifyAccess"], s["WatchdogUSec"]) == ("notify", "main", "5s"), s
    wait_until(lambda: _encircling_status(c), 120, f"{UNIT} active with STATUS {ENCIRCLING!r}")
    log(f"{UNIT} active, STATUS {ENCIRCLING!r}: {time.monotonic() - c.booted_at:.1f} s after the boot started")
    j = c.journal(UNIT)
    assert "systemd notified: ready; watchdog 5 s" in j, j[-3000:]
    assert re.search(r"Started companion@1\.service", j), j[-3000:]
    status_lines = [line for line in j.splitlines() if "status: phase encircle" in line]
    if status_lines:
        log("the daemon's last status line: " + status_lines[-1].split("INFO companion.daemon: ", 1)[-1])


def test_vehicle_encircles(booted):
    c = booted
    wait_until(lambda: _encircling_status(c), 120, f"{UNIT} encircling")
    t0 = time.monotonic()
    log(f"vehicle encircling (GCS stream, {WINDOW_S:g} s window): {wait_encircling(c)}; "
        f"{time.monotonic() - t0:.1f} s of listening")


def test_security_exposure_inside(booted):
    r = booted.run("systemd-analyze", "security", "--no-pager", f"{UNIT}.service", timeout_s=120, check=False)
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", r.stdout + r.stderr)
    assert m is not None, r.stdout[-3000:] + r.stderr[-3000:]
    exposure = float(m.group(1))
    version = booted.run("systemctl", "--version").stdout.splitlines()[0]
    log(f"systemd-analyze security {UNIT}.service (running, {version}): exposure {exposure}")
    assert exposure <= systemd_units.EXPOSURE_TARGET


def _proc(c, pid: int, name: str) -> str:
    return c.run("cat", f"/proc/{pid}/{name}").stdout


def test_the_daemon_runs_confined(booted):
    """What the hardening settings did to the running daemon, read from its /proc (not from the unit file)."""
    c = booted
    wait_until(lambda: _encircling_status(c), 120, f"{UNIT} encircling")
    pid = int(_show(c, "MainPID")["MainPID"])
    status = dict(line.split(":", 1) for line in _proc(c, pid, "status").splitlines() if ":" in line)
    status = {k: v.split() for k, v in status.items()}
    user = c.run("getent", "passwd", "companion").stdout.split(":")
    dialout = c.run("getent", "group", "dialout").stdout.split(":")[2]
    assert status["Uid"] == [user[2]] * 4 and status["Gid"] == [user[3]] * 4, (status["Uid"], status["Gid"])
    assert dialout in status["Groups"], status["Groups"]  # SupplementaryGroups=dialout: the serial ports
    assert status["NoNewPrivs"] == ["1"] and status["Seccomp"] == ["2"], (status["NoNewPrivs"], status["Seccomp"])
    for cap in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb"):
        assert int(status[cap][0], 16) == 0, (cap, status[cap])
    mounts = {}
    for line in _proc(c, pid, "mountinfo").splitlines():
        f = line.split()
        mounts[f[4]] = f[5].split(",")
    assert "ro" in mounts["/"], mounts["/"]  # ProtectSystem=strict
    for rw in ("/var/lib/companion/1", "/var/log/companion", "/tmp"):  # StateDirectory=companion/%i, LogsDirectory, PrivateTmp
        assert rw in mounts and "rw" in mounts[rw], (rw, mounts.get(rw))
    for hidden in ("/home", "/root", "/run/user"):  # ProtectHome=yes
        assert hidden in mounts, (hidden, sorted(mounts))
    cgroup = c.run("stat", "-fc", "%T", "/sys/fs/cgroup").stdout.strip()
    log(f"{UNIT} (pid {pid}) confined: uid {user[2]} (companion) + dialout, NoNewPrivs, seccomp filter on, no capabilities, "
        f"/ read-only, {len(mounts)} mounts; cgroup fs {cgroup}"
        + ("" if cgroup == "cgroup2fs" else " (cgroup v1: IPAddressDeny= and DevicePolicy= are not enforced here)"))


def test_watchdog_restarts_a_stalled_daemon(booted):
    c = booted
    wait_until(lambda: _encircling_status(c), 120, f"{UNIT} encircling")
    wait_encircling(c)
    before = _show(c, "MainPID", "NRestarts")
    old_pid, n0 = int(before["MainPID"]), int(before["NRestarts"])
    cursor = c.cursor()
    # Hears the vehicle through the stall and the restart: it ends once the vehicle has been held
    # and taken back (its HEARTBEATs, 1 Hz), or after 180 s.
    ear = c.listener(180.0, until_modes=("OFFBOARD", "AUTO.LOITER", "OFFBOARD"))
    heard = None
    try:
        c.run("systemctl", "kill", "--signal=SIGSTOP", "--kill-whom=main", UNIT)
        t0 = time.monotonic()

        def restarted():
            s = _show(c, "MainPID", "NRestarts", "ActiveState", "Result")
            return int(s.get("NRestarts", n0)) > n0 and int(s.get("MainPID", 0)) not in (0, old_pid), s

        s = wait_until(restarted, 60, "systemd's watchdog to restart the stopped daemon", poll_s=0.2)
        t_restart = time.monotonic() - t0
        wait_until(lambda: _encircling_status(c), 90, f"the restarted {UNIT} back to {ENCIRCLING!r}")
        t_back = time.monotonic() - t0
        heard = c.heard(ear, 30.0)
    finally:
        if heard is None:
            c.heard(ear, 0)
    assert int(s["NRestarts"]) == n0 + 1, s
    log(f"SIGSTOP -> restarted (pid {old_pid} -> {s['MainPID']}, NRestarts {n0} -> {s['NRestarts']}): {t_restart:.1f} s; "
        f"-> STATUS {ENCIRCLING!r} again: {t_back:.1f} s")
    j = c.journal(UNIT, after=cursor)
    for line in ("Watchdog timeout (limit 5s)!", "with signal SIGABRT", "Fatal Python error: Aborted",
                 "Failed with result 'watchdog'", "Scheduled restart job, restart counter is at"):
        assert line in j, f"{line!r} not in the journal:\n{j[-4000:]}"
    assert "vehicle armed and airborne in AUTO.LOITER: taking it back" in j and "arm (attempt" not in j, j[-4000:]
    # The vehicle's side: held by its offboard-loss failover while the daemon was frozen, never
    # disarmed or lower than half the altitude, then back in OFFBOARD.
    modes = [h[3] for h in heard["heartbeats"]]
    changes = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    assert changes == ["OFFBOARD", "AUTO.LOITER", "OFFBOARD"], changes
    assert all(h[4] for h in heard["heartbeats"]), "disarmed during the restart"
    alt = [-p[3] for p in heard["positions"]]
    assert alt and min(alt) > c.config["vehicle"]["altitude_m"] / 2, (min(alt, default=None), len(alt))
    log(f"the vehicle meanwhile: modes {' -> '.join(changes)}, armed throughout, altitude {min(alt):.2f}-{max(alt):.2f} m")
    t1 = time.monotonic()
    log(f"encircling again (GCS stream): {wait_encircling(c)}; {time.monotonic() - t0:.1f} s after SIGSTOP "
        f"({time.monotonic() - t1:.1f} s of listening)")


def test_stop_leaves_the_vehicle_holding(booted):
    c = booted
    wait_until(lambda: _encircling_status(c), 120, f"{UNIT} encircling")
    n0 = int(_show(c, "NRestarts")["NRestarts"])
    cursor = c.cursor()
    t0 = time.monotonic()
    c.run("systemctl", "stop", UNIT, timeout_s=60)
    t_stop = time.monotonic() - t0
    s = _show(c, "ActiveState", "Result", "ExecMainCode", "ExecMainStatus", "NRestarts")
    # ExecMainCode 1: CLD_EXITED (not killed by a signal)
    assert (s["ActiveState"], s["Result"], s["ExecMainCode"], s["ExecMainStatus"]) == ("inactive", "success", "1", "0"), s
    j = c.journal(UNIT, after=cursor)
    assert "vehicle holding in AUTO.LOITER" in j, j[-3000:]
    assert "Killing process" not in j and "SIGKILL" not in j and "Watchdog timeout" not in j, j[-3000:]
    log(f"systemctl stop {UNIT}: {t_stop:.1f} s, Result=success, exit 0")

    def holding():
        heard = c.listen(3.0)
        hb, pos = heard["heartbeats"], heard["positions"]
        if not hb or not pos:
            return False, f"{len(hb)} heartbeats, {len(pos)} positions"
        alt = [-p[3] for p in pos]
        speed = math.hypot(pos[-1][4], pos[-1][5])
        ok = (all((h[3], h[4]) == ("AUTO.LOITER", True) for h in hb)
              and max(abs(a - c.config["vehicle"]["altitude_m"]) for a in alt) <= ALTITUDE_TOL_M and speed < 0.2)
        return ok, f"modes {sorted({(h[3], h[4]) for h in hb})}, altitude {min(alt):.2f}-{max(alt):.2f} m, speed {speed:.3f} m/s"

    detail = wait_until(holding, 30, "the vehicle holding in AUTO.LOITER, armed, at altitude", poll_s=0)
    log(f"after the stop the vehicle: {detail}")
    assert _show(c, "ActiveState", "NRestarts") == {"ActiveState": "inactive", "NRestarts": str(n0)}, "restarted after a clean stop"
    # The emulator's own record, from its final stats line in the journal.
    c.run("systemctl", "stop", VEHICLE_UNIT, timeout_s=60)
    lines = [line for line in c.journal(VEHICLE_UNIT, fmt="cat").splitlines() if line.startswith("sim-vehicle stats ")]
    assert lines, "sim-vehicle printed no final stats"
    stats = json.loads(lines[-1][len("sim-vehicle stats "):])
    modes = [m for _, m in stats["mode_log"]]
    log(f"sim-vehicle's mode log: {' -> '.join(modes)}")
    assert "DISARMED" not in modes and [m for m in modes if m != "ARMED"][-1] == "AUTO.LOITER", modes
