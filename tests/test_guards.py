"""The daemon's setpoint guards act on exactly what is sent, on both interfaces, without sockets.

A daemon encircling (PX4, OFFBOARD) is fed positions; what it sends is decoded from its link.
* slew: in a hand-over from a hold, the jump from the setpoint sent before is blended out at
  ``max_setpoint_speed_m_s``, while the controller's own motion passes through;
* offset: no setpoint farther than ``max_setpoint_offset_m`` from the vehicle;
* when either acts, the feed-forward is dropped (it would describe a motion the clipped position
  does not have).
Stale telemetry (no position, no setpoint) is shown over real UDP in
tests/test_policy.py::test_telemetry_lost_stops_commanding_and_resumes_cleanly (on the fake clock).
"""

from __future__ import annotations

import math

import pytest

from companion import autopilots
from companion.config import load_companion
from companion.control.interfaces import make_controller
from companion.control.step import ControlOutput, PolarSegment
from companion.daemon import Daemon, Phase
from companion.link import codec
from companion.link.codec import M, Codec, Heartbeat
from tests.conftest import CONFIGS
from tests.test_fuzz_intake import RecordingLink

CFG = load_companion(CONFIGS / "companion.yaml")
V = CFG.vehicle


class Fixed:
    """A controller that answers every step with a given output (what the guards get to see)."""

    def __init__(self, out: ControlOutput) -> None:
        self.out, self.events, self.mission = out, {}, None

    def step(self, own, mates, now_s):
        return self.out

    def reset(self):
        pass


def encircling(interface: str, controller) -> tuple[Daemon, Codec]:
    d = Daemon(1, CFG)
    d.link, d.bus = RecordingLink(d), RecordingLink()
    d.session.heartbeat = Heartbeat(1, 1, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD), 4)
    d.session.profile, _ = autopilots.profile_for(M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR)
    d.loop.interface = interface
    d.loop.position_mask = d.session.profile.type_mask
    d.loop.controller = controller
    d.engagement.set_phase(Phase.ENCIRCLE)
    return d, Codec(1, 1)


def feed(d: Daemon, fc: Codec, t_ms: int, n: float, e: float) -> None:
    d._on_vehicle_data(fc.local_position(t_ms, n, e, -2.0, 0.0, 0.0, 0.0), False)


def out_at(n: float, e: float, trajectory=None) -> ControlOutput:
    return ControlOutput(n, e, 0.0, 0.0, None, None, 0.15, "mpc", "solved", trajectory=trajectory)


def handed_over(asks=lambda k: 2.5, samples: int = 40) -> tuple[Daemon, Codec]:
    """Climbing on a hold at 2 m north, then encircling with a controller that asks for ``asks(k)`` m
    north at sample k (every 20 ms; default 2.5 m: 0.5 m from the hold)."""
    d, fc = encircling("position", Fixed(out_at(asks(0), 0.0)))
    d.engagement.set_phase(Phase.CLIMB)
    feed(d, fc, 1000, 2.0, 0.0)
    d.loop.hold(d.session.position, -2.0)
    for k in range(1, 4):
        feed(d, fc, 1000 + 20 * k, 2.0, 0.0)
    d.engagement.set_phase(Phase.ENCIRCLE)
    for k in range(4, samples):
        d.loop.controller.out = out_at(asks(k), 0.0)
        feed(d, fc, 1000 + 20 * k, 2.0, 0.0)
    return d, fc


def test_position_interface_the_first_controller_setpoint_after_a_hold_is_slewed():
    d, _ = handed_over()
    sent = [sp for sp, _ in d.link.setpoints]
    assert sent[0].type_mask == codec.TYPE_MASK_POSITION
    speeds = [math.hypot(b.north_m - a.north_m, b.east_m - a.east_m) / ((b.time_boot_ms - a.time_boot_ms) / 1000)
              for a, b in zip(sent, sent[1:])]
    assert max(speeds) <= V.max_setpoint_speed_m_s + 1e-4  # 2 m/s on the vehicle clock
    assert sent[-1].north_m == pytest.approx(2.5, abs=1e-6)  # it gets there
    assert d.stats["setpoint_slew_limited"] >= 4


def test_position_interface_once_caught_up_the_speed_guard_stands_down_until_the_next_hand_over():
    """In steady flight the MPC's setpoint jumps by what its feedback asks; delaying that made lossy teams oscillate."""
    d, fc = handed_over()
    limited = d.stats["setpoint_slew_limited"]
    d.loop.controller.out = out_at(3.0, 0.0)  # 0.5 m in one control step: 5 m/s, within the offset bound
    n0 = len(d.link.setpoints)
    for k in range(40, 50):
        feed(d, fc, 1000 + 20 * k, 2.0, 0.0)
    assert d.link.setpoints[n0][0].north_m == pytest.approx(3.0, abs=1e-6)  # at once
    assert d.stats["setpoint_slew_limited"] == limited and not d.stats["setpoint_clipped"]
    # a new hand-over (the pilot took it, then gave it back) is slewed again
    d.engagement.set_phase(Phase.WAIT_PILOT)
    d.loop.hold(d.session.position, -2.0)
    for k in range(50, 55):
        feed(d, fc, 1000 + 20 * k, 2.0, 0.0)
    d.engagement.set_phase(Phase.ENCIRCLE)
    for k in range(55, 60):
        feed(d, fc, 1000 + 20 * k, 2.0, 0.0)
    assert d.stats["setpoint_slew_limited"] > limited


def test_position_interface_in_a_hand_over_the_controllers_own_motion_passes_through_at_once():
    """Only the jump from the hold is blended out: a setpoint that moves on (a transit) is not held back."""
    d, _ = handed_over(lambda k: 2.5 + 0.05 * k, 60)  # the controller's setpoint moves at 2.5 m/s
    offsets = []
    for sp in (sp for sp, _ in d.link.setpoints if sp.time_boot_ms >= 1080):
        k = (sp.time_boot_ms - 1000) // 20
        offsets.append(2.5 + 0.05 * (k - k % 5) - sp.north_m)  # against the controller's as of its last step (every 5th sample)
    assert offsets[0] > 0.4  # starts from the hold
    assert all(b <= a + 1e-9 for a, b in zip(offsets, offsets[1:]))  # the offset only shrinks...
    assert offsets[-1] == pytest.approx(0.0, abs=1e-9)  # ...to nothing, though the setpoint never stops
    assert d.stats["setpoint_slew_limited"] >= 4


def test_trajectory_interface_a_sample_the_guards_clip_loses_its_feed_forward():
    far = PolarSegment(0.0, 0.0, 0.0, 9.0, 0.0, 0.0, 0.5)  # 9 m out, 4.5 m/s: 7 m from a vehicle at 2 m
    d, fc = encircling("trajectory", Fixed(out_at(9.0, 0.0, far)))
    for k in range(0, 30):
        feed(d, fc, 1000 + 20 * k, 2.0, 0.0)
    sent = [(sp, at) for sp, at in d.link.setpoints]
    assert sent and all(sp.type_mask == codec.TYPE_MASK_POSITION_VELOCITY_ACCEL for sp, _ in sent)
    for sp, at in sent:
        assert math.hypot(sp.north_m - at.north_m, sp.east_m - at.east_m) <= V.max_setpoint_offset_m + 1e-5
        assert (sp.vn_m_s, sp.ve_m_s, sp.an_m_s2, sp.ae_m_s2) == (0.0, 0.0, 0.0, 0.0)
    assert d.stats["setpoint_clipped"] > 0


def test_trajectory_interface_sends_the_reference_sampled_at_the_vehicle_clock_with_its_feed_forward():
    ctrl = make_controller("trajectory", 1, CFG.mission, CFG.model, CFG.control)
    d, fc = encircling("trajectory", ctrl)
    t_ms = 1000
    for k in range(100):  # 2 s on the circle, positions exactly on it
        t = t_ms / 1000
        a = 0.15 * t
        d._on_vehicle_data(fc.local_position(t_ms, 2 * math.cos(a), 2 * math.sin(a), -2.0, -0.3 * math.sin(a), 0.3 * math.cos(a), 0.0), False)
        t_ms += 20
    sent = [sp for sp, _ in d.link.setpoints]
    assert len(sent) >= 30 and not d.stats["setpoint_clipped"] and not d.stats["setpoint_slew_limited"]
    for sp in sent[5:]:
        assert math.hypot(sp.vn_m_s, sp.ve_m_s) == pytest.approx(0.3, abs=0.02)  # the circle's speed as feed-forward
        assert math.hypot(sp.an_m_s2, sp.ae_m_s2) == pytest.approx(0.045, abs=0.02)  # its centripetal acceleration
    distinct = {(round(sp.north_m, 6), round(sp.east_m, 6)) for sp in sent}
    assert len(distinct) == len(sent)  # sampled at each send, not held between control steps
