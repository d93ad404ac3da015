"""sim-vehicle --plant cascaded over real UDP: pos+vel+acc targets flown; the GCS sees the truth,
the companion the estimate."""

import math
import time

import numpy as np
import pytest

from companion.link import codec
from companion.link.codec import M
from tests.integration.harness import Peer, final_stats, free_udp_ports, wait_for

pytestmark = pytest.mark.timeout(180)  # one emulator, the test its companion: not one of the team runs
SYSID = 6
SPEEDUP = 2.0
R_M, RATE_RAD_S = 2.0, 0.15
CIRCLE_S, JUDGE_S = 30.0, 20.0  # vehicle seconds flown, of which the last are judged


def circle_point(t_s: float):
    th = RATE_RAD_S * t_s
    c, s = math.cos(th), math.sin(th)
    v, a = R_M * RATE_RAD_S, R_M * RATE_RAD_S**2
    return R_M * c, R_M * s, -v * s, v * c, -a * c, -a * s


def test_cascaded_vehicle_tracks_a_pos_vel_acc_circle_and_streams_estimate_and_truth(procs):
    port = free_udp_ports(2)
    offboard, gcs = Peer(port), Peer(port + 1)
    try:
        v = procs.sim_vehicle(SYSID, port, "--plant", "cascaded", "--start=2.0,0.0", speedup=SPEEDUP, gcs_port=port + 1)
        wait_for(lambda: offboard.get(SYSID).position is not None and gcs.get(SYSID).position is not None, 20, "both streams", watch=(v,))

        def send(n, e, d, vn=0.0, ve=0.0, an=0.0, ae=0.0, mask=codec.TYPE_MASK_POSITION):
            pos = offboard.get(SYSID).position
            offboard.send(offboard.codec.position_target(pos.time_boot_ms, SYSID, 1, n, e, d, vn, ve, 0.0, type_mask=mask,
                                                         an_m_s2=an, ae_m_s2=ae))

        def stream_until(pred, timeout_s, what, target):
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if pred():
                    return
                send(*target)
                time.sleep(0.05 / SPEEDUP)  # the 20 Hz stream itself (vehicle time)
            raise AssertionError(f"timed out after {timeout_s:g} s: {what}")

        # OFFBOARD after a stream of hold setpoints (PX4 rules), then arm and climb, holding at the start
        hold = (2.0, 0.0, 0.0)
        accepted = []

        def offboard_accepted():
            n = len(offboard.get(SYSID).acks)
            offboard.send(offboard.codec.command_long(SYSID, 1, M.MAV_CMD_DO_SET_MODE, 1, 6))
            wait_for(lambda: len(offboard.get(SYSID).acks) > n, 5, "DO_SET_MODE ack")
            accepted.append(offboard.get(SYSID).acks[-1].result == M.MAV_RESULT_ACCEPTED)
            return accepted[-1]

        stream_until(offboard_accepted, 20, "OFFBOARD accepted", hold)
        offboard.send(offboard.codec.command_long(SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        stream_until(lambda: gcs.get(SYSID).position.down_m < -1.95, 30, "climb to 2 m", (2.0, 0.0, -2.0))
        assert offboard.mode(SYSID) == "OFFBOARD" and offboard.armed(SYSID)

        # the circle, open loop, on the vehicle's clock: position + velocity + acceleration (0x0C00)
        t0 = offboard.get(SYSID).position.time_boot_ms / 1000.0
        t_end = t0 + CIRCLE_S
        deadline = time.monotonic() + 2 * CIRCLE_S / SPEEDUP + 30
        period_s = 0.05 / SPEEDUP  # the 20 Hz stream (vehicle time), paced on the clock: a busy host's
        next_s = time.monotonic()  # late wake-up shortens the next wait instead of thinning the stream
        while (t := offboard.get(SYSID).position.time_boot_ms / 1000.0) < t_end:
            assert time.monotonic() < deadline, "the vehicle clock stopped"
            n, e, vn, ve, an, ae = circle_point(t - t0)
            send(n, e, -2.0, vn, ve, an, ae, mask=codec.TYPE_MASK_POSITION_VELOCITY_ACCEL)
            next_s = max(next_s + period_s, time.monotonic() - period_s)
            time.sleep(max(0.0, next_s - time.monotonic()))
        assert v.stop() == 0
        stats = final_stats(v, "sim-vehicle")
    finally:
        offboard.close()
        gcs.close()

    assert stats["plant"] == "cascaded"
    ev = stats["autopilot_events"]
    assert ev.get("setpoint_unsupported_mask", 0) == 0 and ev.get("offboard_lost_failover", 0) == 0
    assert ev["setpoints_with_acceleration"] > 0.9 * CIRCLE_S * 20  # nearly every 20 Hz target of the circle
    last = stats["last_offboard_target"]
    assert math.hypot(last["an_m_s2"], last["ae_m_s2"]) == pytest.approx(R_M * RATE_RAD_S**2, rel=1e-4)  # the acceleration arrived

    # the GCS stream is the truth: it flew the circle (within the estimator's few centimetres)
    truth = {p.time_boot_ms: p for p in gcs.get(SYSID).positions}
    judged = [p for ms, p in sorted(truth.items()) if t_end - JUDGE_S <= ms / 1000.0 <= t_end]
    assert len(judged) > 0.9 * JUDGE_S * 50  # 50 Hz
    err = [math.hypot(p.north_m - circle_point(p.time_boot_ms / 1000.0 - t0)[0], p.east_m - circle_point(p.time_boot_ms / 1000.0 - t0)[1])
           for p in judged]
    radius = [math.hypot(p.north_m, p.east_m) for p in judged]
    # (position only would trail by v / Kp = 0.3 m; the seed's slow estimator error is a few cm)
    assert np.mean(err) < 0.08 and np.max(err) < 0.2, (np.mean(err), np.max(err))
    assert 1.85 < min(radius) and max(radius) < 2.15

    # the offboard stream is the estimate: the same instants, off the truth by the estimator error
    est = {p.time_boot_ms: p for p in offboard.get(SYSID).positions}
    both = sorted(set(est) & set(truth))
    assert len(both) > 0.9 * len(truth)
    d = np.array([(est[ms].north_m - truth[ms].north_m, est[ms].east_m - truth[ms].east_m) for ms in both])
    dv = np.array([(est[ms].vn_m_s - truth[ms].vn_m_s, est[ms].ve_m_s - truth[ms].ve_m_s) for ms in both])
    rms_m = float(np.sqrt(np.mean(np.sum(d**2, axis=1))))
    assert 0.003 < rms_m < 0.15, rms_m  # the default error: ~2 cm per axis, never zero, never metres
    assert np.all(np.hypot(d[:, 0], d[:, 1]) > 0.0)
    assert 0.001 < float(np.sqrt(np.mean(np.sum(dv**2, axis=1)))) < 0.15
    assert all(est[ms].down_m == truth[ms].down_m for ms in both)  # altitude has no estimator error
