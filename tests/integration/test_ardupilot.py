"""The ArduPilot Copter profile, and what the daemon never sends: separate processes, real UDP, real MAVLink."""

import os
import socket
import time

import pytest

from companion import autopilots
from companion.link import codec
from companion.link.codec import M, Codec, Command, PositionTarget
from tests.integration.harness import Peer, final_stats, free_udp_ports, wait_for
from tests.integration.test_daemon import daemon_config

pytestmark = pytest.mark.timeout(180)


def setpoint_times(tlog):
    """Wall times at which the daemon sent SET_POSITION_TARGET_LOCAL_NED (from its tlog)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog), dialect="common")
    out = []
    while (m := mlog.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        out.append((m._timestamp, m.type_mask))
    return out


def play_flight_controller(d, sysid: int, vport: int, autopilot, done, position=(0.0, 0.0),
                           positions: bool = True, watch_after_s: float = 0.0, timeout_s: float = 30.0) -> list:
    """The test as the daemon's flight controller, on its vehicle port: a 1 Hz HEARTBEAT of
    ``autopilot`` (an id, or a callable giving the id now) and, with ``positions``, 20 Hz
    LOCAL_POSITION_NED (everything a daemon could want), until ``done()`` holds and then
    ``watch_after_s`` longer.  Returns all the daemon sent, as (monotonic time, message)."""
    fc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fc.bind(("127.0.0.1", 0))
    fc.settimeout(0.02)
    me, rx = Codec(sysid, 1), Codec(255, 190)
    got, k, done_at = [], 0, None
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if k % 20 == 0:
                ap = autopilot() if callable(autopilot) else autopilot
                fc.sendto(me.heartbeat(M.MAV_TYPE_QUADROTOR, ap, 1, 0, M.MAV_STATE_STANDBY), ("127.0.0.1", vport))
            if positions:
                fc.sendto(me.local_position(k * 50, *position, 0.0, 0.0, 0.0, 0.0), ("127.0.0.1", vport))
            k += 1
            try:
                while True:
                    data = fc.recv(65536)
                    got.extend((time.monotonic(), m) for m in rx.decode(data))
            except socket.timeout:
                pass
            if done_at is None and done():
                done_at = time.monotonic()
            if done_at is not None and time.monotonic() - done_at >= watch_after_s:
                break
    finally:
        fc.close()
    assert done_at is not None, f"timed out playing the flight controller:\n{d.log()[-2000:]}"
    return got


def commands_in(got, command=None) -> list:
    return [m for _, m in got if isinstance(m, Command) and (command is None or m.command == command)]


def test_guided_arm_retries_takeoff_encircle_then_loiter_override_stops_setpoints(procs, tmp_path):
    """Over real UDP: auto is the trajectory interface for ArduCopter (position + velocity +
    acceleration, 0x0C00).  (Both interfaces, and the rest of the policy, on a fake clock: tests/test_policy.py.)"""
    interface = "auto"
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    tlog = tmp_path / "ardu.tlog"
    try:
        v = procs.sim_vehicle(4, vport, "--autopilot", "ardupilot", "--start=2.0,0.0", gcs_port=gcs_port, speedup=2.0)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, command_retry_interval_s=0.5, interface=interface)
        d = procs.spawn("companion-4", "-m", "companion", "--sysid", "4", "--config", str(cfg), "--tlog", str(tlog))
        wait_for(lambda: "phase climb -> encircle" in d.log(), 60, "the daemon to engage an ArduCopter", watch=(v, d))
        log = d.log()
        assert "autopilot profile ardupilot: control mode GUIDED" in log
        assert "request GUIDED (attempt 1/" in log and "confirmed by heartbeat" in log
        # the emulated EKF refuses arming for 8 s of its clock: the daemon retries, it does not give up
        assert "arm (attempt 2/" in log and "vehicle says: PreArm: Need Position Estimate" in log
        assert "take off to 2 m: confirmed by altitude" in log
        assert gcs.mode(4) == "GUIDED" and gcs.armed(4)
        wait_for(lambda: abs(gcs.get(4).position.down_m + 2.0) < 0.2, 20, "the vehicle at 2 m")

        # The pilot switches to LOITER: the daemon stops its setpoints and stays out.
        gcs.send(gcs.codec.command_long(4, 1, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_LOITER))
        wait_for(lambda: "phase encircle -> pilot" in d.log(), 10, "the daemon to yield", watch=(v, d))
        t_yield = time.time()
        n0 = len(gcs.get(4).positions)
        wait_for(lambda: len(gcs.get(4).positions) >= n0 + 100, 10, "more telemetry")
        assert gcs.mode(4) == "LOITER"
        assert d.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    sent = setpoint_times(tlog)
    expected = autopilots.ARDUCOPTER.type_mask if interface == "position" else codec.TYPE_MASK_POSITION_VELOCITY_ACCEL
    assert sent and all(mask == expected for _, mask in sent)  # 0x0FF8 / 0x0C00, never mixed
    assert sent[-1][0] < t_yield + 0.1  # nothing sent after the pilot took over
    vs = final_stats(v, "sim-vehicle")
    # every mode the daemon asked for was an ArduCopter mode: GUIDED; never PX4's OFFBOARD (6 = RTL here)
    assert {(b, m) for _, b, m, _ in vs["mode_requests"]} == {(1, autopilots.COPTER_GUIDED), (1, autopilots.COPTER_LOITER)}
    assert [m for _, _, m, _ in vs["mode_requests"]].count(autopilots.COPTER_LOITER) == 1  # the pilot's, from the GCS
    assert vs["autopilot_events"]["takeoffs"] == 1 and vs["autopilot_events"]["arm_refused_need_position_estimate"] >= 1
    assert "RTL" not in [m for _, m in vs["mode_log"]]


def test_a_heartbeat_that_changes_autopilot_stops_every_command(procs, tmp_path):
    """PX4 at first (the daemon picks the PX4 profile and asks for OFFBOARD, which the stand-in never
    grants), then the same component says ArduPilot: its modes can no longer be read with PX4's
    numbers (PX4's OFFBOARD is ArduCopter's RTL), so the daemon must stop commanding at once."""
    base = free_udp_ports(2)
    vport, bus_port = base, base + 1
    cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, command_retry_interval_s=0.3, command_retries=50)
    d = procs.spawn("companion-10", "-m", "companion", "--sysid", "10", "--config", str(cfg))
    switched = []

    def autopilot():
        if not switched and "request OFFBOARD (attempt 2/" in d.log():
            switched.append(time.monotonic())
        return M.MAV_AUTOPILOT_ARDUPILOTMEGA if switched else M.MAV_AUTOPILOT_PX4

    got = play_flight_controller(d, 10, vport, autopilot, lambda: "-> refused" in d.log(), watch_after_s=2.0)
    assert "HEARTBEAT now says autopilot 3, not px4" in d.log()
    assert d.stop() == 0
    t_switch = switched[0]
    late = [(t, m) for t, m in got if isinstance(m, (Command, PositionTarget)) and t > t_switch + 1.5]
    assert not late, late[:3]  # within a heartbeat period of the change: nothing more
    assert len(commands_in(got, M.MAV_CMD_DO_SET_MODE)) >= 2
    assert final_stats(d, "companion")["stats"]["heartbeat_autopilot_changed"] >= 1


