"""MAVSDK (an independent MAVLink client) flies ``sim-vehicle`` as if it were PX4.

Real processes, real UDP, no mocks: one ``python -m sim_vehicle`` subprocess,
and MAVSDK-Python 4.x (the ctypes binding of the C++ library, asyncio API)
connecting to it with ``udpin://``.  It reads telemetry, starts offboard,
arms, and flies a position setpoint until the vehicle has settled on it.

Every wait polls a condition until a deadline; nothing sleeps hoping.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("mavsdk", minversion="4.0")  # 3.x is the gRPC MAVSDK-Python, another API

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, OffboardResult, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

from companion import processes  # noqa: E402
from tests.integration.harness import free_udp_ports  # noqa: E402

pytestmark = pytest.mark.timeout(120)

REPO = Path(__file__).resolve().parents[2]
SYSID = 1
START_N, START_E = 1.0, 2.0
HOVER_D = -2.0
GOAL = (3.0, 0.0, HOVER_D)
H_TOL_M, V_TOL_M = 0.10, 0.15


class SimVehicle:
    """One ``sim-vehicle`` subprocess; ``stop()`` is idempotent and never leaves it running."""

    def __init__(self, port: int, log_path: Path) -> None:
        self.port, self.log_path = port, log_path
        argv = [sys.executable, "-m", "sim_vehicle", "--sysid", str(SYSID), "--offboard", f"127.0.0.1:{port}",
                "--gcs", "off", "--speedup", "1", f"--start={START_N},{START_E}"]
        self.popen = processes.spawn(argv, log_path, cwd=REPO)

    def stop(self, timeout_s: float = 15.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise AssertionError(f"sim-vehicle did not exit within {timeout_s:g} s of SIGTERM")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def final_stats(self) -> dict:
        lines = [ln for ln in self.log().splitlines() if ln.startswith("sim-vehicle stats ")]
        assert lines, "no final stats line in the sim-vehicle log:\n" + self.log()[-3000:]
        return json.loads(lines[-1].removeprefix("sim-vehicle stats "))


@pytest.fixture
def sim_vehicle(tmp_path):
    v = SimVehicle(free_udp_ports(1), tmp_path / "sim-vehicle.log")
    try:
        yield v
    finally:
        if v.popen.poll() is None:
            try:
                v.stop()
            except AssertionError:
                pass  # killed; the test's own failure (if any) is the one to report
        assert v.popen.poll() is not None, "sim-vehicle left running"


async def _until(pred, timeout_s: float, what: str, poll_s: float = 0.1):
    """Await ``pred()`` (an async callable) until it returns a truthy value, or fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        last = await pred()
        if last:
            return last
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(poll_s)


async def _first_position(tel: TelemetryAsync, timeout_s: float):
    # The getter returns NaNs until the first LOCAL_POSITION_NED: take the first streamed sample.
    async with asyncio.timeout(timeout_s):
        async for pv in tel.subscribe_position_velocity_ned():
            return pv


async def _start_offboard(off: OffboardAsync, hold: PositionNedYaw, timeout_s: float) -> int:
    """offboard.start() until accepted; returns the number of attempts.

    The emulator (like PX4) DENIES OFFBOARD until setpoints have streamed for
    1 s, and MAVSDK stops its 20 Hz setpoint stream when a heartbeat shows no
    OFFBOARD more than 3 s after the last start() (start() then answers
    NO_SETPOINT_SET).  So each attempt re-sets the setpoint (restarting the
    stream if it was dropped) and a denied attempt is retried after a short
    back-off, within a bounded time.
    """
    retryable = {OffboardResult.COMMAND_DENIED, OffboardResult.NO_SETPOINT_SET, OffboardResult.TIMEOUT}
    deadline = time.monotonic() + timeout_s
    results = []
    while True:
        await off.set_position_ned(hold)
        try:
            await off.start()
            return len(results) + 1
        except OffboardError as exc:
            results.append(exc.result)
            if exc.result not in retryable or time.monotonic() >= deadline:
                raise AssertionError(f"offboard.start() not accepted; results so far: {[r.name for r in results]}") from exc
        await asyncio.sleep(0.25)


def _errors(p, goal) -> tuple[float, float]:
    return math.hypot(p.north_m - goal[0], p.east_m - goal[1]), abs(p.down_m - goal[2])


async def _fly(port: int) -> dict:
    facts: dict = {}
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK found no autopilot"
        facts["sysid"] = await system.get_system_id()
        facts["autopilot"] = (await system.autopilot_type()).name
        facts["vehicle"] = (await system.vehicle_type()).name

        tel, off, act = TelemetryAsync(system), OffboardAsync(system), ActionAsync(system)

        # 1. Telemetry: position_velocity_ned from LOCAL_POSITION_NED, at the start position, landed.
        pv = await _first_position(tel, 10.0)
        facts["start"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        facts["mode_before"] = (await tel.flight_mode()).name
        facts["armed_before"] = await tel.armed()

        # 2. Arm (PX4 order: arm, set a setpoint, start offboard; this emulator accepts arming in any mode).
        await act.arm()
        facts["armed"] = await _until(tel.armed, 10.0, "telemetry armed")

        # 3. Offboard: hold here, 2 m up; retried until the emulator has seen 1 s of setpoints.
        hold = PositionNedYaw(START_N, START_E, HOVER_D, 0.0)
        facts["start_attempts"] = await _start_offboard(off, hold, 10.0)
        facts["offboard_active"] = await off.is_active()

        async def in_offboard():
            return await tel.flight_mode() == FlightMode.OFFBOARD

        await _until(in_offboard, 10.0, "telemetry flight_mode OFFBOARD")  # HEARTBEAT is 1 Hz
        facts["mode"] = (await tel.flight_mode()).name

        # 4. Fly to the goal and stay within tolerance for 1 s (it overshoots ~12 % on the way).
        await off.set_position_ned(PositionNedYaw(*GOAL, 0.0))
        t0 = time.monotonic()
        inside_since = None
        best = (math.inf, math.inf)
        try:
            async with asyncio.timeout(30.0):
                async for pv in tel.subscribe_position_velocity_ned():
                    h, v = _errors(pv.position, GOAL)
                    best = min(best, (h, v))
                    now = time.monotonic()
                    if h <= H_TOL_M and v <= V_TOL_M:
                        inside_since = inside_since or now
                        if now - inside_since >= 1.0:
                            break
                    else:
                        inside_since = None
        except TimeoutError:
            raise AssertionError(f"not settled within tolerance of {GOAL} in 30 s; closest (h, v) {best}") from None
        facts["settled_after_s"] = inside_since - t0
        facts["final"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        facts["final_errors"] = _errors(pv.position, GOAL)
        facts["mode_after"] = (await tel.flight_mode()).name
        facts["best"] = best
    return facts


def test_mavsdk_flies_sim_vehicle_in_offboard(sim_vehicle):
    t0 = time.monotonic()
    try:
        facts = asyncio.run(_fly(sim_vehicle.port))
    except BaseException:
        print(sim_vehicle.log()[-4000:])
        raise
    finally:
        rc = sim_vehicle.stop()
    print("mavsdk facts:", facts, f"total {time.monotonic() - t0:.1f} s")

    assert facts["sysid"] == SYSID
    assert (facts["autopilot"], facts["vehicle"]) == ("PX4", "MULTICOPTER")
    n, e, d = facts["start"]
    assert n == pytest.approx(START_N, abs=0.05) and e == pytest.approx(START_E, abs=0.05)
    assert d == pytest.approx(0.0, abs=0.05)
    assert (facts["mode_before"], facts["armed_before"]) == ("HOLD", False)
    assert facts["armed"] is True
    assert facts["offboard_active"] is True
    assert facts["mode"] == "OFFBOARD"
    h, v = facts["final_errors"]
    assert h <= H_TOL_M and v <= V_TOL_M, facts
    assert facts["mode_after"] == "OFFBOARD"

    # The emulator's side of the story: clean exit, OFFBOARD entered once, never lost.
    assert rc == 0, sim_vehicle.log()[-3000:]
    stats = sim_vehicle.final_stats()
    assert [m for _, m in stats["mode_log"]] == ["ARMED", "OFFBOARD"], stats
    ev = stats["autopilot_events"]
    assert ev.get("offboard_lost_failover", 0) == 0, stats
    assert ev.get("setpoint_unsupported_mask", 0) == 0 and ev.get("setpoint_bad_frame", 0) == 0, stats
    # ARM_DISARM (400) and DO_SET_MODE (176) ACCEPTED (MAVSDK may resend a command whose ACK is late)
    assert stats["stats"].get("cmd_400_0", 0) >= 1 and stats["stats"].get("cmd_176_0", 0) >= 1, stats
    assert not any(stats["rx_errors"].values()), stats
    assert "Traceback" not in sim_vehicle.log()
