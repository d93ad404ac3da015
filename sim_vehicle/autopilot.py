"""Autopilot personalities for the emulated vehicle.  Pure: time in, decisions out.

``make_autopilot("px4" | "ardupilot")``.  Both share arming, hold targets,
setpoint checks and the "ACKed but not taken" fault; they differ where the
real autopilots differ.  Every DO_SET_MODE received is logged with its raw
params (``mode_requests``) so a test can prove what a companion sent.

PX4 rules (as PX4 behaves for an offboard companion):

* Starts disarmed, landed, in AUTO.LOITER (hold).
* OFFBOARD (custom main mode 6) is accepted only after position setpoints
  have streamed for ``min_stream_duration_s`` with no gap longer than
  1/``min_stream_rate_hz`` (PX4: > 2 Hz for about 1 s); otherwise DENIED.
* In OFFBOARD, when setpoints stop for ``loss_timeout_s`` (COM_OF_LOSS_T),
  the vehicle fails over to AUTO.LOITER, holding where it is.
* Setpoints move the vehicle only in OFFBOARD; in hold it keeps the position
  captured when it entered hold.
* SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED: position (0x0DF8),
  position + velocity (0x0DC0) or position + velocity + acceleration (0x0C00),
  velocity and acceleration as feed-forward (PX4's offboard documentation);
  yaw bits are free. Other type_mask combinations (velocity or acceleration
  alone, the force bit) are counted and ignored.

ArduCopter rules (``ArduCopterAutopilot``, as ArduCopter 4.x behaves for a companion):

* HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA (3), Copter custom modes
  (STABILIZE 0, GUIDED 4, LOITER 5, RTL 6, LAND 9); starts disarmed in STABILIZE.
* Nothing but HEARTBEAT is streamed until asked (MAV_CMD_SET_MESSAGE_INTERVAL),
  and LOCAL_POSITION_NED only once the EKF has an origin (``ekf_settle_s``).
* Arming is refused ("PreArm: Need Position Estimate", MAV_RESULT_FAILED)
  until ``arm_ready_s``, even though positions already flow; armed and still on the ground for
  ``disarm_delay_s`` it disarms itself (DISARM_DELAY).
* The same three SET_POSITION_TARGET_LOCAL_NED combinations. The force bit
  (512) is free while the acceleration is ignored (0x0FF8 is 0x0DF8); with an
  acceleration it is refused ("force inputs are not supported",
  ``setpoint_force_refused``) and, as ArduCopter re-initialises GUIDED then,
  the copter stops and holds where it is.
* GUIDED: MAV_CMD_NAV_TAKEOFF(param7 = altitude) while armed on the ground;
  position targets move the vehicle only once it is airborne and in GUIDED,
  and they never time out (GUID_TIMEOUT covers velocity/acceleration only).
* RTL as ArduCopter's: climbs where it is to ``rtl_alt_m`` (RTL_ALT; not lower
  than it already is), flies at that height to its home (where it took off;
  the origin if it never did), and lands there; LAND lands where it is, at
  about ``land_speed_m_s`` (LAND_SPEED); LOITER holds where it entered.

The feed-forward a target carries (``Target3D``: velocity and acceleration, 0
where the type_mask ignores it) is what the plant gets: the Qball plant
uses the velocity only (as damping), the cascaded plant both.
"""

from __future__ import annotations

import math

from collections import Counter
from dataclasses import dataclass

from companion.bounds import NonNeg, Positive
from companion.link import codec
from companion.link.codec import M, PositionTarget

OFFBOARD = codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD)
LOITER = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)
POSCTL = codec.px4_custom_mode(codec.PX4_MAIN_POSCTL)
LAND = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LAND)

# Position bits must be used; velocity, then acceleration, may be added as feed-forward; yaw bits are free.
_YAW_BITS = codec.IGNORE_YAW | codec.IGNORE_YAW_RATE
_SUPPORTED_MASKS = {
    codec.TYPE_MASK_POSITION & ~_YAW_BITS,
    codec.TYPE_MASK_POSITION_VELOCITY & ~_YAW_BITS,
    codec.TYPE_MASK_POSITION_VELOCITY_ACCEL & ~_YAW_BITS,
}


@dataclass(frozen=True)
class OffboardRules:
    min_stream_rate_hz: Positive = 2.0
    min_stream_duration_s: NonNeg = 1.0
    loss_timeout_s: Positive = 1.0


@dataclass(frozen=True)
class Target3D:
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float = 0.0  # velocity feed-forward (0: none)
    ve_m_s: float = 0.0
    an_m_s2: float = 0.0  # acceleration feed-forward (0: none)
    ae_m_s2: float = 0.0


class EmulatedAutopilot:
    """What both personalities share."""

    autopilot_id = M.MAV_AUTOPILOT_INVALID
    streams_by_default = True
    initial_mode = 0
    supported_masks = _SUPPORTED_MASKS
    yaw_bits = _YAW_BITS

    def __init__(self) -> None:
        self.armed = False
        self.custom_mode = self.initial_mode
        self.offboard_target: Target3D | None = None
        self.hold_target: Target3D | None = None
        self.events: Counter[str] = Counter()
        self.mode_log: list[tuple[float, str]] = []
        self.mode_requests: list[tuple[float, int, int, int]] = []  # (t_s, base_mode, custom_main, custom_sub) as received
        # Fault injection: ACK this many mode changes but do not take them (a real autopilot
        # can); math.inf: never take one.
        self.ignore_mode_changes: float = 0

    def mode_name(self, mode: int) -> str:
        raise NotImplementedError

    def has_position_estimate(self, t_s: float) -> bool:
        return True

    @property
    def in_control_mode(self) -> bool:
        """In the mode that takes the companion's setpoints (PX4 OFFBOARD, ArduCopter GUIDED)."""
        raise NotImplementedError

    def on_setpoint(self, t_s: float, sp: PositionTarget, position: Target3D | None = None) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED: whether it was taken."""
        raise NotImplementedError

    def target(self) -> Target3D | None:
        """What the position controller tracks now (None: nothing, e.g. disarmed)."""
        raise NotImplementedError

    def _setpoint_usable(self, sp: PositionTarget) -> bool:
        if sp.frame != codec.MAV_FRAME_LOCAL_NED:
            self.events["setpoint_bad_frame"] += 1
            return False
        if (sp.type_mask & ~self.yaw_bits) not in self.supported_masks:
            self.events["setpoint_unsupported_mask"] += 1
            return False
        return True

    def _target_of(self, sp: PositionTarget) -> Target3D:
        """The target a usable setpoint sets: feed-forward the type_mask ignores is 0 (counted by kind)."""
        use_vel = not (sp.type_mask & codec.IGNORE_VX)
        use_acc = not (sp.type_mask & codec.IGNORE_AX)
        self.events["setpoints_with_acceleration" if use_acc else "setpoints_with_velocity" if use_vel else "setpoints_position_only"] += 1
        return Target3D(
            sp.north_m, sp.east_m, sp.down_m,
            sp.vn_m_s if use_vel else 0.0, sp.ve_m_s if use_vel else 0.0,
            sp.an_m_s2 if use_acc else 0.0, sp.ae_m_s2 if use_acc else 0.0,
        )

    def request_mode(self, t_s: float, base_mode: float, custom_main: float, custom_sub: float, position: Target3D) -> int:
        """MAV_CMD_DO_SET_MODE -> MAV_RESULT (logged raw first)."""
        self.mode_requests.append((t_s, int(base_mode), int(custom_main), int(custom_sub)))
        if not int(base_mode) & codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_UNSUPPORTED
        return self.set_mode(t_s, base_mode, custom_main, custom_sub, position)

    def set_mode(self, t_s: float, base_mode: float, custom_main: float, custom_sub: float, position: Target3D) -> int:
        mode, refusal = self._mode_for(t_s, int(custom_main), int(custom_sub))
        if mode is None:
            return refusal
        if self.events["mode_change_acked_not_taken"] < self.ignore_mode_changes:
            self.events["mode_change_acked_not_taken"] += 1
            return M.MAV_RESULT_ACCEPTED
        self._enter(t_s, mode, position)
        return M.MAV_RESULT_ACCEPTED

    def _mode_for(self, t_s: float, custom_main: int, custom_sub: int) -> tuple[int | None, int]:
        """The custom mode a DO_SET_MODE asks for, or (None, the MAV_RESULT refusing it)."""
        raise NotImplementedError

    def takeoff(self, t_s: float, altitude_m: float, position: Target3D, landed: bool) -> int:
        return M.MAV_RESULT_UNSUPPORTED

    land_mode = 0

    def land(self, t_s: float, position: Target3D) -> int:
        """MAV_CMD_NAV_LAND: land where it is."""
        self._enter(t_s, self.land_mode, position)
        return M.MAV_RESULT_ACCEPTED

    def _enter(self, t_s: float, mode: int, position: Target3D) -> None:
        if mode != self.custom_mode:
            self.mode_log.append((t_s, self.mode_name(mode)))
        self.custom_mode = mode

    def arm(self, t_s: float, arm: bool, force: bool, landed: bool) -> int:
        if arm:
            if not self.armed:
                self.mode_log.append((t_s, "ARMED"))
            self.armed = True
            return M.MAV_RESULT_ACCEPTED
        if not landed and not force:
            return M.MAV_RESULT_DENIED  # no disarming in the air
        self._disarm(t_s)
        return M.MAV_RESULT_ACCEPTED

    def _disarm(self, t_s: float) -> None:
        if self.armed:
            self.mode_log.append((t_s, "DISARMED"))
        self.armed = False

    def tick(self, t_s: float, position: Target3D, landed: bool) -> None:
        pass

    @property
    def base_mode(self) -> int:
        return codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (codec.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)


class Px4Autopilot(EmulatedAutopilot):
    autopilot_id = codec.MAV_AUTOPILOT_PX4
    initial_mode = LOITER
    land_mode = LAND

    def __init__(self, rules: OffboardRules = OffboardRules()) -> None:
        super().__init__()
        self.rules = rules
        self._stream_start_s: float | None = None
        self._last_setpoint_s: float | None = None

    def mode_name(self, mode: int) -> str:
        return codec.px4_mode_name(mode)

    # -- inputs --------------------------------------------------------------

    def on_setpoint(self, t_s: float, sp: PositionTarget, position: Target3D | None = None) -> bool:
        if not self._setpoint_usable(sp):
            return False
        gap_ok = self._last_setpoint_s is not None and t_s - self._last_setpoint_s <= 1.0 / self.rules.min_stream_rate_hz
        if not gap_ok:
            self._stream_start_s = t_s
        self._last_setpoint_s = t_s
        self.offboard_target = self._target_of(sp)
        self.events["setpoints"] += 1
        return True

    @property
    def in_control_mode(self) -> bool:
        return self.custom_mode == OFFBOARD

    def stream_ok(self, t_s: float) -> bool:
        return (
            self._stream_start_s is not None
            and self._last_setpoint_s is not None
            and t_s - self._last_setpoint_s <= 1.0 / self.rules.min_stream_rate_hz
            and self._last_setpoint_s - self._stream_start_s >= self.rules.min_stream_duration_s
        )

    def _mode_for(self, t_s: float, main: int, sub: int) -> tuple[int | None, int]:
        if main == codec.PX4_MAIN_OFFBOARD:
            if not self.stream_ok(t_s):
                self.events["offboard_denied_no_stream"] += 1
                return None, M.MAV_RESULT_DENIED
            return OFFBOARD, M.MAV_RESULT_ACCEPTED
        if main == codec.PX4_MAIN_AUTO and sub in (codec.PX4_AUTO_LOITER, 0):
            return LOITER, M.MAV_RESULT_ACCEPTED
        if main == codec.PX4_MAIN_AUTO and sub == codec.PX4_AUTO_LAND:
            return LAND, M.MAV_RESULT_ACCEPTED
        if main == codec.PX4_MAIN_POSCTL:
            return POSCTL, M.MAV_RESULT_ACCEPTED
        return None, M.MAV_RESULT_UNSUPPORTED

    def _enter(self, t_s: float, mode: int, position: Target3D) -> None:
        super()._enter(t_s, mode, position)
        if mode in (LOITER, POSCTL):
            self.hold_target = position
        if mode == LAND:
            self.hold_target = Target3D(position.north_m, position.east_m, 0.0)

    # -- per physics step ----------------------------------------------------

    def tick(self, t_s: float, position: Target3D, landed: bool) -> None:
        if self.custom_mode == OFFBOARD and (
            self._last_setpoint_s is None or t_s - self._last_setpoint_s > self.rules.loss_timeout_s
        ):
            self.events["offboard_lost_failover"] += 1
            self._enter(t_s, LOITER, position)

    def target(self) -> Target3D | None:
        """What the position controller tracks now (None: nothing, e.g. disarmed)."""
        if not self.armed:
            return None
        if self.custom_mode == OFFBOARD:
            return self.offboard_target
        return self.hold_target


# ArduCopter custom modes (the same numbers as companion.autopilots; kept here so
# the emulator does not read the daemon's profile to decide what it accepts).
COPTER_STABILIZE, COPTER_GUIDED, COPTER_LOITER, COPTER_RTL, COPTER_LAND = 0, 4, 5, 6, 9
COPTER_NAMES = {COPTER_STABILIZE: "STABILIZE", COPTER_GUIDED: "GUIDED", COPTER_LOITER: "LOITER",
                COPTER_RTL: "RTL", COPTER_LAND: "LAND"}


@dataclass(frozen=True)
class ArduCopterRules:
    ekf_settle_s: NonNeg = 3.0  # no position estimate (no LOCAL_POSITION_NED, no arming) before this
    arm_ready_s: NonNeg = 8.0  # arming refused ("Need Position Estimate") before this, though positions flow
    disarm_delay_s: Positive = 10.0  # DISARM_DELAY: armed on the ground this long -> disarmed
    takeoff_tolerance_m: Positive = 0.1  # GUIDED takeoff complete within this of its altitude
    rtl_alt_m: Positive = 12.0  # RTL_ALT: RTL climbs to this height before it flies home [m]
    land_speed_m_s: Positive = 0.5  # LAND_SPEED: the last of a landing (LAND, RTL's), about this fast [m/s]


class ArduCopterAutopilot(EmulatedAutopilot):
    autopilot_id = codec.MAV_AUTOPILOT_ARDUPILOTMEGA
    streams_by_default = False
    initial_mode = COPTER_STABILIZE
    land_mode = COPTER_LAND
    # ArduCopter takes the same targets with or without the force bit (e.g. 0x0DF8 and 0x0FF8).
    supported_masks = _SUPPORTED_MASKS
    yaw_bits = _YAW_BITS | codec.FORCE_SETPOINT

    def __init__(self, rules: ArduCopterRules = ArduCopterRules()) -> None:
        super().__init__()
        self.rules = rules
        self._armed_on_ground_s: float | None = None
        self._takeoff_down_m: float | None = None  # a GUIDED takeoff in progress, to this down
        self.airborne_guided = False  # takeoff done: position targets move the vehicle
        self.home: tuple[float, float] = (0.0, 0.0)  # north_m, east_m: where it took off (RTL comes back here)
        self._rtl_stage = "climb"  # RTL: climb, then home, then LAND

    def mode_name(self, mode: int) -> str:
        return COPTER_NAMES.get(mode, f"mode{mode}")

    def has_position_estimate(self, t_s: float) -> bool:
        return t_s >= self.rules.ekf_settle_s

    @property
    def in_control_mode(self) -> bool:
        return self.custom_mode == COPTER_GUIDED

    def on_setpoint(self, t_s: float, sp: PositionTarget, position: Target3D | None = None) -> bool:
        """``position``: where the copter believes it is (a refused force setpoint stops it there)."""
        if not self._setpoint_usable(sp):
            return False
        if self.custom_mode != COPTER_GUIDED or not self.armed:
            self.events["setpoint_not_guided"] += 1
            return False
        if sp.type_mask & codec.FORCE_SETPOINT and not sp.type_mask & codec.IGNORE_ACCEL:
            # GCS_Mavlink: "Force inputs are not supported" -> mode_guided.init(true): stop here
            self.events["setpoint_force_refused"] += 1
            if position is not None and self.airborne_guided:
                self.offboard_target = Target3D(position.north_m, position.east_m, position.down_m)
            return False
        if not self.airborne_guided:
            self.events["setpoint_before_takeoff"] += 1  # a GUIDED copter on the ground needs NAV_TAKEOFF
            return False
        self.offboard_target = self._target_of(sp)
        self._takeoff_down_m = None
        self.events["setpoints"] += 1
        return True

    def _mode_for(self, t_s: float, main: int, sub: int) -> tuple[int | None, int]:
        if main not in COPTER_NAMES:
            self.events["mode_unsupported"] += 1
            return None, M.MAV_RESULT_FAILED
        return main, M.MAV_RESULT_ACCEPTED

    def _enter(self, t_s: float, mode: int, position: Target3D) -> None:
        if mode == self.custom_mode:
            return
        super()._enter(t_s, mode, position)
        self.hold_target = position
        if mode == COPTER_GUIDED:
            # entering GUIDED in the air: hold here until a target comes
            self.offboard_target = position
            self.airborne_guided = position.down_m < -0.2
        else:
            self.airborne_guided = False
            self._takeoff_down_m = None
        if mode == COPTER_LAND:
            self.hold_target = Target3D(position.north_m, position.east_m, 0.0)
        if mode == COPTER_RTL:  # climb where it is first
            self._rtl_stage = "climb"
            self.hold_target = Target3D(position.north_m, position.east_m, min(position.down_m, -self.rules.rtl_alt_m))

    def arm(self, t_s: float, arm: bool, force: bool, landed: bool) -> int:
        if arm and not self.armed and not force and (not self.has_position_estimate(t_s) or t_s < self.rules.arm_ready_s):
            self.events["arm_refused_need_position_estimate"] += 1
            return M.MAV_RESULT_FAILED
        result = super().arm(t_s, arm, force, landed)
        if arm and self.armed and landed:
            self._armed_on_ground_s = t_s
        return result

    def takeoff(self, t_s: float, altitude_m: float, position: Target3D, landed: bool) -> int:
        if self.custom_mode != COPTER_GUIDED or not self.armed or not landed or not altitude_m > 0:
            self.events["takeoff_refused"] += 1
            return M.MAV_RESULT_FAILED
        self._takeoff_down_m = -altitude_m
        self.home = (position.north_m, position.east_m)
        self.offboard_target = Target3D(position.north_m, position.east_m, -altitude_m)
        self.events["takeoffs"] += 1
        return M.MAV_RESULT_ACCEPTED

    def tick(self, t_s: float, position: Target3D, landed: bool) -> None:
        if self.armed and landed and self._takeoff_down_m is None and self.custom_mode != COPTER_LAND:
            if self._armed_on_ground_s is None:
                self._armed_on_ground_s = t_s
            elif t_s - self._armed_on_ground_s >= self.rules.disarm_delay_s:
                self.events["auto_disarm_on_ground"] += 1
                self._disarm(t_s)
        else:
            self._armed_on_ground_s = None
        if self._takeoff_down_m is not None and abs(position.down_m - self._takeoff_down_m) <= self.rules.takeoff_tolerance_m:
            self._takeoff_down_m = None
            self.airborne_guided = True
            self.events["takeoff_complete"] += 1
        if self.custom_mode == COPTER_RTL and self.hold_target is not None:
            ht = self.hold_target
            if self._rtl_stage == "climb" and abs(position.down_m - ht.down_m) < 0.3:
                self._rtl_stage = "home"  # at its return height: home at this height
                self.hold_target = Target3D(self.home[0], self.home[1], ht.down_m)
            elif self._rtl_stage == "home" and math.hypot(position.north_m - self.home[0], position.east_m - self.home[1]) < 0.2:
                self._enter(t_s, COPTER_LAND, position)
        if self.custom_mode == COPTER_LAND and landed and self.armed:
            self._disarm(t_s)
        elif self.custom_mode == COPTER_LAND and self.hold_target is not None:
            # a target land_speed x 1 s below: the altitude's first-order response (1 s) descends about that fast
            ht = self.hold_target
            self.hold_target = Target3D(ht.north_m, ht.east_m, min(0.0, position.down_m + self.rules.land_speed_m_s))

    def target(self) -> Target3D | None:
        if not self.armed:
            return None
        if self.custom_mode == COPTER_GUIDED:
            return self.offboard_target
        return self.hold_target


def make_autopilot(kind: str, offboard: OffboardRules = OffboardRules(), ardu: ArduCopterRules = ArduCopterRules()) -> EmulatedAutopilot:
    if kind == "px4":
        return Px4Autopilot(offboard)
    if kind == "ardupilot":
        return ArduCopterAutopilot(ardu)
    raise ValueError(f"unknown autopilot {kind!r} (expected 'px4' or 'ardupilot')")
