"""A PX4-like autopilot personality for the emulated vehicle.  Pure: time in, decisions out.

Rules (as PX4 behaves for an offboard companion):

* Starts disarmed, landed, in AUTO.LOITER (hold).
* OFFBOARD (custom main mode 6) is accepted only after position setpoints
  have streamed for ``min_stream_duration_s`` with no gap longer than
  1/``min_stream_rate_hz`` (PX4: > 2 Hz for about 1 s); otherwise DENIED.
* In OFFBOARD, when setpoints stop for ``loss_timeout_s`` (COM_OF_LOSS_T),
  the vehicle fails over to AUTO.LOITER, holding where it is.
* Setpoints move the vehicle only in OFFBOARD; in hold it keeps the position
  captured when it entered hold.
* SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, position or
  position + velocity (feed-forward); other type_mask combinations are
  counted and ignored.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from companion.link import codec
from companion.link.codec import M, PositionTarget

OFFBOARD = codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD)
LOITER = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)
POSCTL = codec.px4_custom_mode(codec.PX4_MAIN_POSCTL)
LAND = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LAND)

# Position bits must be used, acceleration/force ignored; yaw bits are free.
_YAW_BITS = codec.IGNORE_YAW | codec.IGNORE_YAW_RATE
_SUPPORTED_MASKS = {codec.TYPE_MASK_POSITION & ~_YAW_BITS, codec.TYPE_MASK_POSITION_VELOCITY & ~_YAW_BITS}


@dataclass(frozen=True)
class OffboardRules:
    min_stream_rate_hz: float = 2.0
    min_stream_duration_s: float = 1.0
    loss_timeout_s: float = 1.0


@dataclass(frozen=True)
class Target3D:
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0


class Px4Autopilot:
    autopilot_id = codec.MAV_AUTOPILOT_PX4

    def __init__(self, rules: OffboardRules = OffboardRules()) -> None:
        self.rules = rules
        self.armed = False
        self.custom_mode = LOITER
        self.offboard_target: Target3D | None = None
        self.hold_target: Target3D | None = None
        self._stream_start_s: float | None = None
        self._last_setpoint_s: float | None = None
        self.events: Counter[str] = Counter()
        self.mode_log: list[tuple[float, str]] = []
        # Fault injection: ACK a mode change but do not take it (a real autopilot can).
        self.ignore_mode_changes = False

    # -- inputs --------------------------------------------------------------

    def on_setpoint(self, t_s: float, sp: PositionTarget) -> bool:
        if sp.frame != codec.MAV_FRAME_LOCAL_NED:
            self.events["setpoint_bad_frame"] += 1
            return False
        if (sp.type_mask & ~_YAW_BITS) not in _SUPPORTED_MASKS:
            self.events["setpoint_unsupported_mask"] += 1
            return False
        gap_ok = self._last_setpoint_s is not None and t_s - self._last_setpoint_s <= 1.0 / self.rules.min_stream_rate_hz
        if not gap_ok:
            self._stream_start_s = t_s
        self._last_setpoint_s = t_s
        use_vel = not (sp.type_mask & codec.IGNORE_VX)
        self.offboard_target = Target3D(
            sp.north_m, sp.east_m, sp.down_m, sp.vn_m_s if use_vel else 0.0, sp.ve_m_s if use_vel else 0.0
        )
        self.events["setpoints"] += 1
        return True

    def stream_ok(self, t_s: float) -> bool:
        return (
            self._stream_start_s is not None
            and self._last_setpoint_s is not None
            and t_s - self._last_setpoint_s <= 1.0 / self.rules.min_stream_rate_hz
            and self._last_setpoint_s - self._stream_start_s >= self.rules.min_stream_duration_s
        )

    def set_mode(self, t_s: float, base_mode: float, custom_main: float, custom_sub: float, position: Target3D) -> int:
        """MAV_CMD_DO_SET_MODE -> MAV_RESULT."""
        if not int(base_mode) & codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_UNSUPPORTED
        main, sub = int(custom_main), int(custom_sub)
        if main == codec.PX4_MAIN_OFFBOARD:
            if not self.stream_ok(t_s):
                self.events["offboard_denied_no_stream"] += 1
                return M.MAV_RESULT_DENIED
            mode = OFFBOARD
        elif main == codec.PX4_MAIN_AUTO and sub in (codec.PX4_AUTO_LOITER, 0):
            mode = LOITER
        elif main == codec.PX4_MAIN_AUTO and sub == codec.PX4_AUTO_LAND:
            mode = LAND
        elif main == codec.PX4_MAIN_POSCTL:
            mode = POSCTL
        else:
            return M.MAV_RESULT_UNSUPPORTED
        if self.ignore_mode_changes:
            self.events["mode_change_acked_not_taken"] += 1
            return M.MAV_RESULT_ACCEPTED
        self._enter(t_s, mode, position)
        return M.MAV_RESULT_ACCEPTED

    def arm(self, t_s: float, arm: bool, force: bool, landed: bool) -> int:
        if arm:
            self.armed = True
            self.mode_log.append((t_s, "ARMED"))
            return M.MAV_RESULT_ACCEPTED
        if not landed and not force:
            return M.MAV_RESULT_DENIED  # no disarming in the air
        self.armed = False
        self.mode_log.append((t_s, "DISARMED"))
        return M.MAV_RESULT_ACCEPTED

    def _enter(self, t_s: float, mode: int, position: Target3D) -> None:
        if mode != self.custom_mode:
            self.mode_log.append((t_s, codec.px4_mode_name(mode)))
        if mode in (LOITER, POSCTL):
            self.hold_target = position
        if mode == LAND:
            self.hold_target = Target3D(position.north_m, position.east_m, 0.0)
        self.custom_mode = mode

    # -- per physics step ----------------------------------------------------

    def tick(self, t_s: float, position: Target3D) -> None:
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

    @property
    def base_mode(self) -> int:
        return codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (codec.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
