"""In-process closed loop: N controllers against N emulated plants.

Each controller sees only what it would see in flight: its own vehicle's
state and the angle/rate/radius its teammates last *shared*, optionally
``team.share_delay_s`` old (extrapolated by the controller exactly as the
daemon does).  The information flow is therefore that of the networked
system; only the transport is missing.

Per control step ``k`` (t = k*dt):

1. every vehicle measures its state and shares its polar state;
2. every vehicle's control loop (``companion.control_loop.ControlLoop``, the
   daemon's: the control tick on the vehicle clock, the setpoint stream at
   ``vehicle.setpoint_rate_hz`` and its guards) computes a setpoint from its
   own state and the shares it can see (those at least ``share_delay_s`` old);
3. every plant advances, sampled at each send, with what its loop sent held.

The scenario's ``plant`` and ``interface`` choose what flies: the Qball model
(``sim_vehicle.dynamics.Plant``, true state measured) or the cascaded autopilot
(``sim_vehicle.cascaded.CascadedPlant``, its noisy estimate measured, its truth
recorded); position setpoints (the paper's FL path) or the trajectory interface,
whose reference the loop samples at every send, as the daemon's stream does.
What a trajectory controller shares is its estimate of where its vehicle is
(``ControlOutput.share``), as in the daemon.  The guards' counts
(``GUARD_EVENTS``) are reported with the controller's events.

A scripted live mission (``Scenario.mission_changes``, ``companion.lab.live``):
at the first control step at or after a change's ``at_s`` its vehicle (``via``)
proposes it (``companion.mission.propose``, as its daemon would on a ground
station's update) and flies it (``ControlLoop.fly_spec``); the mission then
reaches every teammate as the daemons' team bus carries it: shared at once and
re-broadcast every ``team.mission_share_s``, each teammate flying it from the
first share it hears.  A vehicle hears nothing on the bus (teammates' shares
nor missions) while its ``team_bus_rx`` is blacked out: its teammates age,
leave its formation after ``team.stale_after_s`` (kept as obstacles, as the
daemon's ``TeamTable`` does) and return with their next share; the loss,
latency and other faults are not simulated.  A moving target
(``Scenario.target_motion``): every 1/``rate_hz`` until ``stop_at_s`` each
vehicle that hears the bus gets the beacon's fix (``MissionTrack.on_fix``, in
the common frame, stamped with its time): position and velocity, and for
FOLLOW_TARGET the acceleration, exactly as its path has them.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from companion.config import CompanionConfig, TeamBusSettings, VehicleLinkSettings
from companion.control_loop import ControlLoop, Setpoint
from companion.lab import live
from companion.lab.live import Applied
from companion.lab.scenario import Scenario, propose_change
from companion.link.codec import LocalPosition
from companion.control.feedback_lin import accel_for_setpoint
from companion.control.controller import EncirclementController, TeammateReport
from companion.control.interfaces import make_controller
from companion.control.step import ControlOutput, Mpc
from companion.control.model import HorizontalState
from companion.control.mpc import MpcSettings
from companion.control.polar import SingularPolarState, to_polar
from companion.mission import Fix, MissionSpec, Now, Refused
from sim_vehicle.cascaded import CascadedPlant, HorizontalTarget
from sim_vehicle.dynamics import Disturbance, Plant

log = logging.getLogger(__name__)

# The control loop's guards, reported with the controller's events.
GUARD_EVENTS = ("setpoint_slew_limited", "setpoint_clipped", "setpoint_non_finite", "control_errors")


@dataclass
class SimResult:
    """Everything a run produced, on one time grid."""

    scenario: Scenario
    t_s: np.ndarray  # (T,)
    states: dict[int, np.ndarray]  # sysid -> (T, 4): north_m, east_m, vn_m_s, ve_m_s
    inputs: dict[int, np.ndarray]  # sysid -> (T-1, 2): u1 [m/s^2], u2 [rad/s^2] commanded at t_s[:-1]
    setpoints: dict[int, np.ndarray]  # sysid -> (T-1, 2): north_m, east_m sent at t_s[:-1]
    accel_cmd: dict[int, np.ndarray]  # sysid -> (T-1,): |Cartesian acceleration| the setpoint commanded
    modes: dict[int, dict[str, int]] = field(default_factory=dict)
    events: dict[int, dict[str, int]] = field(default_factory=dict)
    applied: tuple[Applied, ...] = ()  # the scripted mission changes, as applied
    last_fix_s: float | None = None  # a moving target's last fix
    taken: dict[int, tuple[tuple[int, float], ...]] = field(default_factory=dict)  # sysid -> (mission seq, when it flew it)


def run(
    scenario: Scenario,
    duration_s: float | None = None,
    disturbance: Disturbance | None = None,
    mpc_factory=None,
    controller_factory=None,
) -> SimResult:
    """Run ``scenario``; ``mpc_factory(MpcSettings) -> Mpc`` swaps the solver (default: FastMpc);
    ``controller_factory(sysid) -> controller`` the whole control core (``step(own, teammates, now_s)``
    returning a ``ControlOutput``, with ``events``: a law to compare with, ``benchmarks/forming_up.py``)."""
    duration = scenario.duration_s if duration_s is None else duration_s
    dt = scenario.control.mpc.dt_s
    n_steps = int(round(duration / dt))
    dist = scenario.disturbance if disturbance is None else disturbance
    mission = scenario.mission
    sysids = [v.sysid for v in scenario.vehicles]

    cascaded = scenario.plant == "cascaded"
    plants: dict[int, Plant | CascadedPlant] = {}
    controllers: dict = {}
    for idx, v in enumerate(scenario.vehicles):
        north, east = v.start.position(mission.target)
        start = HorizontalState(north, east, v.start.vn_m_s, v.start.ve_m_s)
        seed = scenario.seed * 1000 + idx
        plants[v.sysid] = CascadedPlant(scenario.cascaded, start, dist, seed=seed) if cascaded else Plant(scenario.plant_model, start, dist, seed=seed)
        mpc: Mpc | None = mpc_factory(scenario.control.mpc) if mpc_factory else None
        if controller_factory is not None:
            controllers[v.sysid] = controller_factory(v.sysid)
        elif scenario.interface == "position":
            controllers[v.sysid] = EncirclementController(v.sysid, mission, scenario.model, scenario.control, mpc)
        else:
            controllers[v.sysid] = make_controller(scenario.interface, v.sysid, mission, scenario.model, scenario.control)

    states = {s: np.empty((n_steps + 1, 4)) for s in sysids}
    inputs = {s: np.empty((n_steps, 2)) for s in sysids}
    setpoints = {s: np.empty((n_steps, 2)) for s in sysids}
    accel = {s: np.empty(n_steps) for s in sysids}
    modes: dict[int, dict[str, int]] = {s: {} for s in sysids}
    lag_steps = int(math.floor(scenario.team.share_delay_s / dt + 1e-9))
    # The last lag_steps + 1 rounds of shares; the oldest is what teammates see.
    shared_history: deque[dict[int, TeammateReport]] = deque(maxlen=lag_steps + 1)
    min_r = scenario.control.min_radius_m

    measured_shares = scenario.interface == "position"  # the trajectory interface shares its own estimate, after its step
    # The daemon's control loop, per vehicle: its control tick on the vehicle clock and its
    # setpoint stream with the guards (the hand-over's speed limit, the offset bound).  The plants
    # are sampled at every send; teammates are what ``visible`` holds, as simulate's bus.
    team = TeamBusSettings()
    views = {s: _TeamView(s, team.stale_after_s, team.lost_obstacle_s) for s in sysids}
    loops: dict[int, ControlLoop] = {}
    cfg = CompanionConfig(vehicle=VehicleLinkSettings(interface=scenario.interface), team=team, mission=mission,
                          model=scenario.model, control=scenario.control, status_interval_s=5.0, source=scenario.source)
    for s in sysids:
        loop = ControlLoop(s, cfg, views[s])  # type: ignore[arg-type]  # _TeamView: the TeamTable it reads
        loop.controller, loop.interface = controllers[s], scenario.interface
        loop.set_origin(scenario.to_local, scenario.to_geodetic)  # the common frame is every vehicle's
        loop.encircling = True
        loops[s] = loop
    rx = {v.sysid: live.team_bus_rx(scenario, v) for v in scenario.vehicles}
    script = _Script(scenario, loops, views, rx, team.mission_share_s, duration)
    dt_ms = int(round(dt * 1000))
    sample_ms = math.gcd(dt_ms, int(round(1000.0 / cfg.vehicle.setpoint_rate_hz)))
    h = sample_ms / 1000.0
    for k in range(n_steps):
        t = k * dt_ms / 1000.0  # exactly the loops' control tick (vehicle ms): one time for everything at this step
        script.step(t)
        now: dict[int, HorizontalState] = {}
        for s in sysids:
            st = plants[s].state  # the truth is recorded; a cascaded autopilot's controller reads its estimate
            now[s] = plants[s].estimate if cascaded else st
            states[s][k] = (st.north_m, st.east_m, st.vn_m_s, st.ve_m_s)
        if measured_shares:
            shared_history.append({s: TeammateReport(s, *sh, t) for s in sysids if (sh := _measured_share(now[s], loops[s].live.at(t), min_r))})
        visible = shared_history[0] if shared_history else {}
        after: dict[int, TeammateReport] = {}
        for s in sysids:
            if not live.blacked_out(rx[s], t):
                views[s].heard(r for o, r in visible.items() if o != s)
            for j in range(dt_ms // sample_ms):  # the vehicle's samples over this control period
                m = now[s] if j == 0 else (plants[s].estimate if cascaded else plants[s].state)
                t_ms = k * dt_ms + j * sample_ms
                shared, sp = loops[s].on_position(LocalPosition(s, t_ms, m.north_m, m.east_m, 0.0, m.vn_m_s, m.ve_m_s, 0.0), True)
                if j == 0:  # this period's control step
                    out = loops[s].last_output
                    assert out is not None  # the first tick steps the controller (encircling, the target placed, not stale yet)
                    inputs[s][k] = (out.u_radial_m_s2, out.u_angular_rad_s2)
                    setpoints[s][k] = (out.setpoint_north_m, out.setpoint_east_m)
                    accel[s][k] = _commanded_accel(scenario, now[s], out)
                    modes[s][out.mode] = modes[s].get(out.mode, 0) + 1
                    if not measured_shares and shared is not None:  # what the daemon would broadcast (none while it holds)
                        after[s] = TeammateReport(s, shared.angle_rad, shared.rate_rad_s, shared.radius_m, t)
                if sp is not None:
                    _fly(scenario, plants[s], sp, h)
        if not measured_shares:
            shared_history.append(after)  # seen by the next step: a control period old, as over the bus
    for s in sysids:
        st = plants[s].state
        states[s][n_steps] = (st.north_m, st.east_m, st.vn_m_s, st.ve_m_s)

    events = {s: dict(controllers[s].events) | {k: v for k, v in loops[s].stats.items() if k in GUARD_EVENTS} for s in sysids}
    return SimResult(scenario, np.arange(n_steps + 1) * dt, states, inputs, setpoints, accel, modes, events, tuple(script.applied),
                     script.last_fix_s, {s: tuple(v) for s, v in script.taken.items()})


def judge(res: SimResult, req=None):
    """(series, report, the mission at the end) of a run (``companion.lab.live.judge``), against the target's
    truth and the scenario's in-process requirements over the same share of the run (``req`` instead)."""
    sc = res.scenario
    lim = sc.control.mpc.limits
    req = sc.requirements.for_duration(float(res.t_s[-1]), sc.duration_s) if req is None else req
    truth = live.TargetTruth(sc, last_fix_s=res.last_fix_s) if sc.target_motion is not None else None
    return live.judge(sc, res.t_s, res.states, req, res.applied, res.inputs, res.accel_cmd,
                      (lim.u_radial_m_s2, lim.u_angular_rad_s2), truth)


class _TeamView:
    """What a ControlLoop reads of its team (``TeamTable.fresh``, ``lost``, ``size``, ``clear``): the shares
    simulate delivered, stamped when they were shared, fresh for ``stale_after_s`` and then kept as lost
    teammates for ``lost_obstacle_s`` more, as the daemon's table keeps them."""

    def __init__(self, sysid: int, stale_after_s: float, lost_obstacle_s: float) -> None:
        self.sysid = sysid
        self.stale_after_s, self.lost_obstacle_s = stale_after_s, lost_obstacle_s
        self.reports: dict[int, TeammateReport] = {}

    def heard(self, reports) -> None:
        for r in reports:
            self.reports[r.sysid] = r

    def fresh(self, now_s: float) -> list[TeammateReport]:
        return [r for r in self.reports.values() if now_s - r.stamp_s <= self.stale_after_s]

    def lost(self, now_s: float) -> list[TeammateReport]:
        return [dataclasses.replace(r, lost=True) for r in self.reports.values()
                if self.stale_after_s < now_s - r.stamp_s <= self.stale_after_s + self.lost_obstacle_s]

    def size(self, now_s: float) -> int:
        return 1 + len(self.fresh(now_s))

    def clear(self) -> None:
        self.reports = {}


class _Script:
    """The scenario's mission changes, applied on their vehicle and carried to the team as the bus carries them
    (module docstring)."""

    def __init__(self, sc: Scenario, loops: dict[int, ControlLoop], views: dict[int, _TeamView], rx, share_s: float,
                 duration_s: float) -> None:
        self.sc, self.loops, self.views, self.rx, self.share_s = sc, loops, views, rx, share_s
        self.todo = list(sc.mission_changes)
        self.fixes = deque(sc.target_motion.fix_times(duration_s)) if sc.target_motion is not None else deque()
        self.last_fix_s: float | None = None
        self.applied: list[Applied] = []
        self.pending: dict[int, list[tuple[float, MissionSpec]]] = {s: [] for s in loops}  # (next share it may hear, mission)
        self.taken: dict[int, list[tuple[int, float]]] = {s: [] for s in loops}

    def _fly(self, s: int, spec: MissionSpec, t: float) -> None:
        self.loops[s].fly_spec(spec, t)
        self.taken[s].append((spec.seq, t))

    def step(self, t: float) -> None:
        while self.fixes and self.fixes[0] <= t + 1e-9:
            self._fix(self.fixes.popleft())
        while self.todo and self.todo[0].at_s <= t + 1e-9:
            self._apply(self.todo.pop(0), t)
        for s, queue in self.pending.items():
            keep = []
            for t_share, spec in queue:
                if t_share > t + 1e-9:
                    keep.append((t_share, spec))
                elif live.blacked_out(self.rx[s], t):
                    keep.append((t_share + self.share_s, spec))  # missed: the next re-broadcast
                elif spec.newer_than(self.loops[s].live.spec):
                    self._fly(s, spec, t)
            queue[:] = keep

    def _fix(self, t: float) -> None:
        tm = self.sc.target_motion
        assert tm is not None  # fixes are scheduled for a moving target only
        f = tm.path.at(t)
        acc = (f.an_m_s2, f.ae_m_s2) if tm.message in ("follow", "both") else (None, None)  # GLOBAL_POSITION_INT has none
        fix = Fix(t, f.north_m, f.east_m, f.vn_m_s, f.ve_m_s, *acc)
        for s, loop in self.loops.items():
            if not live.blacked_out(self.rx[s], t):
                loop.live.on_fix(fix)
        self.last_fix_s = t

    def _apply(self, c, t: float) -> None:
        loop = self.loops[c.via]
        here = loop.mission.target  # where the vehicle circles now (follow 0 stays there)
        try:
            spec = propose_change(loop.live.spec, c, self.sc.mission, self.sc.control.separation, self.views[c.via].size(t),
                                  self.sc.to_local, (here.north_m, here.east_m))
        except Refused as exc:
            log.warning("%s refused: %s", c.describe(), exc)
            self.applied.append(Applied(c, t, None, str(exc)))
            return
        self._fly(c.via, spec, t)
        self.applied.append(Applied(c, t, spec))
        for s in self.loops:
            if s != c.via:
                self.pending[s].append((t, spec))


def _measured_share(st: HorizontalState, now: Now, min_r: float) -> tuple[float, float, float] | None:
    """What the daemon's control loop shares on the position interface: the polar state about the live target, relative to its motion."""
    tgt, mo = now.mission.target, now.motion
    try:
        p = to_polar(st.north_m, st.east_m, st.vn_m_s - mo.vn_m_s, st.ve_m_s - mo.ve_m_s, tgt.north_m, tgt.east_m, min_radius_m=min_r)
    except SingularPolarState:
        return None  # nothing meaningful to share this step
    return p.angle_rad, p.rate_rad_s, p.radius_m


def _fly(scenario: Scenario, plant, sp: Setpoint, h_s: float) -> None:
    """Advance one vehicle by ``h_s`` with the setpoint the control loop sent (held until the next)."""
    if isinstance(plant, CascadedPlant):
        plant.step(HorizontalTarget(sp.north_m, sp.east_m, sp.vn_m_s, sp.ve_m_s, sp.an_m_s2, sp.ae_m_s2), h_s)
    else:  # the Qball takes position, and velocity as damping (sim_vehicle.dynamics.EmulatedVehicle)
        m = scenario.plant_model
        plant.step(sp.north_m + m.north.a1_per_s * sp.vn_m_s / m.north.b_per_s2,
                   sp.east_m + m.east.a1_per_s * sp.ve_m_s / m.east.b_per_s2, h_s)


def _commanded_accel(scenario: Scenario, st: HorizontalState, out: ControlOutput) -> float:
    """|Cartesian acceleration| commanded: the trajectory's, or what the controller's model predicts for this setpoint."""
    if out.trajectory is not None:
        r = out.trajectory.at(out.trajectory.t0_s)
        return math.hypot(r.an_m_s2, r.ae_m_s2)
    return math.hypot(*accel_for_setpoint(
        scenario.model, st.north_m, st.east_m, st.vn_m_s, st.ve_m_s, out.setpoint_north_m, out.setpoint_east_m,
    ))
