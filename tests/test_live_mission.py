"""Live missions on a fake clock (tests/bench.py): a ground station changes the mission of one
daemon; the whole team agrees on it over the team bus and re-forms.  Real daemons, real
emulated vehicles, real MAVLink bytes; the ground station's link is a pipe into one daemon's
GCS intake."""

from __future__ import annotations

import dataclasses
import logging
import math

import pytest

from companion.link import codec
from companion.link.codec import M, Codec, CommandAck, ParamError, ParamValue, StatusText
from companion.geo import GeoPoint
from tests.bench import CFG, Bench, _Pipe, run

THREE = ((1, 0), (2, 150), (3, 210))
KEY = bytes(range(32))


@pytest.fixture
def log(caplog):
    caplog.set_level(logging.INFO)
    return lambda: "\n".join(f"{r.levelname} {r.name}: {r.getMessage()}" for r in caplog.records)


class Gcs:
    """A ground station on one daemon's GCS link: what it sends goes into the daemon, what comes back is kept."""

    def __init__(self, b: Bench, sysid: int, key: bytes | None = None, gcs_sysid: int = 255) -> None:
        self.d = b.daemons[sysid]
        self.sysid = sysid
        self.codec = Codec(gcs_sysid, 190, key)
        self.replies: list = []
        rx = Codec(0, 0, key)
        self.d.gcs.link = _Pipe(b, lambda data: self.replies.extend(rx.decode(data)))

    def send(self, frame: bytes) -> None:
        self.d.gcs.on_data(frame, False)

    def param_set(self, name: str, value: float) -> None:
        ptype = next(p.param_type for p in codec.MISSION_PARAMS if p.name == name)
        self.send(self.codec.param_set(self.sysid, 191, name, value, ptype))

    def orbit(self, radius: float = math.nan, speed: float = math.nan, frame: int = M.MAV_FRAME_LOCAL_NED,
              x: int = codec.INT32_MAX, y: int = codec.INT32_MAX) -> None:
        self.send(self.codec.command_int(self.sysid, 191, M.MAV_CMD_DO_ORBIT, frame, radius, speed, math.nan, math.nan, x, y, 0.0))

    def of(self, kind):
        return [m for m in self.replies if isinstance(m, kind)]


def _team(b: Bench, cfg=None):
    for s, deg in THREE:
        b.add_vehicle(s, 2 * math.cos(math.radians(deg)), 2 * math.sin(math.radians(deg)))
    return {s: b.add_daemon(s, cfg) for s, _ in THREE}


def _polar(b: Bench, s: int, centre=(0.0, 0.0)) -> tuple[float, float]:
    st = b.vehicles[s].vehicle.state
    dn, de = st.north_m - centre[0], st.east_m - centre[1]
    return math.hypot(dn, de), math.atan2(de, dn)


def formed(b: Bench, radius_m: float, centre=(0.0, 0.0), radius_tol_m: float = 0.05, gap_tol_rad: float = 0.05):
    def ok() -> bool:
        pol = {s: _polar(b, s, centre) for s, _ in THREE}
        if any(abs(r - radius_m) > radius_tol_m for r, _ in pol.values()):
            return False
        angles = sorted(a % (2 * math.pi) for _, a in pol.values())
        gaps = [(angles[(i + 1) % 3] - angles[i]) % (2 * math.pi) for i in range(3)]
        return all(abs(g - 2 * math.pi / 3) < gap_tol_rad for g in gaps)
    return ok


async def settled(b: Bench, pred, timeout_s: float, what: str, hold_s: float = 10.0) -> float:
    """Fly until ``pred()`` has held for ``hold_s``; the bench time from now until it first held for good."""
    t0 = b.clock.now()
    since: list[float | None] = [None]

    def held() -> bool:
        if not pred():
            since[0] = None
            return False
        if since[0] is None:
            since[0] = b.clock.now()
        return b.clock.now() - since[0] >= hold_s

    await b.run_until(held, timeout_s + hold_s, what)
    return since[0] - t0


async def _engaged_and_formed(b: Bench, ds) -> None:
    await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()), 60, "three engaged")
    await settled(b, formed(b, 2.0), 60, "the team formed on the configured circle")


def test_a_radius_set_on_one_daemon_is_flown_by_the_whole_team(log):
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        gcs = Gcs(b, 1)
        gcs.param_set(codec.PARAM_ENC_RADIUS, 3.0)
        (v,) = gcs.of(ParamValue)
        assert (v.param_id, v.value) == (codec.PARAM_ENC_RADIUS, 3.0) and not gcs.of(ParamError)
        await b.run_until(lambda: all(d.desk.spec.seq == 1 and d.desk.spec.radius_m == 3.0 for d in ds.values()), 2, "the team to agree")
        assert all(d.desk.spec.origin_sysid == 1 for d in ds.values())
        gcs.param_set(codec.PARAM_ENC_RADIUS, 3.0)  # a retry whose answer was lost: accepted, no new mission
        assert gcs.of(ParamValue)[-1].value == 3.0 and ds[1].desk.spec.seq == 1 and ds[1].desk.counts["update_unchanged"] == 1
        t = await settled(b, formed(b, 3.0), 60, "the team re-formed on the 3 m circle")
        assert b.closest[0] >= CFG.mission.min_separation_m
        print(f"re-formed on r 3 m in {t:.1f} s")
    run(scenario)


def test_an_update_outside_the_bounds_is_refused_saying_why_and_nothing_changes(log):
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        gcs = Gcs(b, 2)
        gcs.param_set(codec.PARAM_ENC_RADIUS, 100.0)
        (err,) = gcs.of(ParamError)
        assert (err.param_id, err.error) == (codec.PARAM_ENC_RADIUS, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
        (kept,) = gcs.of(ParamValue)
        assert kept.value == 2.0
        assert any("mission.limits" in s.text for s in gcs.of(StatusText))
        gcs.orbit(radius=3.0, speed=5.0)  # 5 m/s along a 3 m circle: above speed_max_m_s, radius included
        (ack,) = gcs.of(CommandAck)
        assert (ack.command, ack.result) == (M.MAV_CMD_DO_ORBIT, M.MAV_RESULT_DENIED)
        gcs.param_set(codec.PARAM_ENC_MIS_SEQ, 7)
        assert gcs.of(ParamError)[-1].error == M.MAV_PARAM_ERROR_READ_ONLY
        await b.run_for(3.0)
        assert all(d.desk.spec.seq == 0 for d in ds.values()) and formed(b, 2.0)()
        assert ds[2].desk.counts["update_refused"] == 3
    run(scenario)


def test_a_10_m_retarget_moves_the_formed_team_within_the_transition_limits(log):
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        gcs = Gcs(b, 3)
        gcs.orbit(x=int(10 * codec.LOCAL_E4), y=0)
        (ack,) = gcs.of(CommandAck)
        assert (ack.result, ack.result_param2) == (M.MAV_RESULT_ACCEPTED, 1)  # the mission's sequence number
        await b.run_until(lambda: all(d.desk.spec.seq == 1 for d in ds.values()), 2, "the team to agree")
        t = await settled(b, formed(b, 2.0, centre=(10.0, 0.0)), 90, "re-formed about the new target")
        assert b.closest[0] >= CFG.mission.min_separation_m
        print(f"re-formed 10 m away in {t:.1f} s")
    run(scenario)


def test_two_ground_stations_at_once_end_in_one_mission_on_every_vehicle(log):
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        g1, g2 = Gcs(b, 1, gcs_sysid=250), Gcs(b, 2, gcs_sysid=251)
        g1.param_set(codec.PARAM_ENC_RADIUS, 3.0)
        g2.param_set(codec.PARAM_ENC_RADIUS, 2.5)  # in the same instant, before either is shared
        assert g1.of(ParamValue)[0].value == 3.0 and g2.of(ParamValue)[0].value == 2.5
        await b.run_until(lambda: len({(d.desk.spec.seq, d.desk.spec.origin_sysid, d.desk.spec.radius_m) for d in ds.values()}) == 1
                          and ds[1].desk.spec.seq == 1, 3, "one mission everywhere")
        assert ds[1].desk.spec.radius_m == 2.5 and ds[1].desk.spec.origin_sysid == 2  # the higher origin wins
        await settled(b, formed(b, 2.5), 60, "re-formed on the winner's circle")
    run(scenario)


def test_a_vehicle_that_missed_the_update_catches_up_from_its_teammates(log):
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        deaf = ds[3]._on_bus_data
        ds[3]._on_bus_data = lambda data, stream: None  # vehicle 3 hears nothing on the bus for a while
        Gcs(b, 1).param_set(codec.PARAM_ENC_RATE, -0.1)
        await b.run_for(0.5)
        assert ds[2].desk.spec.seq == 1 and ds[3].desk.spec.seq == 0
        ds[3]._on_bus_data = deaf
        t = await b.run_until(lambda: ds[3].desk.spec.seq == 1, 3, "vehicle 3 to catch up from a re-broadcast")
        assert t <= CFG.team.mission_share_s + 0.2
        assert ds[3].desk.counts["team_mission_taken"] == 1 and ds[3].desk.spec == ds[1].desk.spec and ds[3].desk.spec.rate_rad_s == pytest.approx(-0.1)
        await settled(b, formed(b, 2.0), 60, "formed, turning the other way")
        a0 = _polar(b, 1)[1]
        await b.run_for(2.0)
        rate = ((_polar(b, 1)[1] - a0 + math.pi) % (2 * math.pi) - math.pi) / 2.0
        assert rate == pytest.approx(-0.1, abs=0.01)
    run(scenario)


def test_with_signing_on_an_unsigned_or_wrongly_signed_update_is_dropped_and_counted(log):
    cfg = dataclasses.replace(CFG, gcs_key=KEY)

    async def scenario(b: Bench):
        ds = _team(b, cfg)
        await _engaged_and_formed(b, ds)
        Gcs(b, 1).param_set(codec.PARAM_ENC_RADIUS, 3.0)
        Gcs(b, 1, key=bytes(32)).param_set(codec.PARAM_ENC_RADIUS, 3.0)
        assert ds[1].gcs.codec.rx_errors["unsigned"] == 1 and ds[1].gcs.codec.rx_errors["bad_signature"] == 1
        good = Gcs(b, 1, key=KEY)
        good.param_set(codec.PARAM_ENC_RADIUS, 3.0)
        assert good.of(ParamValue)[0].value == 3.0
        await b.run_until(lambda: all(d.desk.spec.radius_m == 3.0 for d in ds.values()), 2, "the signed update flown")
    run(scenario)


# -- a moving target -------------------------------------------------------------------

ORIGIN = GeoPoint()  # the emulators' EKF origin (the bench's vehicles share it)


class Beacon:
    """A moving target on the team's network: GLOBAL_POSITION_INT (or FOLLOW_TARGET) of a path, to every daemon's bus intake."""

    def __init__(self, b: Bench, path, sysid: int = 200, message: str = "global") -> None:
        self.b, self.path, self.message = b, path, message
        self.codec = Codec(sysid, 1)
        self.on = True

    def where(self, t_s: float) -> tuple[float, float, float, float]:
        return self.path(t_s)

    async def fly(self, seconds: float, rate_hz: float = 5.0) -> None:
        """Run the bench for ``seconds``, sending a fix every 1/rate_hz while on."""
        for _ in range(int(round(seconds * rate_hz))):
            if self.on:
                t = self.b.clock.now()
                n, e, vn, ve = self.path(t)
                lat, lon = ORIGIN.offset(n, e, "px4").lat_deg, ORIGIN.offset(n, e, "px4").lon_deg
                frame = (self.codec.global_position(int(t * 1000), lat, lon, 490.0, 2.0, vn, ve, 0.0) if self.message == "global"
                         else self.codec.follow_target(int(t * 1000), lat, lon, 490.0, (vn, ve, 0.0)))
                for s, d in self.b.daemons.items():
                    if self.b.alive(s):
                        d._on_bus_data(frame, False)
            await self.b.run_for(1.0 / rate_hz)


def _line_from(t0: float, north0: float = 0.0, vn: float = 0.3):
    return lambda t: (north0 + vn * (t - t0), 0.0, vn, 0.0)


def _errors(b: Bench, centre) -> tuple[float, float]:
    """The worst radius error [m] and gap error [rad] about ``centre`` now."""
    pol = {s: _polar(b, s, centre) for s, _ in THREE}
    angles = sorted(a % (2 * math.pi) for _, a in pol.values())
    gaps = [(angles[(i + 1) % 3] - angles[i]) % (2 * math.pi) for i in range(3)]
    return max(abs(r - 2.0) for r, _ in pol.values()), max(abs(g - 2 * math.pi / 3) for g in gaps)


@pytest.mark.parametrize("message", ["global", "follow"])
def test_the_team_follows_a_target_moving_in_a_line_after_do_follow(log, message):
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        t0 = b.clock.now()
        beacon = Beacon(b, _line_from(t0), message=message)
        await beacon.fly(1.0)
        gcs = Gcs(b, 2)
        gcs.send(gcs.codec.command_long(2, 191, M.MAV_CMD_DO_FOLLOW, 200))
        assert gcs.of(CommandAck)[0].result == M.MAV_RESULT_ACCEPTED
        await beacon.fly(30.0)
        assert all(d.desk.spec.follow_sysid == 200 for d in ds.values())
        worst_r = worst_gap = 0.0
        for _ in range(20):  # the next 20 s, every second
            await beacon.fly(1.0)
            n, e, _, _ = beacon.where(b.clock.now())
            r_err, g_err = _errors(b, (n, e))
            worst_r, worst_gap = max(worst_r, r_err), max(worst_gap, g_err)
        print(f"following ({message}): radius error {worst_r:.4f} m, gap error {worst_gap:.4f} rad")
        assert worst_r < 0.05 and worst_gap < 0.05
        assert b.closest[0] >= CFG.mission.min_separation_m
    run(scenario)


@pytest.mark.parametrize("on_stale", ["hold_circle", "stop"])
def test_a_stale_target_the_team_circles_where_it_stopped_or_holds(log, on_stale):
    cfg = dataclasses.replace(CFG, mission=dataclasses.replace(CFG.mission, follow=dataclasses.replace(CFG.mission.follow, on_stale=on_stale)))

    async def scenario(b: Bench):
        ds = _team(b, cfg)
        await _engaged_and_formed(b, ds)
        beacon = Beacon(b, _line_from(b.clock.now()))
        await beacon.fly(1.0)
        Gcs(b, 1).send(Codec(255, 190).command_long(1, 191, M.MAV_CMD_DO_FOLLOW, 200))
        await beacon.fly(20.0)
        beacon.on = False
        t_last = b.clock.now()
        await beacon.fly(cfg.mission.follow.timeout_s + 20.0)
        assert all(d.loop.now.stale for d in ds.values())
        if on_stale == "hold_circle":
            centre = ds[1].loop.now.mission.target
            assert abs(centre.north_m - beacon.where(t_last)[0]) < 1.5  # stopped near where it was last heard going
            assert all(d.loop.now.motion.vn_m_s == 0.0 for d in ds.values())
            await settled(b, formed(b, 2.0, centre=(centre.north_m, centre.east_m)), 30, "circling where the target stopped", hold_s=5.0)
        else:
            assert all(d.stats["target_hold"] == 1 for d in ds.values())
            before = {s: (b.vehicles[s].vehicle.state.north_m, b.vehicles[s].vehicle.state.east_m) for s, _ in THREE}
            await beacon.fly(5.0)
            moved = max(math.dist(before[s], (b.vehicles[s].vehicle.state.north_m, b.vehicles[s].vehicle.state.east_m)) for s, _ in THREE)
            assert moved < 0.05, "holding"
            beacon.on = True
            beacon.path = _line_from(b.clock.now(), north0=ds[1].loop.now.mission.target.north_m, vn=0.0)
            await beacon.fly(2.0)
            assert not any(d.loop.now.hold for d in ds.values())
    run(scenario)


def test_do_follow_0_circles_where_the_target_is_on_every_vehicle(log):
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        beacon = Beacon(b, _line_from(b.clock.now()))
        await beacon.fly(1.0)
        gcs = Gcs(b, 3)
        gcs.send(gcs.codec.command_long(3, 191, M.MAV_CMD_DO_FOLLOW, 200))
        await beacon.fly(15.0)
        gcs.send(gcs.codec.command_long(3, 191, M.MAV_CMD_DO_FOLLOW, 0))
        assert gcs.of(CommandAck)[-1].result == M.MAV_RESULT_ACCEPTED
        stop_at = beacon.where(b.clock.now())
        await beacon.fly(2.0)
        specs = {d.desk.spec for d in ds.values()}
        assert len(specs) == 1
        (spec,) = specs
        assert spec.follow_sysid is None and spec.target.geodetic
        n, e = ORIGIN.ned_of(GeoPoint(spec.target.lat_deg, spec.target.lon_deg), "px4")
        assert math.dist((n, e), stop_at[:2]) < 0.2
        await settled(b, formed(b, 2.0, centre=(n, e)), 40, "circling where the target was", hold_s=5.0)
    run(scenario)


def test_following_a_moving_target_the_team_goes_round_a_lost_teammates_holding_vehicle(log):
    """Daemon 2 dies ahead of a target moving north: its vehicle holds still on the ground's frame while the
    circle moves over it.  The team keeps it out of the cells where it holds, not where it was about the target."""
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        beacon = Beacon(b, _line_from(b.clock.now(), vn=0.2))
        await beacon.fly(1.0)
        Gcs(b, 1).send(Codec(255, 190).command_long(1, 191, M.MAV_CMD_DO_FOLLOW, 200))
        await beacon.fly(20.0)
        b.closest = (math.inf, 0.0, (0, 0))
        for _ in range(200):  # until vehicle 2 is ahead of the target (north of it)
            n, e, _, _ = beacon.where(b.clock.now())
            if abs(_polar(b, 2, (n, e))[1]) < 0.3:
                break
            await beacon.fly(0.2)
        b.kill_daemon(2)
        await beacon.fly(3.0)
        hold = b.vehicles[2].vehicle.state
        await beacon.fly(40.0)  # the circle's centre moves 8 m north: its whole width passes over the holding vehicle
        n, e, _, _ = beacon.where(b.clock.now())
        assert n - hold.north_m > 4.0, "the circle has passed the holding vehicle"
        print(f"closest {b.closest[0]:.2f} m (pair {b.closest[2]})")
        assert b.closest[0] >= CFG.mission.min_separation_m
    run(scenario)


def test_an_update_routed_by_the_autopilot_arrives_on_the_vehicle_link_and_is_answered_there(log):
    """The autopilot forwards its ground station's PARAM_SET to 1/191 down the companion link (ArduPilot's
    routing does; checked by hand on ArduCopter SITL): the daemon flies it and answers on the same link."""
    async def scenario(b: Bench):
        ds = _team(b)
        await _engaged_and_formed(b, ds)
        gcs = Codec(255, 190)
        before = len(b.sent[1].frames)
        ds[1]._on_vehicle_data(gcs.param_set(1, 191, codec.PARAM_ENC_RADIUS, 2.5, codec.MAV_PARAM_TYPE_REAL32), False)
        answers = [m for _, m in b.sent[1].messages()[before:] if isinstance(m, ParamValue)]
        assert [(m.param_id, m.value) for m in answers] == [(codec.PARAM_ENC_RADIUS, 2.5)]
        ds[1]._on_vehicle_data(gcs.param_set(1, 1, "SOME_AP_PARAM", 1.0, codec.MAV_PARAM_TYPE_REAL32), False)  # the autopilot's own
        assert ds[1].desk.counts["update_refused"] == 0 and ds[1].desk.spec.seq == 1
        await b.run_until(lambda: all(d.desk.spec.radius_m == 2.5 for d in ds.values()), 2, "the team to agree")
    run(scenario)


def _texts(msgs: list) -> list[tuple[int, str]]:
    """(severity, text) of each STATUSTEXT, its chunks joined."""
    out: list[tuple[int, str]] = []
    for s in msgs:
        if isinstance(s, StatusText):
            if s.id and s.chunk_seq > 0:
                out[-1] = (out[-1][0], out[-1][1] + s.text)
            else:
                out.append((s.severity, s.text))
    return out


def test_the_gcs_links_ground_station_is_told_the_phase_changes_and_the_refusals_it_did_not_ask_for(log):
    async def scenario(b: Bench):
        ds = _team(b)
        gcs = Gcs(b, 1)
        await b.run_until(lambda: ds[1].phase.value == "prestream", 30, "daemon 1 to stream")
        before = len(gcs.replies)
        gcs.send(gcs.codec.heartbeat(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID))  # a ground station heard: where it is now
        assert _texts(gcs.replies[before:]) == [(M.MAV_SEVERITY_INFO, "phase prestream")]
        await _engaged_and_formed(b, ds)
        said = _texts(gcs.replies)
        assert (M.MAV_SEVERITY_NOTICE, "phase climb -> encircle") in said
        assert [t for _, t in said if t.startswith("phase ")].count("phase climb -> encircle") == 1

        # Routed by the autopilot: refused on the vehicle link, and the GCS link's ground station is told too.
        before = len(gcs.replies)
        ds[1]._on_vehicle_data(Codec(255, 190).param_set(1, 191, codec.PARAM_ENC_RADIUS, 100.0, codec.MAV_PARAM_TYPE_REAL32), False)
        assert _texts(gcs.replies[before:]) == [(M.MAV_SEVERITY_WARNING, "refused: radius: 100 m is outside mission.limits [1, 30] m")]
        # Its own refused request: the answer says why, once.
        before = len(gcs.replies)
        gcs.param_set(codec.PARAM_ENC_RADIUS, 100.0)
        assert [t for _, t in _texts(gcs.replies[before:])] == ["refused: radius: 100 m is outside mission.limits [1, 30] m"]
        assert ds[1].desk.counts["update_refused"] == 2
    run(scenario)
