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


@pytest.mark.parametrize("interface", ["auto", "position"])
def test_guided_arm_retries_takeoff_encircle_then_loiter_override_stops_setpoints(procs, tmp_path, interface):
    """auto is the trajectory interface for ArduCopter (position + velocity + acceleration, 0x0C00);
    position is the paper's FL path with ArduCopter's position-only mask (0x0FF8)."""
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


def test_guided_acked_but_not_taken_bounded_retries_never_arms(procs, tmp_path):
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    try:
        v = procs.sim_vehicle(5, vport, "--autopilot", "ardupilot", "--ack-mode-not-taken", gcs_port=gcs_port, speedup=2.0)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, command_retries=3, command_retry_interval_s=0.5)
        d = procs.spawn("companion-5", "-m", "companion", "--sysid", "5", "--config", str(cfg))
        wait_for(lambda: "phase request_mode -> refused" in d.log(), 30, "the daemon to give up", watch=(v, d))
        log = d.log()
        assert log.count("request GUIDED (attempt") == 3
        assert "heartbeat does not show it yet (ACK: ACCEPTED)" in log
        assert "arm (attempt" not in log
        assert gcs.mode(5) == "STABILIZE" and not gcs.armed(5)
        assert d.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    vs = final_stats(v, "sim-vehicle")
    assert [(b, m, sub) for _, b, m, sub in vs["mode_requests"]] == [(1, autopilots.COPTER_GUIDED, 0)] * 3


def test_guided_acked_but_not_taken_twice_is_retried_until_the_heartbeat_shows_it(procs, tmp_path):
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    try:
        v = procs.sim_vehicle(13, vport, "--autopilot", "ardupilot", "--ack-mode-not-taken", "2", gcs_port=gcs_port, speedup=2.0)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, command_retries=5, command_retry_interval_s=0.5)
        d = procs.spawn("companion-13", "-m", "companion", "--sysid", "13", "--config", str(cfg))
        wait_for(lambda: "phase request_mode -> arm" in d.log(), 30, "GUIDED to be confirmed", watch=(v, d))
        log = d.log()
        assert log.count("request GUIDED (attempt") == 3 and log.count("heartbeat does not show it yet (ACK: ACCEPTED)") == 2
        assert "request GUIDED: confirmed by heartbeat" in log
        wait_for(lambda: gcs.mode(13) == "GUIDED", 5, "the GCS to see GUIDED")
        assert d.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    vs = final_stats(v, "sim-vehicle")
    assert vs["autopilot_events"]["mode_change_acked_not_taken"] == 2
    assert [m for _, m in vs["mode_log"]][0] == "GUIDED"


def test_configured_px4_but_vehicle_is_ardupilot_refuses_and_sends_no_command(procs, tmp_path):
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    v = procs.sim_vehicle(6, vport, "--autopilot", "ardupilot", gcs_port=None, speedup=2.0)
    cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, autopilot="px4")
    d = procs.spawn("companion-6", "-m", "companion", "--sysid", "6", "--config", str(cfg))
    wait_for(lambda: "-> refused" in d.log(), 30, "the daemon to refuse", watch=(v, d))
    assert "configured vehicle.autopilot: px4, but the HEARTBEAT says ardupilot; sending no commands" in d.log()
    wait_for(lambda: d.log().count("status: phase refused") >= 2, 10, "two more status lines")
    assert d.stop() == 0
    assert v.stop() == 0
    vs = final_stats(v, "sim-vehicle")
    assert vs["mode_requests"] == [] and not [k for k in vs["stats"] if k.startswith("cmd_")]
    assert vs["stats"]["heartbeats_in"] >= 1  # the daemon was heard: it just commanded nothing


def test_unknown_autopilot_gets_no_command_at_all(procs, tmp_path):
    """The test plays an autopilot the daemon has no profile for (MAV_AUTOPILOT_GENERIC) and records everything it gets."""
    base = free_udp_ports(2)
    vport, bus_port = base, base + 1
    cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port)
    d = procs.spawn("companion-7", "-m", "companion", "--sysid", "7", "--config", str(cfg))
    got = play_flight_controller(d, 7, vport, M.MAV_AUTOPILOT_GENERIC, lambda: "-> refused" in d.log(), watch_after_s=3.0)
    assert "autopilot 0 has no profile" in d.log()
    assert d.stop() == 0
    commands = commands_in(got)
    # Only REQUEST_MESSAGE(HEARTBEAT) may have gone out, and only before the first heartbeat was read.
    assert all(c.command == M.MAV_CMD_REQUEST_MESSAGE for c in commands), commands
    assert not [m for _, m in got if isinstance(m, PositionTarget)]
    assert final_stats(d, "companion")["phase"] in ("refused", "stopping")


def test_missing_position_stream_is_noticed_and_asked_for_again(procs, tmp_path):
    """The test plays a flight controller that sends HEARTBEAT but no LOCAL_POSITION_NED and never
    answers the stream request (it does not reach the autopilot): the daemon asks at its rate with
    SET_MESSAGE_INTERVAL, warns, asks again, a bounded number of times, says it is an error, and
    engages nothing."""
    base = free_udp_ports(2)
    vport, bus_port = base, base + 1
    cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, stream_timeout_s=0.5, command_retries=3,
                        position_rate_hz=40)
    d = procs.spawn("companion-8", "-m", "companion", "--sysid", "8", "--config", str(cfg))
    got = play_flight_controller(d, 8, vport, M.MAV_AUTOPILOT_ARDUPILOTMEGA, lambda: "after 3 requests" in d.log(),
                                 positions=False)
    log = d.log()
    assert ("ERROR companion.engagement: no LOCAL_POSITION_NED and no answer after 3 requests: the request does not reach "
            "the autopilot, or this is not its companion link; nothing engaged") in log
    assert log.count("no LOCAL_POSITION_NED 0.5 s after asking and no answer (attempt") == 2
    assert d.stop() == 0
    commands = commands_in(got)
    asks = [c for c in commands if c.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert len(asks) == 3 and all(c.params[:2] == (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 25_000) for c in asks)  # 40 Hz
    assert all(c.command == M.MAV_CMD_SET_MESSAGE_INTERVAL for c in commands)  # no mode, no arming
    assert final_stats(d, "companion")["stats"]["position_stream_missing"] == 3


def test_waiting_for_the_ekf_origin_is_a_normal_state_not_an_error(procs, tmp_path):
    """ArduPilot accepts the stream request but sends no LOCAL_POSITION_NED until its EKF has an
    origin (25-40 s after boot on the real SITL).  The test plays such a flight controller: it ACKs
    SET_MESSAGE_INTERVAL at once and starts positions 6 s later.  The daemon asks once, says what it
    waits for (INFO, repeated), logs no warning or error, and engages once positions come."""
    base = free_udp_ports(2)
    vport, bus_port = base, base + 1
    cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, stream_timeout_s=1.0, command_retries=3,
                        stream_wait_report_s=2.0)
    d = procs.spawn("companion-9", "-m", "companion", "--sysid", "9", "--config", str(cfg))
    fc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fc.bind(("127.0.0.1", 0))
    fc.settimeout(0.02)
    me, rx = Codec(9, 1), Codec(255, 190)
    got, positions_from, k = [], None, 0
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 40:
            now = time.monotonic()
            if k % 20 == 0:
                fc.sendto(me.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, 0, M.MAV_STATE_STANDBY), ("127.0.0.1", vport))
            if positions_from is not None and now >= positions_from:
                fc.sendto(me.local_position(k * 50, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), ("127.0.0.1", vport))
            k += 1
            try:
                while True:
                    for m in rx.decode(fc.recv(65536)):
                        got.append((now, m))
                        if isinstance(m, Command):
                            fc.sendto(me.command_ack(m.command, M.MAV_RESULT_ACCEPTED, 9, 191), ("127.0.0.1", vport))
                            if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and positions_from is None:
                                positions_from = now + 6.0  # the EKF gets its origin
            except socket.timeout:
                pass
            if any(isinstance(m, Command) and m.command == M.MAV_CMD_DO_SET_MODE for _, m in got):
                break
    finally:
        fc.close()
    log = d.log()
    assert d.stop() == 0
    asks = commands_in(got, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert len(asks) == 1, asks  # accepted: nothing to ask again
    assert "the autopilot accepted the LOCAL_POSITION_NED stream (50 Hz); waiting for its EKF to have an origin" in log
    assert log.count("waiting for the EKF origin: no local position yet") >= 2
    assert "LOCAL_POSITION_NED arriving" in log
    assert [c.params[:2] for c in commands_in(got, M.MAV_CMD_DO_SET_MODE)][0] == (1, autopilots.COPTER_GUIDED)
    assert not [line for line in log.splitlines() if " WARNING " in line or " ERROR " in line], log


def test_missing_gps_origin_is_asked_for_a_bounded_number_of_times(procs, tmp_path):
    """A latitude/longitude target and a flight controller that never answers GPS_GLOBAL_ORIGIN:
    bounded requests, a clear error, nothing engaged (no mode, no arming, no setpoint)."""
    base = free_udp_ports(2)
    vport, bus_port = base, base + 1
    p = tmp_path / "companion.yaml"
    p.write_text(daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, command_retries=3,
                               command_retry_interval_s=0.3).read_text()
                 + "mission:\n  target: {lat_deg: 47.3979, lon_deg: 8.5459}\n")
    d = procs.spawn("companion-9", "-m", "companion", "--sysid", "9", "--config", str(p))
    got = play_flight_controller(d, 9, vport, M.MAV_AUTOPILOT_PX4, lambda: "no GPS_GLOBAL_ORIGIN after 3 requests" in d.log(),
                                 position=(1.0, 2.0))
    assert "the lat/lon target cannot be placed; nothing engaged" in d.log()
    assert "phase wait_position -> wait_origin" in d.log() and "-> prestream" not in d.log()
    assert d.stop() == 0
    commands = commands_in(got)
    origin_asks = [c for c in commands if c.command == M.MAV_CMD_REQUEST_MESSAGE and c.params[0] == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN]
    assert len(origin_asks) == 3
    assert not [c for c in commands if c.command in (M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM)]
    assert not [m for _, m in got if isinstance(m, PositionTarget)]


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


def test_a_restarted_daemon_leaves_a_copter_the_pilot_flies(procs, tmp_path):
    """ArduCopter airborne in LOITER (the pilot's mode; GUIDED targets never time out, so this is
    never our own failover): a daemon starting now must not take it (hands_off), nor send any mode."""
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    try:
        v = procs.sim_vehicle(11, vport, "--autopilot", "ardupilot", "--start=2.0,0.0", gcs_port=gcs_port, speedup=2.0)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, command_retry_interval_s=0.5)
        d = procs.spawn("companion-11", "-m", "companion", "--sysid", "11", "--config", str(cfg))
        wait_for(lambda: "phase climb -> encircle" in d.log(), 60, "the first daemon to fly", watch=(v, d))
        d.popen.kill()
        d.popen.wait()
        gcs.send(gcs.codec.command_long(11, 1, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_LOITER))  # the pilot takes it
        wait_for(lambda: gcs.mode(11) == "LOITER", 10, "LOITER")
        d2 = procs.spawn("companion-11-restarted", "-m", "companion", "--sysid", "11", "--config", str(cfg))
        wait_for(lambda: "-> pilot" in d2.log(), 30, "the restarted daemon to leave the copter alone", watch=(v, d2))
        n0 = len(gcs.get(11).positions)
        wait_for(lambda: len(gcs.get(11).positions) >= n0 + 100, 10, "2 s more flight")
        assert gcs.mode(11) == "LOITER" and gcs.armed(11)
        assert d2.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    assert "request GUIDED" not in d2.log()
    modes = [m for _, _, m, _ in final_stats(v, "sim-vehicle")["mode_requests"]]
    assert modes == [autopilots.COPTER_GUIDED, autopilots.COPTER_LOITER]  # the first daemon's, then the pilot's


def test_pilot_leaving_guided_while_the_daemon_arms_stops_the_arming(procs, tmp_path):
    """The emulated EKF refuses arming for 8 s; the pilot switches to LOITER meanwhile: the daemon
    stops its arming attempts (it must not arm a vehicle in the pilot's mode) and hands off."""
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    try:
        v = procs.sim_vehicle(12, vport, "--autopilot", "ardupilot", gcs_port=gcs_port)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, command_retry_interval_s=0.5)
        d = procs.spawn("companion-12", "-m", "companion", "--sysid", "12", "--config", str(cfg))
        wait_for(lambda: "arm (attempt 2/" in d.log(), 30, "the daemon to be retrying the arming", watch=(v, d))
        gcs.send(gcs.codec.command_long(12, 1, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_LOITER))
        wait_for(lambda: "-> pilot" in d.log(), 10, "the daemon to yield", watch=(v, d))
        n0 = len(gcs.get(12).positions)
        wait_for(lambda: len(gcs.get(12).positions) >= n0 + 400, 15, "8 s more: past the EKF's arming delay")
        assert not gcs.armed(12) and gcs.mode(12) == "LOITER"
        assert d.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    attempts = d.log().count("arm (attempt")
    assert final_stats(v, "sim-vehicle")["stats"].get("cmd_400_4", 0) == attempts  # every attempt refused (FAILED)
