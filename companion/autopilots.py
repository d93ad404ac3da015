"""Autopilot profiles: what the daemon may send to each autopilot.  Pure: no I/O.

The daemon learns the autopilot from the vehicle's HEARTBEAT (``autopilot``
field) and picks a profile with :func:`profile_for`.  A profile owns every
number that differs between autopilots -- mode numbers above all: on
ArduCopter ``MAV_CMD_DO_SET_MODE(1, 6)`` (PX4's OFFBOARD) means RTL.  There
is no profile for an unknown autopilot, and then the daemon sends it no
command at all.

=====================  ===============================  ================================
                       PX4                              ArduPilot Copter
=====================  ===============================  ================================
control mode           OFFBOARD (main 6)                GUIDED (4)
request it             DO_SET_MODE(1, 6, 0) after       DO_SET_MODE(1, 4)
                       >= 1 s of setpoint stream
arm                    ARM_DISARM(1), a few retries     ARM_DISARM(1), retried for tens
                                                        of seconds while the EKF settles
take off               position setpoints at altitude   MAV_CMD_NAV_TAKEOFF(alt), no
                                                        setpoints until it is up
setpoint type_mask     0x0DF8 (position interface)      0x0FF8 (position interface)
                       0x0C00 (trajectory: pos+vel+acc)  0x0C00 (trajectory: pos+vel+acc)
hold on stop           AUTO.LOITER                      LOITER (5)
setpoints stop         failover after COM_OF_LOSS_T     hovers at the last target
pilot took over        any mode other than OFFBOARD     any mode other than GUIDED
=====================  ===============================  ================================
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.link import codec

# ArduCopter custom_mode numbers (HEARTBEAT.custom_mode and DO_SET_MODE param2).
COPTER_STABILIZE, COPTER_ALT_HOLD, COPTER_AUTO, COPTER_GUIDED, COPTER_LOITER, COPTER_RTL = 0, 2, 3, 4, 5, 6
COPTER_LAND, COPTER_POSHOLD, COPTER_BRAKE = 9, 16, 17
COPTER_MODE_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                     7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS", 21: "SMART_RTL"}


@dataclass(frozen=True)
class Profile:
    name: str
    autopilot_id: int  # HEARTBEAT.autopilot
    control_mode_name: str
    hold_mode_name: str
    # DO_SET_MODE params (base_mode, custom_main, custom_sub) that request each mode.
    control_mode_params: tuple[float, float, float]
    hold_mode_params: tuple[float, float, float]
    type_mask: int
    # PX4 accepts OFFBOARD only after setpoints have streamed for a while.
    needs_prestream: bool
    # ArduCopter: GUIDED, arm, then MAV_CMD_NAV_TAKEOFF; position targets move it only once airborne.
    takeoff_command: bool
    # At least this many arming attempts (vehicle.command_retries if that is more): arming is
    # refused for tens of seconds after an ArduPilot boot ("Need Position Estimate").
    min_arm_attempts: int
    # A failover when setpoints stop (PX4's COM_OBL_RC_ACT hold); ArduPilot never times out a position target.
    failover_mode_name: str | None
    # How the autopilot turns GPS into its local frame (companion.geo.PROJECTIONS): a lat/lon
    # target must be placed with the same formula.
    projection: str
    # vehicle.interface "auto": what this autopilot is sent.  Both PX4 and ArduCopter track
    # position + velocity + acceleration with their own cascaded loops (feed-forward), which
    # no identified second-order model of a position step describes: "trajectory".
    default_interface: str = "trajectory"
    # The message the autopilot reports its estimator's health in, asked for with SET_MESSAGE_INTERVAL
    # (companion.control.estimate); None: none read (PX4: only its positions' jumps).
    estimator_report_id: int | None = None

    def in_control_mode(self, custom_mode: int) -> bool:
        raise NotImplementedError

    def in_hold_mode(self, custom_mode: int) -> bool:
        raise NotImplementedError

    def mode_name(self, custom_mode: int) -> str:
        raise NotImplementedError

    def in_failsafe_mode(self, custom_mode: int) -> bool:
        """Returning or landing: the daemon never takes a vehicle out of these."""
        raise NotImplementedError


@dataclass(frozen=True)
class Px4Profile(Profile):
    def in_control_mode(self, custom_mode: int) -> bool:
        return codec.px4_main_mode(custom_mode) == codec.PX4_MAIN_OFFBOARD

    def in_hold_mode(self, custom_mode: int) -> bool:
        return (codec.px4_main_mode(custom_mode), codec.px4_sub_mode(custom_mode)) == (codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)

    def mode_name(self, custom_mode: int) -> str:
        return codec.px4_mode_name(custom_mode)

    def in_failsafe_mode(self, custom_mode: int) -> bool:
        return (codec.px4_main_mode(custom_mode) == codec.PX4_MAIN_AUTO
                and codec.px4_sub_mode(custom_mode) in (codec.PX4_AUTO_RTL, codec.PX4_AUTO_LAND, 7))  # 7: AUTO.RTGS


@dataclass(frozen=True)
class ArduCopterProfile(Profile):
    def in_control_mode(self, custom_mode: int) -> bool:
        return custom_mode == COPTER_GUIDED

    def in_hold_mode(self, custom_mode: int) -> bool:
        return custom_mode == COPTER_LOITER

    def mode_name(self, custom_mode: int) -> str:
        return COPTER_MODE_NAMES.get(custom_mode, f"mode{custom_mode}")

    def in_failsafe_mode(self, custom_mode: int) -> bool:
        return custom_mode in (COPTER_RTL, COPTER_LAND, 21)  # 21: SMART_RTL


_CUSTOM = float(codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)

PX4 = Px4Profile(
    name="px4", autopilot_id=codec.MAV_AUTOPILOT_PX4,
    control_mode_name="OFFBOARD", hold_mode_name="AUTO.LOITER",
    control_mode_params=(_CUSTOM, codec.PX4_MAIN_OFFBOARD, 0),
    hold_mode_params=(_CUSTOM, codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER),
    type_mask=codec.TYPE_MASK_POSITION,
    needs_prestream=True, takeoff_command=False, min_arm_attempts=1, failover_mode_name="AUTO.LOITER", projection="px4",
)

ARDUCOPTER = ArduCopterProfile(
    name="ardupilot", autopilot_id=codec.MAV_AUTOPILOT_ARDUPILOTMEGA,
    control_mode_name="GUIDED", hold_mode_name="LOITER",
    control_mode_params=(_CUSTOM, COPTER_GUIDED, 0),
    hold_mode_params=(_CUSTOM, COPTER_LOITER, 0),
    type_mask=codec.TYPE_MASK_POSITION | codec.FORCE_SETPOINT,  # 0x0FF8, as ArduCopter SITL accepts
    needs_prestream=False, takeoff_command=True, min_arm_attempts=60, failover_mode_name=None, projection="ardupilot",
    estimator_report_id=codec.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
)

PROFILES = {p.autopilot_id: p for p in (PX4, ARDUCOPTER)}
BY_NAME = {p.name: p for p in (PX4, ARDUCOPTER)}

# Vehicle types an ArduPilot HEARTBEAT may carry for which the Copter profile applies.
_COPTER_TYPES = {
    codec.M.MAV_TYPE_QUADROTOR, codec.M.MAV_TYPE_HEXAROTOR, codec.M.MAV_TYPE_OCTOROTOR,
    codec.M.MAV_TYPE_TRICOPTER, codec.M.MAV_TYPE_COAXIAL, codec.M.MAV_TYPE_HELICOPTER,
    codec.M.MAV_TYPE_DODECAROTOR, codec.M.MAV_TYPE_DECAROTOR,
}


def profile_for(autopilot: int, mav_type: int) -> tuple[Profile | None, str]:
    """The profile for a HEARTBEAT's (autopilot, type), or None and why not."""
    p = PROFILES.get(autopilot)
    if p is None:
        return None, f"autopilot {autopilot} has no profile (known: PX4 {codec.MAV_AUTOPILOT_PX4}, ArduPilot {codec.MAV_AUTOPILOT_ARDUPILOTMEGA})"
    if p is ARDUCOPTER and mav_type not in _COPTER_TYPES:
        # ArduPlane/Rover custom modes differ from Copter's (Plane's 4 is not GUIDED)
        return None, f"ArduPilot vehicle type {mav_type} is not a copter; only the Copter profile exists"
    return p, ""


def mode_name(autopilot: int, custom_mode: int) -> str:
    p = PROFILES.get(autopilot)
    return p.mode_name(custom_mode) if p is not None else f"custom {custom_mode}"
