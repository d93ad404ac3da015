"""In-process closed loop: N controllers against N emulated plants.

Each controller sees only what it would see in flight: its own vehicle's
state and the angle/rate/radius its teammates last *shared*, optionally
``team.share_delay_s`` old (extrapolated by the controller exactly as the
daemon does).  The information flow is therefore that of the networked
system; only the transport is missing.

Per control step ``k`` (t = k*dt):

1. every vehicle measures its state and shares its polar state;
2. every controller computes a setpoint from its own state and the shares
   it can see (those at least ``share_delay_s`` old);
3. every plant advances by dt with its setpoint held.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from companion.scenario import Scenario
from companion.control.feedback_lin import accel_for_setpoint
from companion.control.controller import ControlOutput, EncirclementController, Mpc, TeammateReport
from companion.control.model import HorizontalState
from companion.control.mpc import MpcSettings
from companion.control.polar import SingularPolarState, to_polar
from sim_vehicle.dynamics import Disturbance, Plant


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


def run(
    scenario: Scenario,
    duration_s: float | None = None,
    disturbance: Disturbance | None = None,
    mpc_factory=None,
) -> SimResult:
    """Run ``scenario``; ``mpc_factory(MpcSettings) -> Mpc`` swaps the solver (default: FastMpc)."""
    duration = scenario.duration_s if duration_s is None else duration_s
    dt = scenario.control.mpc.dt_s
    n_steps = int(round(duration / dt))
    dist = scenario.disturbance if disturbance is None else disturbance
    mission = scenario.mission
    sysids = [v.sysid for v in scenario.vehicles]

    plants: dict[int, Plant] = {}
    controllers: dict[int, EncirclementController] = {}
    for idx, v in enumerate(scenario.vehicles):
        north, east = v.start.position(mission.target)
        plants[v.sysid] = Plant(
            scenario.plant_model,
            HorizontalState(north, east, v.start.vn_m_s, v.start.ve_m_s),
            dist,
            seed=scenario.seed * 1000 + idx,
        )
        mpc: Mpc | None = mpc_factory(scenario.control.mpc) if mpc_factory else None
        controllers[v.sysid] = EncirclementController(v.sysid, mission, scenario.model, scenario.control, mpc)

    states = {s: np.empty((n_steps + 1, 4)) for s in sysids}
    inputs = {s: np.empty((n_steps, 2)) for s in sysids}
    setpoints = {s: np.empty((n_steps, 2)) for s in sysids}
    accel = {s: np.empty(n_steps) for s in sysids}
    modes: dict[int, dict[str, int]] = {s: {} for s in sysids}
    lag_steps = int(math.floor(scenario.team.share_delay_s / dt + 1e-9))
    # The last lag_steps + 1 rounds of shares; the oldest is what teammates see.
    shared_history: deque[dict[int, TeammateReport]] = deque(maxlen=lag_steps + 1)
    min_r = scenario.control.min_radius_m

    for k in range(n_steps):
        t = k * dt
        now: dict[int, HorizontalState] = {}
        shares: dict[int, TeammateReport] = {}
        for s in sysids:
            st = plants[s].state
            now[s] = st
            states[s][k] = (st.north_m, st.east_m, st.vn_m_s, st.ve_m_s)
            try:
                p = to_polar(st.north_m, st.east_m, st.vn_m_s, st.ve_m_s,
                             mission.target.north_m, mission.target.east_m, min_radius_m=min_r)
            except SingularPolarState:
                continue  # nothing meaningful to share this step
            shares[s] = TeammateReport(s, p.angle_rad, p.rate_rad_s, p.radius_m, t)
        shared_history.append(shares)
        visible = shared_history[0]
        for s in sysids:
            out: ControlOutput = controllers[s].step(now[s], [r for o, r in visible.items() if o != s], t)
            inputs[s][k] = (out.u_radial_m_s2, out.u_angular_rad_s2)
            setpoints[s][k] = (out.setpoint_north_m, out.setpoint_east_m)
            accel[s][k] = _commanded_accel(scenario, now[s], out)
            modes[s][out.mode] = modes[s].get(out.mode, 0) + 1
            plants[s].step(out.setpoint_north_m, out.setpoint_east_m, dt)
    for s in sysids:
        st = plants[s].state
        states[s][n_steps] = (st.north_m, st.east_m, st.vn_m_s, st.ve_m_s)

    events = {s: dict(controllers[s].events) for s in sysids}
    return SimResult(scenario, np.arange(n_steps + 1) * dt, states, inputs, setpoints, accel, modes, events)


def _commanded_accel(scenario: Scenario, st: HorizontalState, out: ControlOutput) -> float:
    """|Cartesian acceleration| the controller's model predicts for this setpoint, now."""
    return math.hypot(*accel_for_setpoint(
        scenario.model, st.north_m, st.east_m, st.vn_m_s, st.ve_m_s, out.setpoint_north_m, out.setpoint_east_m,
    ))
