"""The daemon against the emulated vehicle: separate processes, real UDP, real MAVLink."""

import math
import os
import time
import tty

import pytest
import yaml


from companion.config import companion_yaml
from companion.link import codec
from companion.link.codec import M, Codec, Heartbeat, PositionTarget
from tests.integration.harness import REPO, Peer, final_stats, free_udp_ports, wait_for

pytestmark = pytest.mark.timeout(180)


def daemon_config(tmp_path, url, bus_port, **vehicle):
    p = tmp_path / "companion.yaml"
    p.write_text(companion_yaml(url, bus_port, model=str(REPO / "configs" / "qball.yaml"),
                                control=str(REPO / "configs" / "control.yaml"), status_interval_s=1.0, **vehicle))
    return p


def test_encircles_then_sigterm_exits_0_and_leaves_the_vehicle_holding(procs, tmp_path):
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    tlog = tmp_path / "flight.tlog"
    try:
        v = procs.sim_vehicle(1, vport, "--start=2.0,0.0", gcs_port=gcs_port)
        d = procs.spawn("companion-1", "-m", "companion", "--sysid", "1",
                        "--config", str(daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port)), "--tlog", str(tlog))
        wait_for(lambda: "phase climb -> encircle" in d.log(), 40, "the daemon to engage", watch=(v, d))
        p0 = gcs.get(1).position
        wait_for(lambda: abs(math.atan2(gcs.get(1).position.east_m, gcs.get(1).position.north_m) - math.atan2(p0.east_m, p0.north_m)) > 0.15,
                 20, "the vehicle to circle")
        assert gcs.mode(1) == "OFFBOARD" and gcs.armed(1)
        assert abs(gcs.get(1).position.down_m + 2.0) < 0.2

        # A stray sender on the vehicle port must not take the setpoint stream away.
        import socket

        stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stray.bind(("127.0.0.1", 0))
        stray.settimeout(0.05)
        fake = Codec(1, 1)
        for _ in range(5):
            stray.sendto(fake.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, M.MAV_STATE_ACTIVE), ("127.0.0.1", vport))
        n0 = len(gcs.get(1).positions)
        wait_for(lambda: len(gcs.get(1).positions) >= n0 + 100, 10, "2 s of telemetry after the stray datagrams")
        assert gcs.mode(1) == "OFFBOARD"  # no offboard-loss failover: setpoints kept flowing to the vehicle
        with pytest.raises(socket.timeout):
            stray.recvfrom(65536)  # and nothing was sent to the stray sender
        stray.close()
        for phase in ("wait_vehicle -> wait_position", "prestream", "request_mode -> arm", "arm -> climb"):
            assert phase in d.log()
        assert "confirmed by heartbeat" in d.log()

        assert d.stop() == 0
        assert "vehicle holding in AUTO.LOITER" in d.log()
        assert '"vehicle_other_sender": 5' in d.log()
        wait_for(lambda: gcs.mode(1) == "AUTO.LOITER", 5, "AUTO.LOITER in HEARTBEAT")
        hold = gcs.get(1).position
        n0 = len(gcs.get(1).positions)
        wait_for(lambda: len(gcs.get(1).positions) >= n0 + 100, 10, "2 s more telemetry")
        after = gcs.get(1).positions[-1]
        # it holds: still armed, at altitude, within the overshoot of a stop from 0.3 m/s
        assert gcs.armed(1) and abs(after.down_m + 2.0) < 0.2
        assert math.hypot(after.north_m - hold.north_m, after.east_m - hold.east_m) < 0.15
        assert math.hypot(after.vn_m_s, after.ve_m_s) < 0.1
    finally:
        gcs.close()

    # The tlog is standard: pymavlink reads both directions of the vehicle link.
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog), dialect="common")
    kinds = set()
    while (m := mlog.recv_match()) is not None:
        kinds.add((m.get_type(), m.get_srcComponent()))
    assert ("SET_POSITION_TARGET_LOCAL_NED", 191) in kinds  # sent by the daemon
    assert ("HEARTBEAT", 191) in kinds
    assert ("LOCAL_POSITION_NED", 1) in kinds  # received from the vehicle
    assert ("COMMAND_ACK", 1) in kinds


def emulator_with_model(tmp_path, true):
    sim_cfg = tmp_path / "sim.yaml"
    sim_cfg.write_text(yaml.safe_dump({"sim_vehicle": {"plant": "qball", "model": {  # the plant identify must recover
        ax: {"a1_per_s": a1, "a0_per_s2": a0, "b_per_s2": b} for ax, (a1, a0, b) in true.items()}}}))
    return sim_cfg


def identify(procs, tmp_path, *tlogs):
    """``companion identify TLOG... -o model.yaml``: (the model mapping, the header lines)."""
    out = tmp_path / "model.yaml"
    idf = procs.spawn("identify", "-m", "companion", "identify", *map(str, tlogs), "-o", str(out))
    assert idf.popen.wait(timeout=60) == 0, idf.log()
    text = out.read_text()
    return yaml.safe_load(text)["model"], [line for line in text.splitlines() if line.startswith("#")]


def test_steptest_both_axes_in_one_flight_and_identify_recover_the_emulators_model(procs, tmp_path):
    true = {"north": (1.6, 2.2, 2.0), "east": (0.9, 0.8, 0.8)}  # deliberately not the default model
    base = free_udp_ports(2)
    vport, bus_port = base, base + 1
    v = procs.sim_vehicle(4, vport, "--config", str(emulator_with_model(tmp_path, true)), speedup=4.0)
    cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port)
    tlog = tmp_path / "step.tlog"
    st = procs.spawn("steptest", "-m", "companion", "steptest", "--sysid", "4",  # --axis both is the default
                     "--step-m", "1", "--tlog", str(tlog), "--config", str(cfg), "--after-s", "12")
    assert st.popen.wait(timeout=120) == 0, st.log()
    log = st.log()
    assert "step: setpoint north +1 m" in log and "step: setpoint east +1 m" in log
    assert "step test complete: north, east recorded" in log and "vehicle holding in AUTO.LOITER" in log
    got, header = identify(procs, tmp_path, tlog)
    for axis in ("north", "east"):
        for key, want in zip(("a1_per_s", "a0_per_s2", "b_per_s2"), true[axis]):
            assert got[axis][key] == pytest.approx(want, rel=0.05), (axis, key, got[axis])
        # the emulator applies a setpoint at its next 10 ms physics step: no delay worth the name
        delay = header[1 + next(i for i, line in enumerate(header) if line.startswith(f"# {axis}: a1 "))]
        assert delay.startswith("#   loop delay ") and "negligible" in delay, header
    assert v.stop() == 0
    vs = final_stats(v, "sim-vehicle")
    assert [m for _, _, m, _ in vs["mode_requests"]].count(codec.PX4_MAIN_OFFBOARD) == 1  # one flight: OFFBOARD asked for once


def test_serial_link_over_a_real_pty(procs, tmp_path):
    """The daemon on `serial:` speaks the same MAVLink through a tty (the test plays the autopilot)."""
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo of our own frames before the daemon opens the tty
    os.set_blocking(master, False)
    dev = os.ttyname(slave)
    bus_port = free_udp_ports(1)
    vehicle = Codec(9, 1)
    camera = Codec(9, M.MAV_COMP_ID_CAMERA)
    d = procs.spawn("companion-9", "-m", "companion", "--sysid", "9",
                    "--config", str(daemon_config(tmp_path, f"serial:{dev}:921600", bus_port)))
    got: list = []
    rx = Codec(250, 1)
    t_ms = 0
    deadline = time.monotonic() + 30
    loiter = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)
    try:
        # until its first heartbeat and its first setpoint have both come (either may come first)
        while time.monotonic() < deadline and not (any(isinstance(m, PositionTarget) for m in got)
                                                   and any(isinstance(m, Heartbeat) for m in got)):
            t_ms += 20
            frames = vehicle.local_position(t_ms, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
            if t_ms % 1000 == 0 or t_ms == 20:
                frames += vehicle.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, loiter, M.MAV_STATE_STANDBY)
                # a camera on the same system: its heartbeat says nothing about flight modes
                frames += camera.heartbeat(M.MAV_TYPE_CAMERA, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
            os.write(master, frames)
            try:
                got += rx.decode_stream(os.read(master, 65536))
            except BlockingIOError:
                pass
            time.sleep(0.02)  # the emulated 50 Hz telemetry stream
        hb = [m for m in got if isinstance(m, Heartbeat)]
        sp = [m for m in got if isinstance(m, PositionTarget)]
        assert hb and all(m.mav_type == M.MAV_TYPE_ONBOARD_CONTROLLER and m.compid == 191 for m in hb)
        assert not rx.rx_errors, rx.rx_errors
        assert sp and sp[0].target_system == 9 and (sp[0].north_m, sp[0].east_m) == pytest.approx((1.0, 1.0))
        # PX4's default interface is the trajectory one: a hold is position + zero velocity and acceleration
        assert sp[0].type_mask == codec.TYPE_MASK_POSITION_VELOCITY_ACCEL and sp[0].frame == codec.MAV_FRAME_LOCAL_NED
        assert (sp[0].vn_m_s, sp[0].ve_m_s, sp[0].an_m_s2, sp[0].ae_m_s2) == (0.0, 0.0, 0.0, 0.0)
        assert d.stop() == 0
        assert "vehicle mode" not in d.log()  # the camera's custom_mode 0 was never taken as a mode change
        assert '"heartbeat_not_autopilot": ' in d.log()
    finally:
        os.close(master)
        os.close(slave)


def test_tcp_link_reconnects_to_the_autopilot(procs, tmp_path):
    """`tcp:HOST:PORT` (e.g. a serial-to-TCP bridge): the test is the autopilot's TCP server."""
    import socket

    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    srv.settimeout(30)
    port = srv.getsockname()[1]
    bus_port = free_udp_ports(1)
    d = procs.spawn("companion-8", "-m", "companion", "--sysid", "8",
                    "--config", str(daemon_config(tmp_path, f"tcp:127.0.0.1:{port}", bus_port)))
    vehicle, rx = Codec(8, 1), Codec(250, 1)
    loiter = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)
    try:
        for connection in range(2):  # the second time after we drop the connection
            conn, _ = srv.accept()
            conn.settimeout(0.02)
            got: list = []
            t_ms, deadline = 0, time.monotonic() + 20
            while time.monotonic() < deadline and not any(isinstance(m, PositionTarget) for m in got):
                t_ms += 20
                frames = vehicle.local_position(t_ms + connection * 100_000, 3.0, -1.0, 0.0, 0.0, 0.0, 0.0)
                if t_ms % 1000 == 20:
                    frames += vehicle.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, loiter, M.MAV_STATE_STANDBY)
                conn.sendall(frames)
                try:
                    got += rx.decode_stream(conn.recv(65536))
                except socket.timeout:
                    pass  # nothing yet: the 50 Hz telemetry pace
            sp = [m for m in got if isinstance(m, PositionTarget)]
            assert sp and (sp[0].north_m, sp[0].east_m) == pytest.approx((3.0, -1.0)), f"connection {connection}"
            conn.close()
        assert "tcp 127.0.0.1:%d connected" % port in d.log()
        assert d.stop() == 0
    finally:
        srv.close()


