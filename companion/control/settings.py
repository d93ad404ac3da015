"""The control core's settings and shared records: plain frozen dataclasses, no numpy.

Kept apart from the numerical modules so that the configuration loader and
the daemon's start-up path (which must send a first hold setpoint quickly)
never pay for importing numpy, scipy or osqp.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from companion.bounds import NonNeg, Positive, Range


@dataclass(frozen=True)
class MpcWeights:
    radius: NonNeg = 4.0  # on (r - R_ref)^2, per m^2
    radial_speed: NonNeg = 3.0  # on rdot^2
    rate: NonNeg = 200.0  # on (thdot - w_ref)^2
    separation: NonNeg = 5.0  # on sep^2
    u_radial: NonNeg = 0.2  # on u1^2
    u_angular: NonNeg = 2.0  # on u2^2


@dataclass(frozen=True)
class MpcLimits:
    u_radial_m_s2: Positive = 1.0  # |rddot|, the radial input, on every move
    u_angular_rad_s2: Positive = 0.5  # |thddot|, the angular input, on every move
    radial_speed_m_s: Positive = 0.5  # |rdot| over the horizon


@dataclass(frozen=True)
class SolverSettings:
    eps_abs: Positive = 1e-7
    eps_rel: NonNeg = 1e-7
    max_iter: Annotated[int, Range(ge=1)] = 4000
    # OSQP prints to stdout when polishing (even with verbose off): off by default.
    polishing: bool = False


@dataclass(frozen=True)
class MpcSettings:
    dt_s: Annotated[float, Range(gt=0.0, le=1.0)] = 0.1  # control period = prediction step [s]
    horizon: Annotated[int, Range(ge=1, le=100)] = 8  # prediction horizon Np, in steps of dt_s (the paper: 8)
    control_horizon: Annotated[int, Range(ge=1, le=100)] = 2  # control horizon Nc <= horizon (the paper: 2); moves after the Nc-th are held
    weights: MpcWeights = field(default_factory=MpcWeights)
    limits: MpcLimits = field(default_factory=MpcLimits)
    solver: SolverSettings = field(default_factory=SolverSettings)

    def __post_init__(self) -> None:
        if not 1 <= self.control_horizon <= self.horizon:
            raise ValueError(
                f"control_horizon must be between 1 and horizon ({self.horizon}), got {self.control_horizon}"
            )


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class MpcReference:
    """What one solve tracks: radius, desired rate and the neighbours' midpoint rate."""

    radius_m: float
    rate_rad_s: float
    neighbour_rate_rad_s: float


@dataclass(frozen=True)
class Target:
    """The point to circle: in the shared local frame (north_m, east_m), or geodetic.

    With ``lat_deg``/``lon_deg`` each daemon converts the target into its own
    vehicle's local NED frame from the vehicle's GPS_GLOBAL_ORIGIN (see
    ``companion.geo``); ``north_m``/``east_m`` then hold that conversion.
    """

    north_m: float = 0.0
    east_m: float = 0.0
    lat_deg: Annotated[float, Range(ge=-90.0, le=90.0)] | None = None
    lon_deg: Annotated[float, Range(ge=-180.0, le=180.0)] | None = None

    def __post_init__(self) -> None:
        if (self.lat_deg is None) != (self.lon_deg is None):
            raise ValueError("give both lat_deg and lon_deg, or neither")

    @property
    def geodetic(self) -> bool:
        return self.lat_deg is not None


@dataclass(frozen=True)
class TargetMotion:
    """The target's velocity and acceleration now, in the local NED frame (zeros: a fixed target).

    The controllers' ``target_motion``, set by their caller before each step together with
    ``mission`` (whose target is where the target is at that step): the polar state is taken
    relative to the target, and its motion is the reference's feed-forward.
    """

    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    an_m_s2: float = 0.0
    ae_m_s2: float = 0.0


FIXED_TARGET = TargetMotion()


@dataclass(frozen=True)
class MissionLimits:
    """What a live mission update (``companion.mission``) may ask for; anything else is refused, saying why."""

    radius_min_m: Positive = 1.0
    radius_max_m: Positive = 30.0
    rate_max_rad_s: Positive = 0.5  # |rate|; either direction
    speed_max_m_s: Positive = 3.0  # radius x |rate|: the speed along the circle
    # A new target (or a followed one) at most this far from the configured target [m] (a fence).
    target_max_distance_m: Positive = 500.0


@dataclass(frozen=True)
class TransitionSettings:
    """How the team moves from one mission to the next (a retarget, a new radius or rate).

    The circle's centre, radius and rate each move to their new values along a smooth
    profile within these limits (``companion.mission``): the team keeps circling, spaced,
    while its circle moves.
    """

    target_speed_m_s: Positive = 1.0
    target_accel_m_s2: Positive = 0.5
    radius_speed_m_s: Positive = 0.25
    rate_accel_rad_s2: Positive = 0.05


@dataclass(frozen=True)
class FollowSettings:
    """A moving target: another MAVLink system's FOLLOW_TARGET or GLOBAL_POSITION_INT."""

    # Follow this system id from the start (null: the fixed ``target``; a live update can set it).
    sysid: Annotated[int, Range(ge=1, le=255)] | None = None
    # Unheard this long [s]: the target is stale; until then its last fix is extrapolated.
    timeout_s: Annotated[float, Range(gt=0.0, le=60.0)] = 3.0
    # A stale target: "hold_circle" circles where it was last (its motion stopped smoothly);
    # "stop": stop encircling and hold where each vehicle is.
    on_stale: Literal["hold_circle", "stop"] = "hold_circle"
    # The target's velocity from its fixes (when the message carries none) is low-passed so [s].
    velocity_time_constant_s: Positive = 1.0
    # A target faster than this [m/s] is not chased (the vehicles fly its speed plus the circle's):
    # it is taken as stale until it is slower again.
    max_speed_m_s: Positive = 2.0


@dataclass(frozen=True)
class Mission:
    """What the team is asked to do: circle ``target`` at ``radius_m`` and ``rate_rad_s``."""

    target: Target = field(default_factory=Target)
    radius_m: Positive = 2.0  # the circle's radius about the target [m]
    rate_rad_s: float = 0.15  # the angular rate along the circle [rad/s]; positive: clockwise seen from above
    # No two vehicles closer than this, in transit and on the circle [m] (companion.control.separation);
    # 0: no separation kept (the paper's formulation).  Every teammate must fly the same value.
    min_separation_m: NonNeg = 1.0
    # Live missions (companion.mission): the bounds of an update, how the team moves to it, a
    # moving target.  Every teammate must fly the same values.
    limits: MissionLimits = field(default_factory=MissionLimits)
    transition: TransitionSettings = field(default_factory=TransitionSettings)
    follow: FollowSettings = field(default_factory=FollowSettings)


@dataclass(frozen=True)
class DisturbanceObserverSettings:
    """The constant input-disturbance estimate of ``companion.control.disturbance``."""

    enabled: bool = True
    # First-order low-pass of the per-step estimate [s]: shorter follows a
    # changing (e.g. rotating) disturbance closer, longer passes less noise.
    time_constant_s: Positive = 0.5
    # Clamp of the radial and of the tangential estimate [m/s^2]: garbage
    # cannot wind it up, and the input limits keep room to control.
    max_m_s2: NonNeg = 0.5
    # A longer gap between two control steps restarts the estimate from zero.
    max_gap_s: Positive = 0.5
    # Compare each velocity change with the inputs the vehicle flew over it: those sent the
    # vehicle link's delay earlier, as the daemon measures it (TIMESYNC, companion.link.latency).
    # Off: with the last input sent (no delay).
    measured_delay: bool = True


@dataclass(frozen=True)
class TrajectorySettings:
    """The trajectory interface (``companion.control.trajectory``, ``vehicle.interface: trajectory``).

    The MPC plans a reference on the kinematic polar model and the autopilot's own
    position loop tracks it (position + velocity + acceleration feed-forward).  The
    offset between where the vehicle is and its reference is estimated slowly and
    planned around, so what the vehicle does (not only its reference) meets the mission.
    """

    # The offset vehicle - reference is estimated as a part that turns with the vehicle
    # (radial and along the track: loop lag, limits) plus a part fixed in the local frame
    # (wind, a trim), each by a Kalman filter that behaves as a low-pass of this time
    # constant [s]: longer passes less estimator noise into the reference, shorter corrects sooner.
    offset_time_constant_s: Positive = 2.0
    fixed_offset_time_constant_s: Positive = 10.0
    # Clamp of each part's estimate [m] (its length).
    max_offset_m: NonNeg = 0.5
    # The vehicle this far from its reference [m]: it is not following (a limit, wind, a
    # pilot): the reference restarts from the vehicle (counted as reference_reset).
    reset_error_m: Positive = 1.0
    # The reference is sampled this far ahead of the vehicle time of the position that
    # triggered the send [s]: the link and loop delay before the autopilot acts on it.
    lead_s: Annotated[float, Range(ge=0.0, le=1.0)] = 0.0
    # A longer gap between two control steps [s] restarts the reference from the vehicle.
    max_gap_s: Positive = 0.5
    # The autopilot's own floor: fly the mission's ideal circle (position + velocity + acceleration,
    # from the vehicle's angle when it starts) with no feedback at all, no MPC, no offsets.  One
    # vehicle alone (``companion sitl --floor``, daemon ``--open-loop``): with a teammate heard
    # it flies the closed loop instead (counted as open_loop_refused_team).
    open_loop: bool = False


@dataclass(frozen=True)
class SlotSettings:
    """The slot law (``formation_law: slots``, ``companion.control.formation``).

    Every vehicle derives the same evenly spaced slots from every shared angle (order
    kept, the rotation that moves the team least) and steers to its own: its rate is
    the mission's plus ``gain_per_s`` x its slot error.  The team's largest correction
    is kept to ``max_speed_m_s`` along the circle by scaling every vehicle's by the same
    factor, so the corrections still sum to zero (the mean rate stays the mission's).
    A vehicle crossing the circle slowly (``gap_max_speed_m_s``) is given a slot of its own.
    """

    gain_per_s: Positive = 0.5  # rate correction per radian of slot error [1/s]
    # Forming up (companion.control.formation.FormingUp): this gain from the start, and again once
    # the team's largest slot error is over forming_enter_rad, until it is within forming_exit_rad
    # (easing to gain_per_s from twice that); formed, gain_per_s alone [1/s, rad, rad]
    forming_gain_per_s: Positive = 1.5
    forming_enter_rad: Positive = 0.1
    forming_exit_rad: Positive = 0.02
    max_speed_m_s: Positive = 1.5  # the team's largest correction, as a speed along the circle at R_D [m/s]
    # A vehicle out of the formation on the circle (descending onto it, taking off, a pilot holding
    # it there) whose angle turns slowly enough, its gap moving along the circle no faster than
    # this, is given a slot: the team opens a gap for it.  Faster (flown across) it is only gone round [m/s]
    gap_max_speed_m_s: NonNeg = 0.5

    def __post_init__(self) -> None:
        if not self.forming_enter_rad > self.forming_exit_rad:
            raise ValueError(f"forming_enter_rad ({self.forming_enter_rad}) must be more than forming_exit_rad ({self.forming_exit_rad})")


@dataclass(frozen=True)
class SeparationSettings:
    """How ``mission.min_separation_m`` is kept (``companion.control.separation``).

    Each vehicle's MPC keeps its predicted path inside its own cell: the half-planes
    that split it from each teammate within reach, ``(min_separation_m + margin_m) / 2``
    off their bisector (a buffered Voronoi cell), turning about the target with the pair.
    """

    # Added to the minimum separation when the cells are built [m]: what the cells do not
    # model (the autopilot's tracking error, the linearization over a step).
    margin_m: NonNeg = 0.2
    # Teammates farther than min separation + margin + this [m] are not constrained.
    reach_m: NonNeg = 3.0
    # At most this many teammates (the nearest within reach) are constrained.
    max_neighbours: Annotated[int, Range(ge=1, le=50)] = 6
    # A share grows this uncertain per second of age [m/s] (a teammate's radial speed is not shared).
    uncertainty_m_s: NonNeg = 0.5
    # A lost teammate (unheard for team.stale_after_s: its daemon stopped, its vehicle holds) stays
    # in the cells as a fixed point, this uncertain: uncertainty_m_s x this many seconds [s].
    lost_uncertainty_s: NonNeg = 1.0
    # A teammate out of the formation (taking off, flown by its pilot, returning, landing) is not
    # an obstacle when it is higher than this vehicle by this much [m] or more, widened by its climb
    # rate x obstacle_lookahead_s (heights above each vehicle's own local origin: a team that takes
    # off from one field); one below is always gone round (a LAND would come down on it).  A
    # teammate of unknown height, a lost one or one in the formation is an obstacle at every height.
    vertical_clearance_m: NonNeg = 1.5
    # How far ahead an obstacle's motion is looked [s]: its climb (the layer above) and how fast it
    # closes in (reach: one coming at 3 m/s is constrained this many seconds x 3 m/s sooner).
    obstacle_lookahead_s: NonNeg = 2.0
    # A teammate whose horizontal estimate is in doubt (companion.control.estimate) may be this much
    # farther from where it says it is [m]: kept clear of by that much more, as an obstacle that
    # does not give way, while it is in this vehicle's layer (its height, barometric, still holds).
    doubt_margin_m: NonNeg = 2.0
    # Cost per metre that a cell is entered (an exact penalty: only what braking within the
    # limits cannot avoid, or starts closer than the separation, ever pays it).
    violation_weight: Positive = 1.0e4


@dataclass(frozen=True)
class EstimateSettings:
    """When this vehicle's own horizontal estimate is in doubt, and what it then does (``companion.control.estimate``).

    In doubt, the vehicle keeps its slot but climbs ``doubt_layer_m`` above the circle, where its
    teammates do not need to know where it is horizontally, and says so in its share; it comes
    back down once the estimate has been good for ``clear_after_s``.
    """

    # The autopilot's horizontal position innovation, as EKF_STATUS_REPORT's pos_horiz_variance
    # (ArduPilot: the square root of the test ratio; about 0.01 in steady flight, 0.7-0.8 the
    # moment a 3 m GPS glitch starts or ends): above this, the estimate is in doubt.
    max_pos_horiz_innovation: Positive = 0.3
    # A LOCAL_POSITION_NED this far [m] from where the last one and the velocities put it: an
    # estimator reset (PX4, ArduPilot) or a jump: in doubt.
    max_position_jump_m: Positive = 0.5
    # In doubt until the estimate has been good this long [s] (vehicle time).
    clear_after_s: Annotated[float, Range(ge=0.0, le=600.0)] = 8.0
    # How far above the circle a vehicle in doubt flies [m]: more than
    # separation.vertical_clearance_m, so that its teammates fly under it.
    doubt_layer_m: Annotated[float, Range(ge=0.0, le=50.0)] = 3.0
    # How fast it goes to that layer and back [m/s] (the height setpoint is ramped, not stepped).
    layer_rate_m_s: Positive = 1.0


@dataclass(frozen=True)
class ControllerSettings:
    mpc: MpcSettings = field(default_factory=MpcSettings)
    # Offset-free tracking: estimate and cancel a constant acceleration
    # disturbance (wind, model mismatch) per polar channel.
    disturbance_observer: DisturbanceObserverSettings = field(default_factory=DisturbanceObserverSettings)
    # The formation law: "slots" (settles in a time that does not grow with N) or "ring"
    # (the paper's eq. (20), generalized: consensus with the two neighbours).
    formation_law: Literal["slots", "ring"] = "slots"
    formation_gain: NonNeg = 0.5  # gamma of the generalized eq. (20) (the ring law), 1/s
    slots: SlotSettings = field(default_factory=SlotSettings)
    separation: SeparationSettings = field(default_factory=SeparationSettings)
    # Below this radius the polar angle is too ill-conditioned to control;
    # the controller then steers radially out to the circle instead.
    min_radius_m: Positive = 0.1
    # Invert the FL over the control period the setpoint is held for
    # (sampled-data map) instead of instantaneously; see feedback_lin.
    sampled_fl: bool = True
    # Teammate angles are extrapolated with their shared rate by at most this long.
    max_extrapolation_s: NonNeg = 1.0
    # The trajectory interface's reference and its offset estimate.
    trajectory: TrajectorySettings = field(default_factory=TrajectorySettings)
    # When this vehicle's horizontal estimate is in doubt (GPS glitch, estimator reset), and what it does then.
    estimate: EstimateSettings = field(default_factory=EstimateSettings)


@dataclass(frozen=True)
class TeammateReport:
    """A teammate's last shared state (what travels on the team bus)."""

    sysid: int
    angle_rad: float
    rate_rad_s: float
    radius_m: float
    stamp_s: float  # on the same clock as the controller's ``now_s``
    # Unheard for longer than the team's stale time (its daemon stopped: its vehicle holds where
    # it was): out of the formation, but kept as a fixed obstacle by the separation cells.
    lost: bool = False
    # Flies the circle with the team (spaced around by the formation law).  One that does not
    # (taking off, flown by its pilot, returning, landing) is only an obstacle: the cells keep
    # clear of it where it is and where it is going, without counting on it to give way.
    in_formation: bool = True
    radial_speed_m_s: float = 0.0  # about the target, relative to its motion
    up_m: float | None = None  # height above the teammate's own local origin; None: not known (in every layer)
    climb_m_s: float = 0.0  # up
    # Its horizontal estimate is in doubt (its estimator reported trouble, or its position jumped):
    # it may be separation.doubt_margin_m from where it says; its height still holds.
    in_doubt: bool = False
    # In this vehicle's height layer: kept clear of by the cells (the control loop's choice).  False
    # only for one in the formation that flies above or below it (in doubt): only spaced around.
    obstacle: bool = True


