"""The engagement policy on a fake clock (tests/bench.py): real daemons, real emulated autopilots,
real MAVLink bytes, no sockets and no real time.

These are the behaviours that used to need a daemon and an emulator in real-time processes
(tests/integration/test_daemon.py, test_ardupilot.py, test_team_faults.py): what the daemon sends
and when it stops sending it.  A minute of engagement costs a fraction of a second here, and the
outcome does not depend on the host's load.  What only processes show (signals, sockets, the OS)
is still flown for real in tests/integration.
"""

from __future__ import annotations

import logging
import math

import pytest

from companion import autopilots
from companion.link import codec
from companion.link.codec import M, PositionTarget
from companion.steptest import StepTestMission
from tests.bench import Bench, angle_of, daemon_config, run

MIN_SEPARATION_M = daemon_config().mission.min_separation_m  # 1 m: the shipped default

PX4_LOITER = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)


@pytest.fixture
def log(caplog):
    """The log text so far (INFO and up), as the daemon's stderr would show it."""
    caplog.set_level(logging.INFO)
    return lambda: "\n".join(f"{r.levelname} {r.name}: {r.getMessage()}" for r in caplog.records)


def phase_is(d, name: str):
    return lambda: d.phase.value == name


# -- PX4 -------------------------------------------------------------------------------


def test_px4_engages_encircles_and_a_graceful_stop_leaves_it_holding(log):
    async def scenario(b: Bench):
        v = b.add_vehicle(1, 2.0, 0.0)
        d = b.add_daemon(1, daemon_config(interface="position"))
        await b.run_until(phase_is(d, "encircle"), 30, "the daemon to engage")
        a0 = angle_of(v)
        await b.run_for(5)
        assert abs(angle_of(v) - a0) > 0.15  # it circles
        assert b.mode(1) == "OFFBOARD" and v.autopilot.armed and abs(v.vehicle.down_m + 2.0) < 0.2
        await b.stop_daemon(1)
        assert b.mode(1) == "AUTO.LOITER" and v.autopilot.armed  # handed to hold, still flying
        assert "vehicle holding in AUTO.LOITER" in log()
        masks = {m.type_mask for _, m in b.sent[1].setpoints()}
        assert masks == {codec.TYPE_MASK_POSITION}  # the position interface: PX4's 0x0DF8 only
    run(scenario)


def test_px4_mode_acked_but_not_taken_bounded_retries_then_hands_off(log):
    """The ACK says ACCEPTED but HEARTBEAT never shows OFFBOARD: retry, give up, hold, say why."""
    async def scenario(b: Bench):
        v = b.add_vehicle(3, 2.0, 0.0)
        v.autopilot.ignore_mode_changes = math.inf
        d = b.add_daemon(3, daemon_config(command_retries=3, command_retry_interval_s=0.5))
        await b.run_until(phase_is(d, "refused"), 30, "the daemon to give up")
        text = log()
        assert text.count("request OFFBOARD (attempt") == 3
        assert "heartbeat does not show it yet (ACK: ACCEPTED)" in text
        assert "arm (attempt" not in text  # it never arms a vehicle that is not in OFFBOARD
        assert b.mode(3) == "AUTO.LOITER" and not v.autopilot.armed
        await b.stop_daemon(3)
        # a step test against the same vehicle ends by itself (exit 1 from the CLI)
        mission = StepTestMission("north", 1.0)
        d2 = b.add_daemon(3, daemon_config(command_retries=3, command_retry_interval_s=0.5), mission=mission, join_team=False)
        await b.run_until(lambda: not b.alive(3), 60, "the step test to end")
        assert not mission.done and "step test cannot go on" in log()
        assert v.autopilot.events["mode_change_acked_not_taken"] == 6
        assert d2.phase.value == "stopping"
    run(scenario)


def test_manual_engage_waits_for_the_pilot_and_yields_to_the_pilot(log):
    async def scenario(b: Bench):
        v = b.add_vehicle(2, 0.0, 2.0)
        d = b.add_daemon(2, daemon_config(engage="manual"))
        await b.run_until(phase_is(d, "wait_pilot"), 30, "the daemon to wait for the pilot")
        await b.run_for(2)
        assert b.mode(2) == "AUTO.LOITER" and not v.autopilot.armed  # the daemon did not touch modes or arming
        # the pilot selects OFFBOARD (accepted: the daemon streams hold setpoints) and arms
        b.gcs_command(2, M.MAV_CMD_DO_SET_MODE, 1, 6)
        b.gcs_command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        await b.run_until(phase_is(d, "encircle"), 30, "the daemon to take over after the pilot")
        assert "request OFFBOARD" not in log() and "arm (attempt" not in log()
        # the pilot switches to POSCTL: the daemon stops streaming and stays out
        b.gcs_command(2, M.MAV_CMD_DO_SET_MODE, 1, 3)
        await b.run_until(phase_is(d, "pilot"), 10, "the daemon to yield")
        t_yield = b.clock.now()
        await b.run_for(2)
        assert b.mode(2) == "POSCTL"
        sent = b.sent[2].setpoints()
        assert sent and sent[-1][0] < t_yield + 0.1  # nothing sent after the pilot took over (as seen)
    run(scenario)


@pytest.mark.parametrize("policy", ["reengage", "wait_pilot"])
def test_pilot_override_is_respected_then_the_configured_way_back(log, policy):
    """The pilot takes over (POSCTL): setpoints stop at once.  `reengage` asks for OFFBOARD again after
    reengage_delay_s by itself; `wait_pilot` flies again only when the pilot selects OFFBOARD."""
    async def scenario(b: Bench):
        v = b.add_vehicle(1, 2.0, 0.0)
        d = b.add_daemon(1, daemon_config(after_override=policy, reengage_delay_s=3.0))
        await b.run_until(phase_is(d, "encircle"), 40, "the daemon to engage")
        b.gcs_command(1, M.MAV_CMD_DO_SET_MODE, 1, 3)  # POSCTL
        await b.run_until(phase_is(d, "pilot"), 10, "the daemon to yield")
        before = log()
        assert b.mode(1) == "POSCTL"
        if policy == "wait_pilot":
            await b.run_for(3)
            assert b.mode(1) == "POSCTL" and "request OFFBOARD (attempt 1" not in log()[len(before):]
            b.gcs_command(1, M.MAV_CMD_DO_SET_MODE, 1, 6)  # the pilot selects OFFBOARD again
        await b.run_until(lambda: log().count("-> encircle") == 2, 30, "the daemon to fly again")
        after = log()[len(before):]
        if policy == "reengage":
            assert "re-engaging in 3 s" in log() and "request OFFBOARD (attempt 1" in after
        else:
            assert "request OFFBOARD" not in after  # the pilot did it
        modes = [m for _, m in v.autopilot.mode_log]
        assert modes[modes.index("POSCTL") + 1] == "OFFBOARD"
    run(scenario)


def test_reengage_takes_the_vehicle_back_at_most_reengage_max_times(log):
    async def scenario(b: Bench):
        b.add_vehicle(1, 2.0, 0.0)
        d = b.add_daemon(1, daemon_config(after_override="reengage", reengage_delay_s=1.0, reengage_max=2))
        for n in (1, 2, 3):
            await b.run_until(lambda: log().count("-> encircle") == n, 40, f"engagement {n}")
            b.gcs_command(1, M.MAV_CMD_DO_SET_MODE, 1, 3)  # POSCTL again
            await b.run_until(phase_is(d, "pilot"), 10, "the daemon to yield")
        await b.run_for(5)
        assert "re-engaged 2 times already: hands off" in log() and log().count("-> encircle") == 3
        assert d.stats["reengagements"] == 2 and b.mode(1) == "POSCTL"
    run(scenario)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_telemetry_lost_stops_commanding_and_resumes_cleanly(log, autopilot):
    """The vehicle's downlink goes dark for 6 s: no setpoint on stale data; PX4 fails over to AUTO.LOITER
    and is re-engaged (our silence caused it); ArduCopter holds its last target in GUIDED and is flown on.
    The first setpoint afterwards is at the vehicle."""
    async def scenario(b: Bench):
        v = b.add_vehicle(1, 2.0, 0.0, autopilot=autopilot)
        d = b.add_daemon(1, daemon_config(telemetry_timeout_s=0.5))
        await b.run_until(phase_is(d, "encircle"), 60, "the daemon to engage")
        await b.run_for(3)
        b.blackout(1, True)
        t_dark = b.clock.now()
        await b.run_until(phase_is(d, "telemetry_lost"), 5, "the daemon to notice")
        t_noticed = b.clock.now()
        await b.run_for(6 - (t_noticed - t_dark))
        b.blackout(1, False)
        t_back = b.clock.now()
        await b.run_until(lambda: log().count("-> encircle") == 2, 30, "the daemon to fly again")
        await b.run_for(1)
        control = "OFFBOARD" if autopilot == "px4" else "GUIDED"
        if autopilot == "px4":
            assert "failed over to AUTO.LOITER while we could not see it (our setpoints stopped): re-engaging" in log()
        assert b.mode(1) == control
        sent = b.sent[1].setpoints()
        assert not [t for t, _ in sent if t_noticed + 0.05 < t < t_back]  # nothing sent while blind
        first = next(m for t, m in sent if t >= t_back)
        at = b.position_at(1, first.time_boot_ms)
        assert math.hypot(first.north_m - at.north_m, first.east_m - at.east_m) < 0.05  # at the vehicle: nothing stale
    run(scenario)


# -- ArduCopter --------------------------------------------------------------------------


@pytest.mark.parametrize("interface", ["auto", "position"])
def test_guided_arm_retries_takeoff_encircle_then_loiter_override_stops_setpoints(log, interface):
    async def scenario(b: Bench):
        v = b.add_vehicle(4, 2.0, 0.0, autopilot="ardupilot")
        d = b.add_daemon(4, daemon_config(command_retry_interval_s=0.5, interface=interface))
        await b.run_until(phase_is(d, "encircle"), 60, "the daemon to engage an ArduCopter")
        text = log()
        assert "autopilot profile ardupilot: control mode GUIDED" in text
        assert "request GUIDED (attempt 1/" in text and "confirmed by heartbeat" in text
        # the emulated EKF refuses arming for 8 s of its clock: the daemon retries, it does not give up
        assert "arm (attempt 2/" in text and "vehicle says: PreArm: Need Position Estimate" in text
        assert "take off to 2 m: confirmed by altitude" in text
        assert b.mode(4) == "GUIDED" and v.autopilot.armed
        await b.run_until(lambda: abs(v.vehicle.down_m + 2.0) < 0.2, 20, "the vehicle at 2 m")
        b.gcs_command(4, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_LOITER)  # the pilot
        await b.run_until(phase_is(d, "pilot"), 10, "the daemon to yield")
        t_yield = b.clock.now()
        await b.run_for(2)
        assert b.mode(4) == "LOITER"
        sent = b.sent[4].setpoints()
        expected = autopilots.ARDUCOPTER.type_mask if interface == "position" else codec.TYPE_MASK_POSITION_VELOCITY_ACCEL
        assert sent and all(m.type_mask == expected for _, m in sent)  # 0x0FF8 / 0x0C00, never mixed
        assert sent[-1][0] < t_yield + 0.1
        # every mode the daemon asked for was an ArduCopter mode: GUIDED; never PX4's OFFBOARD (6 = RTL here)
        assert {(b_, m) for _, b_, m, _ in v.autopilot.mode_requests} == {(1, autopilots.COPTER_GUIDED), (1, autopilots.COPTER_LOITER)}
        assert [m for _, _, m, _ in v.autopilot.mode_requests].count(autopilots.COPTER_LOITER) == 1  # the pilot's
        assert v.autopilot.events["takeoffs"] == 1 and v.autopilot.events["arm_refused_need_position_estimate"] >= 1
        assert "RTL" not in [m for _, m in v.autopilot.mode_log]
    run(scenario)


def test_guided_acked_but_not_taken_bounded_retries_never_arms(log):
    async def scenario(b: Bench):
        v = b.add_vehicle(5, autopilot="ardupilot")
        v.autopilot.ignore_mode_changes = math.inf
        d = b.add_daemon(5, daemon_config(command_retries=3, command_retry_interval_s=0.5))
        await b.run_until(phase_is(d, "refused"), 30, "the daemon to give up")
        assert log().count("request GUIDED (attempt") == 3
        assert "heartbeat does not show it yet (ACK: ACCEPTED)" in log() and "arm (attempt" not in log()
        assert b.mode(5) == "STABILIZE" and not v.autopilot.armed
        assert [(b_, m, sub) for _, b_, m, sub in v.autopilot.mode_requests] == [(1, autopilots.COPTER_GUIDED, 0)] * 3
    run(scenario)


def test_guided_acked_but_not_taken_twice_is_retried_until_the_heartbeat_shows_it(log):
    async def scenario(b: Bench):
        v = b.add_vehicle(13, autopilot="ardupilot")
        v.autopilot.ignore_mode_changes = 2
        d = b.add_daemon(13, daemon_config(command_retries=5, command_retry_interval_s=0.5))
        await b.run_until(phase_is(d, "arm"), 30, "GUIDED to be confirmed")
        assert log().count("request GUIDED (attempt") == 3 and log().count("heartbeat does not show it yet (ACK: ACCEPTED)") == 2
        assert "request GUIDED: confirmed by heartbeat" in log() and b.mode(13) == "GUIDED"
        assert v.autopilot.events["mode_change_acked_not_taken"] == 2
        assert [m for _, m in v.autopilot.mode_log][0] == "GUIDED"
    run(scenario)


def test_configured_px4_but_vehicle_is_ardupilot_refuses_and_sends_no_command(log):
    async def scenario(b: Bench):
        v = b.add_vehicle(6, autopilot="ardupilot")
        d = b.add_daemon(6, daemon_config(autopilot="px4"))
        await b.run_until(phase_is(d, "refused"), 30, "the daemon to refuse")
        assert "configured vehicle.autopilot: px4, but the HEARTBEAT says ardupilot; sending no commands" in log()
        await b.run_for(3)
        assert v.autopilot.mode_requests == [] and not [k for k in v.stats if k.startswith("cmd_")]
        assert not b.sent[6].setpoints() and not b.sent[6].commands()
    run(scenario)


def test_unknown_autopilot_gets_no_command_at_all(log):
    """A stand-in for an autopilot the daemon has no profile for (MAV_AUTOPILOT_GENERIC)."""
    async def scenario(b: Bench):
        b.add_stand_in(7, M.MAV_AUTOPILOT_GENERIC)
        d = b.add_daemon(7)
        await b.run_until(phase_is(d, "refused"), 30, "the daemon to refuse")
        await b.run_for(3)
        assert "autopilot 0 has no profile" in log()
        # Only REQUEST_MESSAGE(HEARTBEAT) may have gone out, and only before the first heartbeat was read.
        assert all(c.command == M.MAV_CMD_REQUEST_MESSAGE for _, c in b.sent[7].commands())
        assert not b.sent[7].setpoints()
    run(scenario)


def test_missing_position_stream_is_noticed_and_asked_for_again(log):
    """A stand-in that sends HEARTBEAT but no LOCAL_POSITION_NED and never answers the stream request."""
    async def scenario(b: Bench):
        b.add_stand_in(8, M.MAV_AUTOPILOT_ARDUPILOTMEGA, positions=False)
        b.add_daemon(8, daemon_config(stream_timeout_s=0.5, command_retries=3, position_rate_hz=40))
        await b.run_until(lambda: "after 3 requests" in log(), 30, "the daemon to give up asking")
        assert ("ERROR companion.engagement: no LOCAL_POSITION_NED and no answer after 3 requests: the request does not reach "
                "the autopilot, or this is not its companion link; nothing engaged") in log()
        assert log().count("no LOCAL_POSITION_NED 0.5 s after asking and no answer (attempt") == 2
        asks = b.sent[8].commands(M.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert len(asks) == 3 and all(c.params[:2] == (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 25_000) for _, c in asks)  # 40 Hz
        assert all(c.command == M.MAV_CMD_SET_MESSAGE_INTERVAL for _, c in b.sent[8].commands())  # no mode, no arming
        assert b.daemons[8].stats["position_stream_missing"] == 3
    run(scenario)


def test_waiting_for_the_ekf_origin_is_a_normal_state_not_an_error(log):
    """The stand-in ACKs the stream request at once and starts positions 6 s later (the EKF gets its origin)."""
    async def scenario(b: Bench):
        b.add_stand_in(9, M.MAV_AUTOPILOT_ARDUPILOTMEGA, ack=True, positions_after_s=6.0)
        b.add_daemon(9, daemon_config(stream_timeout_s=1.0, command_retries=3, stream_wait_report_s=2.0))
        await b.run_until(lambda: b.sent[9].commands(M.MAV_CMD_DO_SET_MODE), 40, "the daemon to ask for GUIDED")
        asked = [c.params[0] for _, c in b.sent[9].commands(M.MAV_CMD_SET_MESSAGE_INTERVAL)]
        # accepted: nothing to ask again; then the EKF's health (ArduPilot's EKF_STATUS_REPORT, which the stand-in never sends)
        assert asked == [M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, codec.MAVLINK_MSG_ID_EKF_STATUS_REPORT]
        text = log()
        assert "the autopilot accepted the LOCAL_POSITION_NED stream (50 Hz); waiting for its EKF to have an origin" in text
        assert text.count("waiting for the EKF origin: no local position yet") >= 2 and "LOCAL_POSITION_NED arriving" in text
        assert b.sent[9].commands(M.MAV_CMD_DO_SET_MODE)[0][1].params[:2] == (1, autopilots.COPTER_GUIDED)
        assert not [line for line in text.splitlines() if line.startswith(("WARNING", "ERROR"))], text
    run(scenario)


def test_missing_gps_origin_is_asked_for_a_bounded_number_of_times(log):
    async def scenario(b: Bench):
        from dataclasses import replace

        from companion.control.settings import Target

        b.add_stand_in(9, M.MAV_AUTOPILOT_PX4, position=(1.0, 2.0))
        cfg = daemon_config(command_retries=3, command_retry_interval_s=0.3)
        cfg = replace(cfg, mission=replace(cfg.mission, target=Target(lat_deg=47.3979, lon_deg=8.5459)))
        b.add_daemon(9, cfg)
        await b.run_until(lambda: "no GPS_GLOBAL_ORIGIN after 3 requests" in log(), 30, "the daemon to give up")
        assert "the lat/lon target cannot be placed; nothing engaged" in log()
        assert "phase wait_position -> wait_origin" in log() and "-> prestream" not in log()
        commands = [c for _, c in b.sent[9].commands()]
        asks = [c for c in commands if c.command == M.MAV_CMD_REQUEST_MESSAGE and c.params[0] == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN]
        assert len(asks) == 3
        assert not [c for c in commands if c.command in (M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM)]
        assert not b.sent[9].setpoints()
    run(scenario)


def test_a_heartbeat_that_changes_autopilot_stops_every_command(log):
    """PX4 at first (the daemon asks for OFFBOARD, which the stand-in never grants), then the same
    component says ArduPilot: its modes can no longer be read with PX4's numbers (PX4's OFFBOARD is
    ArduCopter's RTL), so the daemon stops commanding at once."""
    async def scenario(b: Bench):
        switched: list[float] = []

        def autopilot():
            if not switched and "request OFFBOARD (attempt 2/" in log():
                switched.append(b.clock.now())
            return M.MAV_AUTOPILOT_ARDUPILOTMEGA if switched else M.MAV_AUTOPILOT_PX4

        b.add_stand_in(10, autopilot)
        d = b.add_daemon(10, daemon_config(command_retry_interval_s=0.3, command_retries=50))
        await b.run_until(phase_is(d, "refused"), 60, "the daemon to stop")
        await b.run_for(2)
        assert "HEARTBEAT now says autopilot 3, not px4" in log()
        late = [t for t, m in b.sent[10].messages() if isinstance(m, PositionTarget) or (hasattr(m, "command") and t > switched[0] + 1.5)]
        assert not [t for t in late if t > switched[0] + 1.5], late[:3]  # within a heartbeat period of the change: nothing more
        assert len(b.sent[10].commands(M.MAV_CMD_DO_SET_MODE)) >= 2
        assert d.stats["heartbeat_autopilot_changed"] >= 1
    run(scenario)


def test_a_restarted_daemon_leaves_a_copter_the_pilot_flies(log):
    """ArduCopter airborne in LOITER (the pilot's; GUIDED targets never time out, so never our own
    failover): a daemon starting now must not take it, nor send any mode."""
    async def scenario(b: Bench):
        v = b.add_vehicle(11, 2.0, 0.0, autopilot="ardupilot")
        d = b.add_daemon(11, daemon_config(command_retry_interval_s=0.5))
        await b.run_until(phase_is(d, "encircle"), 60, "the first daemon to fly")
        b.kill_daemon(11)
        b.gcs_command(11, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_LOITER)  # the pilot takes it
        await b.run_for(1)
        before = log()
        d2 = b.add_daemon(11, daemon_config(command_retry_interval_s=0.5))
        await b.run_until(phase_is(d2, "pilot"), 30, "the restarted daemon to leave the copter alone")
        await b.run_for(2)
        assert b.mode(11) == "LOITER" and v.autopilot.armed
        assert "request GUIDED" not in log()[len(before):]
        assert [m for _, _, m, _ in v.autopilot.mode_requests] == [autopilots.COPTER_GUIDED, autopilots.COPTER_LOITER]
    run(scenario)


def test_a_restarted_daemon_re_attaches_to_its_copter_without_arming_or_a_jump(log):
    """The daemon dies; its copter flies its last target in GUIDED; a new daemon takes it back where it is."""
    async def scenario(b: Bench):
        v = b.add_vehicle(14, 2.0, 0.0, autopilot="ardupilot")
        d = b.add_daemon(14, daemon_config(command_retry_interval_s=0.5))
        await b.run_until(phase_is(d, "encircle"), 60, "the first daemon to fly")
        await b.run_for(5)
        b.kill_daemon(14)
        await b.run_for(2)
        before = log()
        d2 = b.add_daemon(14, daemon_config(command_retry_interval_s=0.5))
        await b.run_until(phase_is(d2, "encircle"), 10, "the restarted daemon to fly")
        await b.run_for(5)
        after = log()[len(before):]
        assert "re-attaching: vehicle already in GUIDED, armed, airborne" in after
        assert "arm (attempt" not in after and "take off" not in after
        sent = [m for _, m in b.sent[14].setpoints()]
        first = sent[0]
        at = b.position_at(14, first.time_boot_ms)
        assert math.hypot(first.north_m - at.north_m, first.east_m - at.east_m) < 0.05  # where the vehicle is: no jump
        steps = [math.hypot(q.north_m - p.north_m, q.east_m - p.east_m) for p, q in zip(sent, sent[1:])]
        assert max(steps) <= 0.2 + 1e-3  # max_setpoint_speed_m_s x 0.1 s at the most
    run(scenario)


def test_pilot_leaving_guided_while_the_daemon_arms_stops_the_arming(log):
    """The emulated EKF refuses arming for 8 s; the pilot switches to LOITER meanwhile: the daemon stops
    its arming attempts (it must not arm a vehicle in the pilot's mode) and hands off."""
    async def scenario(b: Bench):
        v = b.add_vehicle(12, autopilot="ardupilot")
        d = b.add_daemon(12, daemon_config(command_retry_interval_s=0.5))
        await b.run_until(lambda: "arm (attempt 2/" in log(), 30, "the daemon to be retrying the arming")
        b.gcs_command(12, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_LOITER)
        await b.run_until(phase_is(d, "pilot"), 10, "the daemon to yield")
        await b.run_for(8)  # past the EKF's arming delay
        assert not v.autopilot.armed and b.mode(12) == "LOITER"
        attempts = log().count("arm (attempt")
        assert v.stats.get("cmd_400_4", 0) == attempts  # every attempt refused (FAILED)
    run(scenario)


# -- the step test -----------------------------------------------------------------------


def test_steptest_both_axes_on_an_arducopter_in_one_flight_no_refusal(log):
    async def scenario(b: Bench):
        v = b.add_vehicle(7, autopilot="ardupilot")
        mission = StepTestMission("both", 1.0)
        b.add_daemon(7, mission=mission, join_team=False)
        await b.run_until(lambda: not b.alive(7), 120, "the step test to end")
        assert mission.done and mission.steps_done == ["north", "east"]
        modes = [m for _, _, m, _ in v.autopilot.mode_requests]
        assert modes == [autopilots.COPTER_GUIDED, autopilots.COPTER_LOITER]  # GUIDED once, LOITER once at the end
        assert "refus" not in log().lower()
        steps = [m for _, m in b.sent[7].setpoints()]
        assert all(m.type_mask == autopilots.ARDUCOPTER.type_mask for m in steps)  # position-only steps
        norths, easts = {round(m.north_m, 3) for m in steps}, {round(m.east_m, 3) for m in steps}
        assert len(norths) >= 2 and len(easts) >= 2
    run(scenario)


# -- the team ------------------------------------------------------------------------------


def gap_between(b: Bench, s1: int, s2: int) -> float:
    a = (angle_of(b.vehicles[s2]) - angle_of(b.vehicles[s1])) % (2 * math.pi)
    return min(a, 2 * math.pi - a)


def test_a_killed_vehicle_its_team_respreads_and_a_newcomer_is_absorbed(log):
    async def scenario(b: Bench):
        for s, deg in ((1, 0), (2, 150), (3, 210)):
            b.add_vehicle(s, 2 * math.cos(math.radians(deg)), 2 * math.sin(math.radians(deg)))
        ds = {s: b.add_daemon(s) for s in (1, 2, 3)}
        await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()), 60, "three engaged")
        await b.run_until(lambda: all(abs(gap_between(b, x, y) - 2 * math.pi / 3) < 0.05 for x, y in ((1, 2), (2, 3), (3, 1))),
                          60, "the team of 3 spread to 2pi/3")
        b.kill_vehicle(3)
        await b.run_until(phase_is(ds[3], "telemetry_lost"), 10, "daemon 3 to notice its vehicle is gone")
        await b.run_until(lambda: "teammate 3 lost" in log(), 10, "daemons 1 and 2 to lose 3")
        t = await b.run_until(lambda: abs(gap_between(b, 1, 2) - math.pi) < 0.05, 30, "1 and 2 to re-spread to pi")
        assert t <= 30.0
        b.add_vehicle(4, 0.0, 2.0)
        ds[4] = b.add_daemon(4)
        await b.run_until(phase_is(ds[4], "encircle"), 60, "vehicle 4 engaged")
        await b.run_until(lambda: all(abs(gap_between(b, x, y) - 2 * math.pi / 3) < 0.05 for x, y in ((1, 2), (2, 4), (4, 1))),
                          40, "1, 2 and 4 spread to 2pi/3")
        assert ds[3].stats["telemetry_lost"] == 1 and ds[3].phase.value == "telemetry_lost"
    run(scenario)


def test_a_killed_daemon_its_team_respreads_and_its_restart_rejoins_without_a_jump(log):
    """PX4 team of three: daemon 2 dies (its vehicle fails over to hold; 1 and 3 re-spread to pi); a new
    daemon 2 takes its airborne vehicle back from that hold (no arming), with no jump, and three re-spread."""
    async def scenario(b: Bench):
        for s, deg in ((1, 0), (2, 150), (3, 210)):
            b.add_vehicle(s, 2 * math.cos(math.radians(deg)), 2 * math.sin(math.radians(deg)))
        ds = {s: b.add_daemon(s) for s in (1, 2, 3)}
        spread3 = lambda: all(abs(gap_between(b, x, y) - 2 * math.pi / 3) < 0.05 for x, y in ((1, 2), (2, 3), (3, 1)))  # noqa: E731
        await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()) and spread3(), 90, "three spread")
        b.kill_daemon(2)
        await b.run_until(lambda: "teammate 2 lost" in log(), 10, "daemon 1 to notice")
        await b.run_until(lambda: b.mode(2) == "AUTO.LOITER", 10, "vehicle 2 to fail over to hold")
        t = await b.run_until(lambda: abs(gap_between(b, 1, 3) - math.pi) < 0.05, 30, "1 and 3 to re-spread to pi")
        assert t <= 30.0
        await b.run_for(2 * math.pi / 0.15)  # a lap: both pass where vehicle 2 holds
        before = log()
        d2 = b.add_daemon(2)
        await b.run_until(phase_is(d2, "encircle"), 30, "the restarted daemon to fly")
        after = log()[len(before):]
        assert "vehicle armed and airborne in AUTO.LOITER: taking it back" in after and "arm (attempt" not in after
        await b.run_until(lambda: "teammate 2 joined at t" in log()[len(before):], 10, "daemon 1 to hear 2 again")
        t = await b.run_until(spread3, 30, "the three to re-spread after the restart")
        assert t <= 30.0
        sent = [m for _, m in b.sent[2].setpoints()][:200]
        at = b.position_at(2, sent[0].time_boot_ms)
        assert math.hypot(sent[0].north_m - at.north_m, sent[0].east_m - at.east_m) <= 0.05
        assert max(math.hypot(q.north_m - p.north_m, q.east_m - p.east_m) for p, q in zip(sent, sent[1:])) <= 0.2 + 1e-3
        assert d2.stats.get("setpoint_slew_limited", 0) == 0  # the trajectory interface starts at the vehicle: smooth by construction
        # vehicle 2 held on the circle while 1 and 3 re-spread past it: they kept their distance
        # (the lost teammate stays an obstacle where it was last heard)
        assert b.closest[0] >= MIN_SEPARATION_M, b.closest
    run(scenario)
