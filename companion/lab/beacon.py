"""``companion beacon``: a moving target to follow (live missions, issue 11).  A lab tool.

It sends, as its own MAVLink system (``--sysid``, default 200, component 1), the fixes of a
scripted path at ``--rate-hz``: GLOBAL_POSITION_INT and/or FOLLOW_TARGET (position, velocity and
acceleration), to a MAVLink URL (``companion.link.transport``) or to a UDP address, the team
bus's broadcast address by default.  ``--stop-after`` goes silent (a stale target) and keeps
running until ``--duration``.

The path is pure (:class:`TargetPath`): metres about the origin, converted with
``companion.geo``'s generic projection (:func:`companion.geo.from_ned`); the lab's runners use
the same object to know where the target truly was.  Its clock is the beacon's own: time since
it started, sent as ``time_boot_ms`` and FOLLOW_TARGET's ``timestamp``, so a receiver can put
every fix on the path exactly.  With ``--world FILE`` (``companion swarm``'s world clock, the one
its emulated vehicles share: ``sim-vehicle --world``) the beacon's clock is the emulated world's
instead: the time since the vehicles started, at their speed-up, waiting when they wait, so the
target and the vehicles agree on t = 0 and on speed.  Each fix is then of the world time it is
sent at (the first at or after each 1/``--rate-hz`` tick), and none goes out before the first
emulator runs.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

from companion.geo import GeoPoint
from companion.link.codec import MAV_COMP_ID_AUTOPILOT1, Codec
from companion.link.transport import Link, make_link

if TYPE_CHECKING:  # imported when the beacon runs on the world clock
    from sim_vehicle.server import WorldTime

log = logging.getLogger(__name__)

DEFAULT_SYSID = 200
DEFAULT_TO = "127.255.255.255:14660"  # the team bus (configs/companion.yaml team:)
MESSAGES = ("global", "follow", "both")


class TargetFix(NamedTuple):
    """Where the target is at one time, in metres about the origin (local NED)."""

    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float
    an_m_s2: float
    ae_m_s2: float


@dataclass(frozen=True)
class TargetPath:
    """A scripted path from ``start`` (metres about the origin).

    * ``fixed``: stays at the start;
    * ``line``: constant velocity (``vn_m_s``, ``ve_m_s``) from the start;
    * ``circle``: about the start point at ``radius_m`` and ``rate_rad_s`` (positive: clockwise
      seen from above, the polar angle ``atan2(east, north)`` growing), beginning due north of it.
    """

    kind: Literal["fixed", "line", "circle"] = "fixed"
    start_north_m: float = 0.0
    start_east_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    radius_m: float = 0.0
    rate_rad_s: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("fixed", "line", "circle"):
            raise ValueError(f"path kind {self.kind!r}: expected fixed, line or circle")
        values = (self.start_north_m, self.start_east_m, self.vn_m_s, self.ve_m_s, self.radius_m, self.rate_rad_s)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("path: every number must be finite")
        if self.kind == "circle" and not self.radius_m > 0:
            raise ValueError(f"circle: expected a radius > 0, got {self.radius_m:g}")

    @classmethod
    def parse(cls, spec: str, start: tuple[float, float] = (0.0, 0.0)) -> "TargetPath":
        """``fixed``, ``line:VN,VE`` [m/s] or ``circle:RADIUS_M,RATE_RAD_S``; ``ValueError`` saying what was expected."""
        kind, _, rest = spec.partition(":")
        expected = {"fixed": ("fixed", 0), "line": ("line:VN,VE", 2), "circle": ("circle:RADIUS_M,RATE_RAD_S", 2)}
        if kind not in expected:
            raise ValueError(f"{spec!r}: expected fixed, line:VN,VE or circle:RADIUS_M,RATE_RAD_S")
        form, n = expected[kind]
        try:
            nums = [float(x) for x in rest.split(",")] if rest else []
        except ValueError:
            nums = []
        if len(nums) != n or not all(math.isfinite(v) for v in nums):
            raise ValueError(f"{spec!r}: expected {form}" + (" (finite numbers)" if n else ""))
        north, east = start
        if kind == "line":
            return cls("line", north, east, vn_m_s=nums[0], ve_m_s=nums[1])
        if kind == "circle":
            return cls("circle", north, east, radius_m=nums[0], rate_rad_s=nums[1])
        return cls("fixed", north, east)

    def flags(self) -> list[str]:
        """The ``companion beacon`` flags for this path (``--path``, ``--start``), which ``parse`` reads back."""
        spec = {"fixed": "fixed", "line": f"line:{self.vn_m_s!r},{self.ve_m_s!r}",
                "circle": f"circle:{self.radius_m!r},{self.rate_rad_s!r}"}[self.kind]
        return ["--path", spec, f"--start={self.start_north_m!r},{self.start_east_m!r}"]

    def at(self, t_s: float) -> TargetFix:
        n0, e0 = self.start_north_m, self.start_east_m
        if self.kind == "line":
            return TargetFix(n0 + self.vn_m_s * t_s, e0 + self.ve_m_s * t_s, self.vn_m_s, self.ve_m_s, 0.0, 0.0)
        if self.kind == "circle":
            r, w = self.radius_m, self.rate_rad_s
            c, s = math.cos(w * t_s), math.sin(w * t_s)
            return TargetFix(n0 + r * c, e0 + r * s, -r * w * s, r * w * c, -r * w * w * c, -r * w * w * s)
        return TargetFix(n0, e0, 0.0, 0.0, 0.0, 0.0)

    def describe(self) -> str:
        at = f"from {self.start_north_m:g} m north, {self.start_east_m:g} m east"
        if self.kind == "line":
            return f"line at {self.vn_m_s:g}, {self.ve_m_s:g} m/s (north, east) {at}"
        if self.kind == "circle":
            return f"circle of {self.radius_m:g} m at {self.rate_rad_s:g} rad/s about {self.start_north_m:g} m north, {self.start_east_m:g} m east"
        return f"fixed at {self.start_north_m:g} m north, {self.start_east_m:g} m east"


def fix_frames(codec: Codec, path: TargetPath, origin: GeoPoint, t_s: float, message: str) -> list[bytes]:
    """The frames of the fix at ``t_s`` (the beacon's clock): FOLLOW_TARGET, GLOBAL_POSITION_INT or both.

    Both carry the same time, so a receiver that keeps only newer fixes takes the first: FOLLOW_TARGET,
    the one with the acceleration."""
    f = path.at(t_s)
    here = origin.offset(f.north_m, f.east_m)
    t_ms = int(round(t_s * 1000.0))
    out = []
    if message in ("follow", "both"):
        out.append(codec.follow_target(t_ms, here.lat_deg, here.lon_deg, origin.alt_m,
                                       (f.vn_m_s, f.ve_m_s, 0.0), (f.an_m_s2, f.ae_m_s2, 0.0)))
    if message in ("global", "both"):
        heading = math.degrees(math.atan2(f.ve_m_s, f.vn_m_s)) if f.vn_m_s or f.ve_m_s else None
        out.append(codec.global_position(t_ms, here.lat_deg, here.lon_deg, origin.alt_m, 0.0, f.vn_m_s, f.ve_m_s, 0.0, heading))
    return out


@dataclass(frozen=True)
class BeaconOptions:
    path: TargetPath = TargetPath()
    origin: GeoPoint = GeoPoint()  # the launchers' home
    sysid: int = DEFAULT_SYSID
    to: str = DEFAULT_TO  # a MAVLink URL (udpout:, udpin:, tcp:, serial:) or HOST:PORT (broadcast allowed)
    rate_hz: float = 5.0
    message: str = "follow"
    duration_s: float | None = None  # None: until stopped
    stop_after_s: float | None = None  # silent from then on
    key: bytes | None = None
    world: str | None = None  # a swarm's world clock file: the beacon's time is then its emulated world's

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid: expected 1-255, got {self.sysid}")
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= 100):
            raise ValueError(f"rate: expected 0 < Hz <= 100, got {self.rate_hz:g}")
        if self.message not in MESSAGES:
            raise ValueError(f"message: expected one of {', '.join(MESSAGES)}, got {self.message!r}")
        for name, v in (("duration", self.duration_s), ("stop after", self.stop_after_s)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a number of seconds > 0, got {v:g}")


class _UdpSender:
    """Sends datagrams to HOST:PORT (a broadcast address too) from an ephemeral port."""

    def __init__(self, host: str, port: int) -> None:
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.sock.setblocking(False)
        self.tx_errors = 0

    async def open(self) -> None:
        pass

    def send(self, data: bytes) -> bool:
        try:
            self.sock.sendto(data, self.addr)
            return True
        except OSError:
            self.tx_errors += 1
            return False

    def close(self) -> None:
        self.sock.close()


def open_destination(to: str) -> Link | _UdpSender:
    """A MAVLink URL's link, or a sender to HOST:PORT; ``ValueError`` (``LinkError``) for neither."""
    if to.split(":", 1)[0] in ("udpin", "udpout", "tcp", "serial"):
        return make_link(to, lambda data, stream: None)
    host, _, port = to.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{to!r}: expected a MAVLink URL (udpout:HOST:PORT, ...) or HOST:PORT with a port 1-65535")
    return _UdpSender(host, int(port))


class Beacon:
    """Sends the path's fixes until ``duration_s`` or :meth:`request_stop`."""

    def __init__(self, opts: BeaconOptions) -> None:
        self.opts = opts
        self.codec = Codec(opts.sysid, MAV_COMP_ID_AUTOPILOT1, opts.key)
        self.dest = open_destination(opts.to)
        self.fixes_sent = 0
        self._stop = asyncio.Event()
        self._t0 = 0.0  # the event loop's time at the start (the beacon's own clock)
        self._world: WorldTime | None = None  # or the world clock it runs on (sim_vehicle.server.WorldTime)

    def request_stop(self) -> None:
        self._stop.set()

    async def _stopped_by(self, when: float | None) -> bool:
        """Wait until the loop's time ``when`` (None: for ever); True if asked to stop first."""
        loop = asyncio.get_running_loop()
        try:
            await asyncio.wait_for(self._stop.wait(), None if when is None else max(0.0, when - loop.time()))
            return True
        except TimeoutError:
            return False

    async def _until(self, t: float | None) -> float | None:
        """Wait until the beacon's time ``t`` (None: until stopped); its time then, or None if asked to stop first.

        On a world clock: polled, sleeping most of the wait the world's measured speed says is left."""
        if t is None:
            await self._stopped_by(None)
            return None
        if self._world is None:
            return None if await self._stopped_by(self._t0 + t) else t
        loop = asyncio.get_running_loop()
        last: tuple[float, float] | None = None  # (wall, world): how fast the world runs
        sleep_s = 0.005
        while True:
            now = self._world.now()
            if now is not None and now >= t:
                return now
            if now is not None:
                wall = loop.time()
                if last is not None and now > last[1]:
                    speed = (now - last[1]) / (wall - last[0])
                    sleep_s = min(0.05, max(0.001, 0.8 * (t - now) / speed))
                last = (wall, now)
            if await self._stopped_by(loop.time() + sleep_s):
                return None

    async def run(self) -> None:
        o = self.opts
        await self.dest.open()
        log.info("beacon %d: %s, origin %.7f, %.7f; %s at %g Hz to %s%s%s", o.sysid, o.path.describe(), o.origin.lat_deg,
                 o.origin.lon_deg, o.message, o.rate_hz, o.to, " (signed)" if o.key else "",
                 f"; on the world clock {o.world}" if o.world else "")
        self._t0 = asyncio.get_running_loop().time()
        if o.world is not None:
            from sim_vehicle.server import WorldTime

            self._world = WorldTime(o.world)
        try:
            k = 0
            while True:
                t = k / o.rate_hz
                if o.duration_s is not None and t > o.duration_s:
                    break
                if o.stop_after_s is not None and t >= o.stop_after_s:
                    log.info("beacon %d: silent from %g s (%d fixes sent)", o.sysid, o.stop_after_s, self.fixes_sent)
                    await self._until(o.duration_s)
                    break
                now = await self._until(t)
                if now is None:
                    break
                if self._world is not None:  # the fix of the world's time now, to the millisecond it is stamped with
                    now = round(now * 1000.0) / 1000.0
                sent = [self.dest.send(frame) for frame in fix_frames(self.codec, o.path, o.origin, now, o.message)]
                self.fixes_sent += all(sent)
                k = max(k + 1, math.floor(now * o.rate_hz + 1e-9) + 1)  # past a world clock's jump: the next tick after it
        finally:
            self.dest.close()
            if self._world is not None:
                self._world.close()
            log.info("beacon %d: stopped, %d fixes sent", o.sysid, self.fixes_sent)
