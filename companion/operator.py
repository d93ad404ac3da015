"""What an operator can ask of the companion in flight, and the team's agreement on it.  No I/O.

A ground station (QGroundControl's parameter editor, ``companion mission``, a script) talks to
this companion's component (its vehicle's sysid, component 191) over the GCS link
(``gcs.url``) or through the vehicle link, when the autopilot routes its ground station's
messages to it.  The messages (their fields: ``companion.link.codec``):

* PARAM_REQUEST_LIST / PARAM_REQUEST_READ -> PARAM_VALUE: ``ENC_RADIUS`` [m], ``ENC_RATE``
  [rad/s, signed: positive clockwise seen from above], ``ENC_FOLLOW`` [sysid, 0: none],
  ``ENC_MIS_SEQ`` (read-only: the mission's sequence number);
* PARAM_SET of one of them -> PARAM_VALUE with the new value, or PARAM_ERROR
  (VALUE_OUT_OF_RANGE, READ_ONLY, DOES_NOT_EXIST) and PARAM_VALUE with the value kept, and a
  STATUSTEXT that says why;
* COMMAND_INT MAV_CMD_DO_ORBIT: a new centre (lat/lon in a global frame, north/east in
  MAV_FRAME_LOCAL_NED), radius (its sign the direction) and speed along the circle, NaN /
  INT32_MAX keeping the current one; all of it or nothing;
* COMMAND_LONG / COMMAND_INT MAV_CMD_DO_FOLLOW: follow system param1 (0: stop, circling
  where the target is now).
  Both answered with COMMAND_ACK (ACCEPTED, DENIED with a STATUSTEXT saying why, UNSUPPORTED).
* FILE_TRANSFER_PROTOCOL (MAVLink FTP), any request -> its NAK, error UnknownCommand: this
  component has no files, so a ground station that asks for the parameter file first (MAVProxy)
  asks by PARAM_REQUEST_LIST at once instead of after its FTP timeout (``FTP_ANSWER``).

Signing: each link's codec accepts only frames signed with its key when it has one, so an
unsigned or wrongly signed update never reaches this module (the codec counts it).

Unasked, the GCS link's ground station is told (``Notices``, STATUSTEXT) each phase change and
each refusal of a mission update that came another way (through the vehicle link, or a
teammate's mission this vehicle may not fly); a refusal of one from the GCS link is said to
its sender already.

An accepted update is the next mission (``companion.mission.propose``): this vehicle flies it
and shares it on the team bus (``MissionDesk.share_due``), where every teammate flies the
newest it hears (``on_team_mission``).  The desk also takes the followed system's positions
(GLOBAL_POSITION_INT, FOLLOW_TARGET) from whichever link brings them.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import Callable

from companion.control.settings import Target
from companion.control_loop import ControlLoop
from companion.engagement import Phase
from companion.link import codec
from companion.link.codec import (
    M, Codec, Command, FollowTarget, FtpMessage, GlobalPosition, LatLon, NorthEast, ParamRequestList, ParamRequestRead, ParamSet,
    TeamMission,
)
from companion.mission import Change, Fix, MissionSpec, Refused, check, propose
from companion.team import TeamTable

log = logging.getLogger(__name__)

Send = Callable[[bytes], None]
OUR_COMPONENT = codec.MAV_COMP_ID_ONBOARD_COMPUTER
# The NAK to every MAVLink FTP request: UnknownCommand, the MAVLink FTP service's error for an opcode a
# server does not implement (this one implements none).  MAVProxy ends a download on any NAK but
# NoSessionsAvailable (it waits and retries) and then asks by PARAM_REQUEST_LIST; QGroundControl's
# FTPManager ends one on any NAK; MAVSDK reports this error as "unsupported".  Not Fail: MAVProxy takes
# Fail to an OpenFileRO it sent again as "the file is open already" and reads on.
FTP_ANSWER = codec.FTP_ERR_UNKNOWN_COMMAND


class MissionDesk:
    def __init__(self, sysid: int, loop: ControlLoop, team: TeamTable, vehicle_time_s: Callable[[], float | None],
                 rebroadcast_s: float = 1.0) -> None:
        self.sysid = sysid
        self.loop = loop
        self.team = team
        self.config = loop.cfg.mission
        self.separation = loop.cfg.control.separation
        self.vehicle_time_s = vehicle_time_s
        self.rebroadcast_s = rebroadcast_s
        self.counts: Counter[str] = Counter()
        self._next_share_s: float | None = None
        self._refused_from: dict[tuple[int, int, int], str] = {}  # a teammate's mission refused once: said once
        self._wire = Codec(sysid, OUR_COMPONENT)  # the team bus's format, unsigned: to fly what teammates read
        # A refusal the GCS link's ground station did not ask for (the daemon: a STATUSTEXT there, rate-limited).
        self.announce: Callable[[str], None] | None = None
        # Each mission this vehicle starts to fly, with the team size (the daemon saves it: companion.mission_store).
        self.on_flown: Callable[[MissionSpec, int], object] | None = None

    @property
    def spec(self) -> MissionSpec:
        return self.loop.live.spec

    # -- the parameters -----------------------------------------------------------

    def _param_values(self) -> dict[str, float]:
        s = self.spec
        return {codec.PARAM_ENC_RADIUS: s.radius_m, codec.PARAM_ENC_RATE: s.rate_rad_s,
                codec.PARAM_ENC_FOLLOW: float(s.follow_sysid or 0), codec.PARAM_ENC_MIS_SEQ: float(s.seq)}

    def _param_value(self, cd: Codec, index: int) -> bytes:
        p = codec.MISSION_PARAMS[index]
        return cd.param_value(p.name, self._param_values()[p.name], p.param_type, len(codec.MISSION_PARAMS), index)

    @staticmethod
    def _param_index(name: str) -> int | None:
        return next((i for i, p in enumerate(codec.MISSION_PARAMS) if p.name == name), None)

    # -- intake -----------------------------------------------------------------------

    def _for_us(self, target_system: int, target_component: int, broadcast_ok: bool = False) -> bool:
        if broadcast_ok:
            return target_system in (0, self.sysid) and target_component in (0, OUR_COMPONENT)
        return target_system == self.sysid and target_component == OUR_COMPONENT

    def on_message(self, msg: object, cd: Codec, send: Send, *, gcs_link: bool = False) -> bool:
        """A message from a ground station link (or routed by the autopilot); True if it was ours to handle.
        ``gcs_link``: it came on the GCS link (its refusal is not announced there again)."""
        if isinstance(msg, ParamRequestList):
            if not self._for_us(msg.target_system, msg.target_component, broadcast_ok=True):
                return False
            for i in range(len(codec.MISSION_PARAMS)):
                send(self._param_value(cd, i))
            self.counts["param_lists"] += 1
            return True
        if isinstance(msg, ParamRequestRead):
            if not self._for_us(msg.target_system, msg.target_component):
                return False
            index = msg.param_index if msg.param_index >= 0 else self._param_index(msg.param_id)
            if index is None or not 0 <= index < len(codec.MISSION_PARAMS):
                send(cd.param_error(msg.sysid, msg.compid, msg.param_id, msg.param_index, M.MAV_PARAM_ERROR_DOES_NOT_EXIST))
            else:
                send(self._param_value(cd, index))
            return True
        if isinstance(msg, ParamSet):
            if not self._for_us(msg.target_system, msg.target_component):
                return False
            self._param_set(msg, cd, send, gcs_link)
            return True
        if isinstance(msg, Command):
            if not self._for_us(msg.target_system, msg.target_component):
                return False
            self._command(msg, cd, send, gcs_link)
            return True
        if isinstance(msg, FtpMessage):
            # only a request to this component: a reply is no one's to answer, and a NAK to a broadcast could
            # beat the autopilot's own answer to a ground station's transfer from it
            if not (msg.is_request and self._for_us(msg.target_system, msg.target_component)):
                return False
            if not self.counts["ftp_nak"]:
                log.info("MAVLink FTP request (opcode %d) from %d/%d: answered NAK (no files here; the parameters are "
                         "PARAM_REQUEST_LIST's)", msg.opcode, msg.sysid, msg.compid)
            self.counts["ftp_nak"] += 1
            send(cd.ftp_nak(msg, FTP_ANSWER))
            return True
        if isinstance(msg, (GlobalPosition, FollowTarget)):
            return self.on_target_fix(msg)
        return False

    def _param_set(self, msg: ParamSet, cd: Codec, send: Send, gcs_link: bool) -> None:
        i = self._param_index(msg.param_id)
        if i is None:
            self._refused(cd, send, gcs_link, f"no parameter {msg.param_id}")
            send(cd.param_error(msg.sysid, msg.compid, msg.param_id, -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST))
            return
        name = codec.MISSION_PARAMS[i].name
        if codec.MISSION_PARAMS[i].read_only:
            self._refuse_param(cd, send, gcs_link, msg, i, M.MAV_PARAM_ERROR_READ_ONLY, f"{name} is read-only")
            return
        v = msg.value
        if name == codec.PARAM_ENC_RADIUS:
            change = Change(radius_m=v)
        elif name == codec.PARAM_ENC_RATE:
            change = Change(rate_rad_s=v)
        else:
            if not (math.isfinite(v) and v == int(v) and 0 <= v <= 255):
                self._refuse_param(cd, send, gcs_link, msg, i, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                                   f"{name}: expected a system id 0-255, got {v:g}")
                return
            change = self._follow_change(int(v))
        why = self._update(change, f"{name} = {v:g} from {msg.sysid}/{msg.compid}")
        if why is not None:
            self._refuse_param(cd, send, gcs_link, msg, i, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, why)
            return
        send(self._param_value(cd, i))

    def _refuse_param(self, cd: Codec, send: Send, gcs_link: bool, msg: ParamSet, index: int, error: int, why: str) -> None:
        self._refused(cd, send, gcs_link, f"refused: {why}")  # before the answer: a ground station has the reason when it comes
        send(cd.param_error(msg.sysid, msg.compid, msg.param_id, index, error))
        send(self._param_value(cd, index))  # the value kept (what a GCS without PARAM_ERROR reads as a refusal)

    def _command(self, msg: Command, cd: Codec, send: Send, gcs_link: bool) -> None:
        why: str | None  # None: accepted
        if msg.command == M.MAV_CMD_DO_ORBIT:
            try:
                change = self._orbit_change(msg)
            except ValueError as exc:
                why = str(exc)
            else:
                why = self._update(change, f"DO_ORBIT from {msg.sysid}/{msg.compid}")
        elif msg.command == M.MAV_CMD_DO_FOLLOW:
            p = msg.params[0]
            if not (math.isfinite(p) and p == int(p) and 0 <= p <= 255):
                why = f"DO_FOLLOW param1: expected a system id 0-255, got {p:g}"
            else:
                why = self._update(self._follow_change(int(p)), f"DO_FOLLOW {int(p)} from {msg.sysid}/{msg.compid}")
        else:
            self.counts["command_unsupported"] += 1
            send(cd.command_ack(msg.command, M.MAV_RESULT_UNSUPPORTED, msg.sysid, msg.compid))
            return
        if why is None:  # result_param2: the mission's sequence number now
            send(cd.command_ack(msg.command, M.MAV_RESULT_ACCEPTED, msg.sysid, msg.compid, result_param2=self.spec.seq))
            return
        self._refused(cd, send, gcs_link, f"refused: {why}")
        send(cd.command_ack(msg.command, M.MAV_RESULT_DENIED, msg.sysid, msg.compid))

    def _refused(self, cd: Codec, send: Send, gcs_link: bool, text: str) -> None:
        """A refused update: why, to its sender, and to the GCS link's ground station when it came another way."""
        self.counts["update_refused"] += 1
        _say(cd, send, text)
        if not gcs_link and self.announce is not None:
            self.announce(text)

    def _orbit_change(self, msg: Command) -> Change:
        """DO_ORBIT: param1 radius (sign: direction; NaN keep), param2 speed along the circle (NaN keep), x/y the centre."""
        radius_p, speed_p = msg.params[0], msg.params[1]
        where = msg.location()  # ValueError: why it cannot be read
        target = None if where is None else target_of(where)
        cur = self.spec
        radius = rate = None
        direction = math.copysign(1.0, cur.rate_rad_s) if cur.rate_rad_s != 0.0 else 1.0
        if not math.isnan(radius_p):
            if radius_p == 0.0 or not math.isfinite(radius_p):
                raise ValueError(f"DO_ORBIT radius: expected a non-zero radius (its sign the direction) or NaN, got {radius_p:g}")
            radius, direction = abs(radius_p), math.copysign(1.0, radius_p)
        r = radius if radius is not None else cur.radius_m
        if not math.isnan(speed_p):
            if not (math.isfinite(speed_p) and speed_p >= 0.0):
                raise ValueError(f"DO_ORBIT speed: expected a speed >= 0 m/s or NaN, got {speed_p:g}")
            rate = direction * speed_p / r
        elif radius is not None and direction * cur.rate_rad_s < 0.0:
            rate = -cur.rate_rad_s  # the radius's sign turned the direction, the speed about the target kept
        change = Change(radius_m=radius, rate_rad_s=rate, target=target)
        if change.empty:
            raise ValueError("DO_ORBIT asks for no change")
        return change

    def _follow_change(self, sysid: int) -> Change:
        if sysid == 0:  # stop following: circle where the target is now, as every teammate will
            if self.spec.follow_sysid is None:
                return Change(follow_sysid=0)
            tgt = self.loop.mission.target
            to_geo = self.loop.live.to_geodetic
            if to_geo is not None:
                lat, lon = to_geo(tgt.north_m, tgt.east_m)
                return Change(follow_sysid=0, target=Target(lat_deg=lat, lon_deg=lon))
            return Change(follow_sysid=0, target=Target(north_m=tgt.north_m, east_m=tgt.east_m))
        return Change(follow_sysid=sysid)

    def _update(self, change: Change, what: str) -> str | None:
        """Apply one operator update: None if flown, else why not (nothing applied)."""
        t = self.vehicle_time_s()
        if t is None:
            return "no vehicle clock yet (no position from the vehicle)"
        n, to_local = self.team.size(t), self.loop.live.to_local
        if change.follow_sysid == 0 and self.spec.follow_sysid is None and change.target is None:
            change = dataclasses.replace(change, follow_sysid=None)  # "stop following" when not following: no change
        if change.empty:
            return None  # nothing asked that is not flown already: accepted, no new mission
        try:
            spec = self._as_shared(propose(self.spec, change, self.sysid, self.config, self.separation, n, to_local))
            check(spec, self.config, self.separation, n, to_local, self.sysid)  # still within the bounds as the team reads it
        except Refused as exc:
            log.warning("refused %s: %s", what, exc)
            return str(exc)
        if spec.same_mission(self.spec):  # the same values again (a retry whose answer was lost): no new mission
            self.counts["update_unchanged"] += 1
            return None
        self._fly(spec, t, f"accepted {what}")
        self.counts["update_accepted"] += 1
        return None

    def _fly(self, spec: MissionSpec, t: float, why: str) -> None:  # every mission flown: accepted, or a teammate's
        self.loop.fly_spec(spec, t)
        self._next_share_s = t  # share it now
        log.info("%s: %s", why, spec.describe())
        if self.on_flown is not None:
            self.on_flown(spec, self.team.size(t))

    def restore(self, spec: MissionSpec, why: str) -> None:
        """Fly ``spec`` from the start (saved before a restart), shared at once; the team's newest still wins."""
        self.loop.live.restore(spec)
        self._next_share_s = None
        log.info("%s: %s", why, spec.describe())

    def _as_shared(self, spec: MissionSpec) -> MissionSpec:
        """``spec`` as teammates will read it from the bus (float32 radius and rate, the positions' integer
        units): the vehicle that accepts an update flies exactly what its team does."""
        frame = mission_frame(self._wire, spec)
        (m,) = self._wire.decode(frame)
        assert isinstance(m, TeamMission)  # the frame just made
        return spec_of(m)

    # -- the team -----------------------------------------------------------------------

    def on_team_mission(self, m: TeamMission) -> None:
        """A teammate's mission: fly it if it is newer and within this vehicle's bounds."""
        t = self.vehicle_time_s()
        if m.sysid == self.sysid:
            return
        cur = self.spec
        if t is None or m.key <= (cur.seq, cur.origin_sysid):
            return
        spec = spec_of(m)
        try:
            check(spec, self.config, self.separation, self.team.size(t), self.loop.live.to_local, self.sysid)
            why = None
        except Refused as exc:
            why = str(exc)
        if why is not None:
            self.counts["team_mission_refused"] += 1
            if self._refused_from.get((m.sysid, m.seq, m.origin_sysid)) is None:
                self._refused_from[(m.sysid, m.seq, m.origin_sysid)] = why
                log.error("teammate %d shares mission %d (from %d) this vehicle may not fly: %s; keeping mission %d",
                          m.sysid, m.seq, m.origin_sysid, why, cur.seq)
                if self.announce is not None:
                    self.announce(f"refused teammate {m.sysid}'s mission {m.seq}: {why}; keeping mission {cur.seq}")
            return
        self.counts["team_mission_taken"] += 1
        self._fly(spec, t, f"teammate {m.sysid} shares a newer mission")

    def share_due(self, t_s: float) -> bool:
        """Whether to share the mission on the team bus now (at once after a change, then every ``rebroadcast_s``)."""
        if self.spec.seq == 0:
            return False  # the configuration's: every vehicle has its own
        if self._next_share_s is None or t_s >= self._next_share_s or t_s < self._next_share_s - 2 * self.rebroadcast_s:
            self._next_share_s = t_s + self.rebroadcast_s
            return True
        return False

    def team_mission_frame(self, cd: Codec) -> bytes:
        return mission_frame(cd, self.spec)

    # -- the followed target ------------------------------------------------------------------

    def on_target_fix(self, msg: GlobalPosition | FollowTarget) -> bool:
        """A position of the followed system (from any link); True if it was the followed one."""
        follow = self.spec.follow_sysid
        if follow is None or msg.sysid != follow:
            return False
        t, to_local = self.vehicle_time_s(), self.loop.live.to_local
        if t is None or to_local is None:
            self.counts["target_fix_unplaced"] += 1
            return True
        if isinstance(msg, GlobalPosition):
            n, e = to_local(msg.lat_deg, msg.lon_deg)
            fix = Fix(t, n, e, msg.vn_m_s, msg.ve_m_s)
        else:
            if msg.lat_deg is None or msg.lon_deg is None:
                self.counts["target_fix_no_position"] += 1
                return True
            n, e = to_local(msg.lat_deg, msg.lon_deg)
            v, a = msg.vel_ned_m_s, msg.acc_ned_m_s2
            fix = Fix(t, n, e, None if v is None else v[0], None if v is None else v[1],
                      None if a is None else a[0], None if a is None else a[1])
        if self.loop.live.on_fix(fix):
            self.counts["target_fixes"] += 1
        else:
            self.counts["target_fix_out_of_order"] += 1
        return True


def spec_of(m: TeamMission) -> MissionSpec:
    """A teammate's mission as the team bus carried it."""
    return MissionSpec(m.seq, m.origin_sysid, target_of(m.target), m.radius_m, m.rate_rad_s, m.follow_sysid or None)


def mission_frame(cd: Codec, s: MissionSpec) -> bytes:
    """Mission ``s`` as the team bus carries it (COMMAND_INT MAV_CMD_USER_1)."""
    return cd.team_mission(seq=s.seq, origin_sysid=s.origin_sysid, radius_m=s.radius_m, rate_rad_s=s.rate_rad_s,
                           follow_sysid=s.follow_sysid or 0, target=point_of(s.target))


def target_of(point: LatLon | NorthEast) -> Target:
    """A point as the wire carries it (``companion.link.codec``) as a mission's target."""
    if isinstance(point, LatLon):
        return Target(lat_deg=point.lat_deg, lon_deg=point.lon_deg)
    return Target(north_m=point.north_m, east_m=point.east_m)


def point_of(target: Target) -> LatLon | NorthEast:
    """A mission's target as the wire carries it: latitude/longitude, or north/east in the team's local frame."""
    if target.lat_deg is not None and target.lon_deg is not None:  # geodetic
        return LatLon(target.lat_deg, target.lon_deg)
    return NorthEast(target.north_m, target.east_m)


# -- what the ground station is told unasked ------------------------------------------------

# A phase's STATUSTEXT severity: flying the mission (or handing the vehicle back) NOTICE, the
# vehicle in someone else's hands or out of sight WARNING, the rest of the way there INFO.
PHASE_SEVERITY = {
    Phase.ENCIRCLE: M.MAV_SEVERITY_NOTICE, Phase.STEP_TEST: M.MAV_SEVERITY_NOTICE, Phase.STOPPING: M.MAV_SEVERITY_NOTICE,
    Phase.PILOT: M.MAV_SEVERITY_WARNING, Phase.TELEMETRY_LOST: M.MAV_SEVERITY_WARNING, Phase.REFUSED: M.MAV_SEVERITY_WARNING,
}
REFUSAL_SEVERITY = M.MAV_SEVERITY_WARNING


@dataclass(frozen=True)
class Notice:
    severity: int  # MAV_SEVERITY_*
    text: str


class Notices:
    """What a ground station's message panel is told unasked: each phase change, and each refusal it
    did not hear as the answer to its own request.  No I/O (the daemon sends them as STATUSTEXT).

    One notice per change, at most ``burst`` in a row and then one per ``refill_s`` (a token
    bucket on ``clock``): phase changes coming faster (something flapping) are folded into one,
    the newest, said when the bucket allows (``due``, polled) with how many were folded; refusals
    beyond it are dropped.  Both are counted in ``withheld``.
    """

    def __init__(self, clock: Callable[[], float], burst: int = 10, refill_s: float = 2.0) -> None:
        self.clock = clock
        self.burst = burst
        self.refill_s = refill_s
        self.withheld: Counter[str] = Counter()
        self._tokens = float(burst)
        self._at: float | None = None
        self._pending: tuple[Phase | None, Phase, str] | None = None  # the newest phase change not said yet
        self._folded = 0  # changes since the last one said, the pending one included

    def phase(self, old: Phase | None, new: Phase, why: str = "") -> list[Notice]:
        """``old`` -> ``new`` (``old`` None: the phase as it is, to a ground station heard for the first time)."""
        if self._pending is not None:
            self.withheld["phase"] += 1
        self._pending, self._folded = (old, new, why), self._folded + 1
        return self.due()

    def refusal(self, text: str) -> list[Notice]:
        if not self._take():
            self.withheld["refusal"] += 1
            return []
        return [Notice(REFUSAL_SEVERITY, text)]

    def due(self) -> list[Notice]:
        """The folded phase change, once the bucket allows it (nothing otherwise)."""
        if self._pending is None or not self._take():
            return []
        (old, new, why), folded = self._pending, self._folded
        self._pending, self._folded = None, 0
        text = f"phase {new.value}" if old is None or folded > 1 else f"phase {old.value} -> {new.value}"
        if why:
            text += f": {why}"
        if folded > 1:
            text += f" ({folded - 1} earlier changes not shown)"
        return [Notice(PHASE_SEVERITY.get(new, M.MAV_SEVERITY_INFO), text)]

    def _take(self) -> bool:
        now = self.clock()
        if self._at is not None:
            self._tokens = min(float(self.burst), self._tokens + max(0.0, now - self._at) / self.refill_s)
        self._at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


def _say(cd: Codec, send: Send, text: str) -> None:
    """A warning to the ground station, in STATUSTEXT chunks when longer than 50 characters."""
    for frame in cd.statustexts(text, M.MAV_SEVERITY_WARNING):
        send(frame)
