"""A scenario's live mission as a run flies it: the scripted changes, and what the team is asked for at each instant.

Shared by ``companion simulate`` and ``companion swarm`` so that both judge a run the same way:

* ``Applied``: one scripted change (``Scenario.mission_changes``) as the run applied it: the run
  time its vehicle (``via``) was given it, the mission it made, and the answer (in process the
  outcome of ``companion.mission.propose``; over MAVLink the ground station's COMMAND_ACK or
  PARAM_VALUE).
* ``reference``: the ``companion.lab.report.Reference`` of a run: at each sample the target's true
  position and velocity and the radius and rate of the mission in force (the last change applied
  at or before that sample).  A followed target (``target_motion``) is where its path puts it
  (``TargetTruth``), until the beacon goes silent: once it is stale (``mission.follow.timeout_s``
  after its last fix) the team is asked to circle where the stale policy (``hold_circle``) stops
  it, as ``companion.mission.MissionTrack`` does: its last fix extrapolated over the timeout, then
  brought to rest at a constant deceleration (``transition.target_accel_m_s2``, over at least a
  second).  That moment counts as a change (the team re-forms about the point it is told to hold).
* ``judge``: the series, the report (with the time to re-form after each change) and the mission
  at the end of the run, for the table's header.

A vehicle's team-bus receive side (``team_bus_rx``) is the scenario's ``faults.team_bus`` unless
the vehicle names its own; ``blacked_out`` says whether it hears nothing at a given time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from companion.control.settings import Mission
from companion.lab import report
from companion.lab.scenario import MissionChangeSpec, Requirements, Scenario, VehicleSpec
from companion.link.impair import LinkFaults
from companion.mission import MissionSpec, from_config, local_of


@dataclass(frozen=True)
class Applied:
    """One scripted change as the run applied it."""

    change: MissionChangeSpec
    t_s: float  # run time its vehicle was given it
    spec: MissionSpec | None  # the mission it made (target in the common frame); None: refused
    result: str = "accepted"  # accepted, or why not (in process); the ACK's result over MAVLink

    @property
    def accepted(self) -> bool:
        return self.spec is not None

    def describe(self) -> str:
        return self.change.describe() + ("" if self.accepted else f" ({self.result})")


def team_bus_rx(sc: Scenario, v: VehicleSpec) -> LinkFaults:
    """What the vehicle's team-bus receive side suffers: its own ``team_bus_rx``, else the scenario's."""
    return v.team_bus_rx if v.team_bus_rx is not None else sc.faults.team_bus


def blacked_out(faults: LinkFaults, t_s: float) -> bool:
    return any(b.start_s <= t_s < b.end_s for b in faults.blackouts)


class TargetTruth:
    """Where the followed target truly is at a run time (its path at ``t + path_offset_s``, the beacon's
    clock), and once it is stale the point the team is told to circle (module docstring).

    ``last_fix_s``: the beacon's last fix (its clock) before ``stop_at_s``; default its schedule's."""

    def __init__(self, sc: Scenario, path_offset_s: float = 0.0, last_fix_s: float | None = None) -> None:
        tm = sc.target_motion
        assert tm is not None
        self.sysid, self.path, self.offset = tm.sysid, tm.path, path_offset_s
        self.stale_s: float | None = None  # run time it goes stale
        self.hold = (0.0, 0.0)
        if tm.stop_at_s is not None:
            last = last_fix_s if last_fix_s is not None else tm.fix_times(tm.stop_at_s)[-1]
            tau = sc.mission.follow.timeout_s
            f = self.path.at(last)  # extrapolated with its velocity and acceleration (given, or estimated: a line's is 0)
            n, e = f.north_m + f.vn_m_s * tau + 0.5 * f.an_m_s2 * tau * tau, f.east_m + f.ve_m_s * tau + 0.5 * f.ae_m_s2 * tau * tau
            vn, ve = f.vn_m_s + f.an_m_s2 * tau, f.ve_m_s + f.ae_m_s2 * tau
            stop_s = max(math.hypot(vn, ve) / sc.mission.transition.target_accel_m_s2, 1.0)  # then to rest
            self.hold = (n + 0.5 * vn * stop_s, e + 0.5 * ve * stop_s)
            self.stale_s = last + tau - path_offset_s
            self.timeout_s = tau

    def at(self, t_s: float) -> tuple[float, float, float, float]:
        """(north_m, east_m, vn_m_s, ve_m_s) at run time ``t_s``."""
        if self.stale_s is not None and t_s > self.stale_s:
            return (*self.hold, 0.0, 0.0)
        f = self.path.at(t_s + self.offset)
        return f.north_m, f.east_m, f.vn_m_s, f.ve_m_s


def reference(sc: Scenario, t_s: np.ndarray, applied: Sequence[Applied] = (), truth: TargetTruth | None = None) -> report.Reference:
    """What the team was asked for at each of ``t_s`` (run time); ``truth``: the followed target's (default:
    the scenario's beacon on the run's clock)."""
    if truth is None and sc.target_motion is not None:
        truth = TargetTruth(sc)
    n = len(t_s)
    north, east, vn, ve, radius, rate = (np.empty(n) for _ in range(6))
    specs = [(0.0, from_config(sc.mission))] + [(a.t_s, a.spec) for a in applied if a.spec is not None]
    starts = np.array([t for t, _ in specs])
    which = np.maximum(np.searchsorted(starts, t_s, side="right") - 1, 0)
    for i, (_, spec) in enumerate(specs):
        at = which == i
        if spec.follow_sysid is not None and truth is not None:
            north[at], east[at], vn[at], ve[at] = np.array([truth.at(t) for t in t_s[at]]).reshape(-1, 4).T
        else:
            tn, te = local_of(spec.target, sc.to_local)
            north[at], east[at], vn[at], ve[at] = tn, te, 0.0, 0.0
        radius[at], rate[at] = spec.radius_m, spec.rate_rad_s
    changes = [(a.t_s, a.describe()) for a in applied]
    if truth is not None and truth.stale_s is not None:
        in_force = specs[int(np.searchsorted(starts, truth.stale_s, side="right")) - 1][1]
        if in_force.follow_sysid is not None and truth.stale_s < t_s[-1]:
            changes.append((truth.stale_s, f"t {truth.stale_s:.1f} s: target {truth.sysid} stale (unheard for {truth.timeout_s:g} s): "
                                           f"circling where it was extrapolated to, N {truth.hold[0]:.2f} E {truth.hold[1]:.2f} m"))
            changes.sort()
    return report.Reference(north, east, vn, ve, radius, rate, tuple(changes))


def mission_at_end(sc: Scenario, ref: report.Reference) -> Mission:
    """The scenario's mission with the target, radius and rate the reference ends with (the table's header)."""
    target = dataclasses.replace(sc.mission.target, north_m=float(ref.north_m[-1]), east_m=float(ref.east_m[-1]), lat_deg=None, lon_deg=None)
    return dataclasses.replace(sc.mission, target=target, radius_m=float(ref.radius_m[-1]), rate_rad_s=float(ref.rate_rad_s[-1]))


def judge(sc: Scenario, t_s: np.ndarray, states: Mapping[int, np.ndarray], req: Requirements, applied: Sequence[Applied] = (),
          inputs=None, accel_cmd=None, u_limits=None, truth: TargetTruth | None = None) -> tuple[report.TeamSeries, report.RunReport, Mission]:
    """The run judged against its reference: (series, report, the mission at the end)."""
    ref = reference(sc, t_s, applied, truth)
    series = report.team_series(t_s, states, sc.mission, ref)
    end = mission_at_end(sc, ref)
    return series, report.evaluate(series, end, req, inputs, accel_cmd, u_limits), end
