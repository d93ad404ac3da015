"""sim-vehicle behaves like PX4 toward an offboard client (real process, real UDP)."""

import math
import time

import pytest

from companion.link.codec import M
from tests.integration.harness import Peer, free_udp_ports, wait_for

pytestmark = pytest.mark.timeout(120)
SYSID = 5


def setpoint(peer, pos, down_m):
    return peer.codec.position_target(pos.time_boot_ms, SYSID, 1, pos.north_m, pos.east_m, down_m)


def test_offboard_needs_a_setpoint_stream_and_fails_over_when_it_stops(procs):
    port = free_udp_ports(1)
    peer = Peer(port)
    try:
        v = procs.sim_vehicle(SYSID, port, "--start=1.0,-1.0", "--plant", "qball")  # exact positions: the rules, not an estimator
        wait_for(lambda: peer.get(SYSID).heartbeat is not None and peer.get(SYSID).position is not None, 20, "vehicle telemetry", watch=(v,))
        assert peer.mode(SYSID) == "AUTO.LOITER" and not peer.armed(SYSID)
        pos = peer.get(SYSID).position
        assert (pos.north_m, pos.east_m) == pytest.approx((1.0, -1.0), abs=1e-6)

        # 1. OFFBOARD without a setpoint stream: DENIED, mode unchanged.
        peer.send(peer.codec.command_long(SYSID, 1, M.MAV_CMD_DO_SET_MODE, 1, 6))
        wait_for(lambda: any(a.command == M.MAV_CMD_DO_SET_MODE for a in peer.get(SYSID).acks), 5, "DO_SET_MODE ack")
        assert peer.get(SYSID).acks[-1].result == M.MAV_RESULT_DENIED
        n_hb = peer.get(SYSID).heartbeat
        wait_for(lambda: peer.get(SYSID).heartbeat is not n_hb, 5, "a fresh heartbeat")
        assert peer.mode(SYSID) == "AUTO.LOITER"

        # 2. Stream setpoints at 10 Hz; ask for OFFBOARD each 0.2 s until accepted.
        first_sp_ms = None
        accepted_after_s = None
        deadline = time.monotonic() + 10
        while accepted_after_s is None and time.monotonic() < deadline:
            pos = peer.get(SYSID).position
            first_sp_ms = first_sp_ms or pos.time_boot_ms
            peer.send(setpoint(peer, pos, 0.0))
            n_acks = len(peer.get(SYSID).acks)
            peer.send(peer.codec.command_long(SYSID, 1, M.MAV_CMD_DO_SET_MODE, 1, 6))
            wait_for(lambda: len(peer.get(SYSID).acks) > n_acks, 5, "ack")
            if peer.get(SYSID).acks[-1].result == M.MAV_RESULT_ACCEPTED:
                accepted_after_s = (peer.get(SYSID).position.time_boot_ms - first_sp_ms) / 1000
            time.sleep(0.1)  # the 10 Hz stream itself
        assert accepted_after_s is not None, "OFFBOARD never accepted"
        assert accepted_after_s >= 0.9  # PX4 rule: >= 1 s of stream (one sample of slack)

        # 3. Arm, climb under the stream; HEARTBEAT reports OFFBOARD + armed.
        peer.send(peer.codec.command_long(SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and not (peer.get(SYSID).position.down_m < -0.9):
            peer.send(setpoint(peer, peer.get(SYSID).position, -1.0))
            time.sleep(0.05)
        assert peer.get(SYSID).position.down_m < -0.9, "did not climb"
        wait_for(lambda: peer.mode(SYSID) == "OFFBOARD" and peer.armed(SYSID), 5, "OFFBOARD and armed in HEARTBEAT")

        # 4. Stop the stream: after COM_OF_LOSS_T (1 s) it fails over to hold.
        last_sp_ms = peer.get(SYSID).position.time_boot_ms
        wait_for(lambda: peer.mode(SYSID) == "AUTO.LOITER", 5, "failover to AUTO.LOITER")
        seen_ms = peer.get(SYSID).position.time_boot_ms
        assert 1.0 <= (seen_ms - last_sp_ms) / 1000 <= 2.5  # 1 s timeout, then up to one heartbeat period
        hold = peer.get(SYSID).position
        n0 = len(peer.get(SYSID).positions)
        wait_for(lambda: len(peer.get(SYSID).positions) >= n0 + 50, 10, "1 s of positions")
        later = peer.get(SYSID).positions[-1]
        assert math.hypot(later.north_m - hold.north_m, later.east_m - hold.east_m) < 0.05
        assert abs(later.down_m - hold.down_m) < 0.05 and peer.armed(SYSID)
        assert v.stop() == 0
        assert '"offboard_lost_failover": 1' in v.log()
    finally:
        peer.close()


def test_unknown_command_gets_unsupported_and_requests_are_answered(procs):
    port = free_udp_ports(1)
    peer = Peer(port)
    try:
        v = procs.sim_vehicle(SYSID, port)
        wait_for(lambda: peer.peer is not None and peer.get(SYSID).heartbeat is not None, 20, "vehicle heartbeat", watch=(v,))
        peer.send(peer.codec.command_long(SYSID, 1, M.MAV_CMD_DO_FLIGHTTERMINATION, 1))
        peer.send(peer.codec.command_long(SYSID, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        peer.send(peer.codec.command_long(SYSID + 1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))  # not for this vehicle
        peer.send(peer.codec.command_long(SYSID, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT))
        # commands are handled in order: once the last is answered, the one for sysid 6 was dropped
        wait_for(lambda: len(peer.get(SYSID).acks) >= 3, 5, "three acks")
        hb = peer.get(SYSID).heartbeat
        wait_for(lambda: peer.get(SYSID).heartbeat is not hb, 5, "a heartbeat after the commands")
        results = {a.command: a.result for a in peer.get(SYSID).acks}
        assert results[M.MAV_CMD_DO_FLIGHTTERMINATION] == M.MAV_RESULT_UNSUPPORTED
        assert results[M.MAV_CMD_REQUEST_MESSAGE] == M.MAV_RESULT_ACCEPTED
        assert M.MAV_CMD_COMPONENT_ARM_DISARM not in results and not peer.armed(SYSID)
        assert len(peer.get(SYSID).acks) == 3
        assert v.stop() == 0
    finally:
        peer.close()
