"""The daemon's reports, read from its parts (no I/O, nothing owned): the status line, logged every
``status_interval_s``, and the final stats, printed as ``companion stats {json}`` on exit (the
integration tests and benchmarks read their keys)."""

from __future__ import annotations

from collections import Counter
from typing import Protocol

from companion.config import CompanionConfig
from companion.control_loop import ControlLoop
from companion.engagement import Phase
from companion.gcs import GroundStationLink
from companion.link.codec import Codec
from companion.link.transport import Link, TeamBus, UdpLink
from companion.operator import MissionDesk
from companion.team import TeamTable
from companion.vehicle import VEHICLE_DROPS, VehicleSession

LINK_DELAY_STALE_S = 5.0  # the link delay shown with its age when no TIMESYNC reply came for this long


class Daemon(Protocol):
    """What the reports read of ``companion.daemon.Daemon``."""

    sysid: int
    cfg: CompanionConfig
    stats: Counter[str]
    session: VehicleSession
    loop: ControlLoop
    team: TeamTable
    desk: MissionDesk
    codec: Codec
    bus_codec: Codec
    gcs: GroundStationLink
    link: Link | None
    bus: TeamBus | None
    tick_cpu_us_max: float
    first_setpoint_wall_s: float | None

    @property
    def phase(self) -> Phase: ...

    @property
    def vehicle_time_s(self) -> float | None: ...


def status_line(d: Daemon) -> str:
    out, t = d.loop.last_output, d.vehicle_time_s
    n = d.team.size(t) if t is not None else 1
    parts = [f"phase {d.phase.value}", f"team {n}"]
    now = d.loop.now
    if now is not None and now.spec.seq > 0:
        m = now.mission
        follow = f" following {now.spec.follow_sysid}" if now.spec.follow_sysid else ""
        parts.append(f"mission {now.spec.seq} (from {now.spec.origin_sysid}): r {m.radius_m:.2f} m rate {m.rate_rad_s:+.3f} rad/s"
                     f"{follow}{' (target stale)' if now.stale else ''}{' (moving to it)' if now.transition else ''}")
    if out is not None and out.polar is not None:
        p, nb = out.polar, out.neighbours
        parts.append(f"r {p.radius_m:.3f} m rate {p.rate_rad_s:.4f} rad/s")
        if nb is not None and nb.n_vehicles > 1:
            parts.append(f"gaps ahead {nb.gap_ahead_rad:.3f} behind {nb.gap_behind_rad:.3f} rad")
        if out.trajectory is not None:
            parts.append(f"tracking offset radial {out.offset_radial_m:+.3f} along {out.offset_along_m:+.3f} "
                         f"north {out.offset_north_m:+.3f} east {out.offset_east_m:+.3f} m")
        elif d.cfg.control.disturbance_observer.enabled:
            parts.append(f"disturbance radial {out.disturbance_radial_m_s2:+.3f} tangential {out.disturbance_tangential_m_s2:+.3f} m/s^2")
    drops = dict(d.team.dropped)
    drops |= {f"vehicle_{k}": v for k, v in d.codec.rx_errors.items()}
    drops |= {f"vehicle_{k}": d.stats[k] for k in VEHICLE_DROPS if d.stats[k]}
    drops |= {f"vehicle_{k}": v for k, v in d.session.link_delay.dropped.items()}
    drops |= {f"bus_{k}": v for k, v in d.bus_codec.rx_errors.items()}
    drops |= {f"gcs_{k}": v for k, v in d.gcs.codec.rx_errors.items()}
    if isinstance(d.link, UdpLink) and d.link.rx_other_peer:
        drops["vehicle_other_sender"] = d.link.rx_other_peer
    if drops:
        parts.append("dropped " + ",".join(f"{k}={v}" for k, v in sorted(drops.items())))
    if d.stats["missed_deadlines"]:
        parts.append(f"missed deadlines {d.stats['missed_deadlines']}")
    ld = d.session.link_delay
    if ld.delay_s is not None:
        age_s = None if ld.last_reply_sample_ms is None or d.session.vehicle_time_ms is None else \
            (d.session.vehicle_time_ms - ld.last_reply_sample_ms) / 1000.0
        stale = f" (no reply for {age_s:.0f} s)" if age_s is not None and age_s > LINK_DELAY_STALE_S else ""
        parts.append(f"link delay {ld.delay_s * 1000:.0f} ms{stale}")
    ctrl = d.loop.controller
    ev = dict(ctrl.events) if ctrl is not None else {}
    if ev:
        parts.append("events " + ",".join(f"{k}={v}" for k, v in sorted(ev.items())))
    return "status: " + "; ".join(parts)


def final_stats(d: Daemon) -> dict:
    ctrl = d.loop.controller
    return {
        "sysid": d.sysid,
        "phase": d.phase.value,
        "stats": dict(d.stats),
        "team_dropped": dict(d.team.dropped),
        "team_accepted": d.team.accepted,
        "vehicle_rx_errors": dict(d.codec.rx_errors),
        "vehicle_other_sender": d.link.rx_other_peer if isinstance(d.link, UdpLink) else 0,
        "bus_rx_errors": dict(d.bus_codec.rx_errors),
        "gcs_rx_errors": dict(d.gcs.codec.rx_errors),
        "mission": dict(d.desk.counts, seq=d.desk.spec.seq, origin=d.desk.spec.origin_sysid),
        "gcs_notices_withheld": dict(d.gcs.notices.withheld),
        "bus_faults": d.bus.fault_counts() if d.bus is not None else {},
        "controller_events": dict(ctrl.events) if ctrl is not None else {},
        "tick_cpu_us_max": round(d.tick_cpu_us_max, 1),
        "max_setpoint_step_m": round(d.loop.guard.max_step_m, 3),
        "first_setpoint_s": None if d.first_setpoint_wall_s is None else round(d.first_setpoint_wall_s, 3),
        "link_delay_ms": None if (ld := d.session.link_delay.delay_s) is None else round(ld * 1000.0, 1),
        "link_delay_replies": d.session.link_delay.replies,
        "link_delay_dropped": dict(d.session.link_delay.dropped),
    }
