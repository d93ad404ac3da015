"""``companion mission``: a ground station's live mission update, sent to one companion (issue 11).

The wire format is ``companion.link.codec``'s (*Live missions*): this module decides what to
send for an update and waits for the answers, as ground station sysid 255, component 190
(MAV_COMP_ID_MISSIONPLANNER), to component 191 of the vehicle's sysid.  What an update becomes
(:func:`plan`, pure):

* ``radius`` alone: PARAM_SET ENC_RADIUS; ``rate`` alone: PARAM_SET ENC_RATE;
* ``follow``: MAV_CMD_DO_FOLLOW (COMMAND_LONG), sent first;
* a ``target`` (with or without ``radius``/``rate``), or ``radius`` and ``rate`` together: one
  MAV_CMD_DO_ORBIT (COMMAND_INT), so the companion takes them at once.  Its radius carries the
  direction (the rate's sign) and its speed is ``|rate| * radius``; when only one of the two is
  given the other is read first (PARAM_REQUEST_READ), so the one not given is kept.  A target
  alone sends NaN for both (keep).

Each request is sent up to ``attempts`` times, evenly within ``timeout_s`` (deadlines on the event
loop's clock), until its answer: COMMAND_ACK for a command, PARAM_VALUE or PARAM_ERROR for a
parameter.  A refusal is reported with the STATUSTEXTs the companion sent since the request
(waiting ``STATUSTEXT_GRACE_S`` more for one when none came before the refusal).

Flight-side (the swarm runner and tests call :func:`send_update` and :class:`MissionClient`);
it imports nothing from the lab.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
from dataclasses import dataclass
from typing import Callable, Iterator, Literal

from companion.link.codec import (
    GCS_SYSID, MAV_CMD_DO_FOLLOW, MAV_CMD_DO_ORBIT, MAV_COMP_ID_MISSIONPLANNER, MAV_COMP_ID_ONBOARD_COMPUTER,
    MISSION_PARAMS, PARAM_ENC_RADIUS, PARAM_ENC_RATE, INT32_MAX, Codec, CommandAck, LatLon, M, NorthEast, ParamError,
    ParamValue, StatusText, xy_of,
)
from companion.link.transport import Link, make_link

log = logging.getLogger(__name__)

EXIT_ACCEPTED, EXIT_REFUSED, EXIT_NO_ANSWER = 0, 1, 2
DEFAULT_TIMEOUT_S = 3.0
DEFAULT_ATTEMPTS = 3
STATUSTEXT_GRACE_S = 0.5
PARAM_TYPES = {p.name: p.param_type for p in MISSION_PARAMS}
INT_PARAM_TYPES = frozenset((M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_UINT16, M.MAV_PARAM_TYPE_INT16,
                             M.MAV_PARAM_TYPE_UINT32, M.MAV_PARAM_TYPE_INT32))

Status = Literal["accepted", "refused", "no_answer", "not_sent"]


def _hear(heard: list[str], msg: StatusText) -> None:
    """Collect a STATUSTEXT; a chunk after the first of a long text (same id) is joined to it."""
    if msg.id and msg.chunk_seq > 0 and heard:
        heard[-1] += msg.text
    else:
        heard.append(msg.text)


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def _enum_name(enum: str, value: int) -> str:
    entry = M.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum} {value}"


def _param_error(msg: ParamError) -> str:
    return "PARAM_ERROR " + _enum_name("MAV_PARAM_ERROR", msg.error).removeprefix("MAV_PARAM_ERROR_")


def format_value(value: float, param_type: int) -> str:
    """A parameter's value as an operator reads it (an integer type without a decimal point)."""
    return str(int(value)) if param_type in INT_PARAM_TYPES else f"{value:g}"


def _format_point(p: LatLon | NorthEast) -> str:
    if isinstance(p, LatLon):
        return f"{p.lat_deg:.7f}, {p.lon_deg:.7f}"
    return f"{p.north_m:g} m north, {p.east_m:g} m east"


# -- what an update becomes --------------------------------------------------------------


@dataclass(frozen=True)
class MissionUpdate:
    """What an operator asks for; every field None is kept.  ``ValueError`` for a bad one."""

    target: LatLon | NorthEast | None = None
    radius_m: float | None = None
    rate_rad_s: float | None = None
    follow_sysid: int | None = None

    def __post_init__(self) -> None:
        if self.target is None and self.radius_m is None and self.rate_rad_s is None and self.follow_sysid is None:
            raise ValueError("nothing to update: give a target, radius, rate or follow")
        if self.target is not None:
            xy_of(self.target)  # raises for one out of range
        if self.radius_m is not None and not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise ValueError(f"radius: expected a number of metres > 0, got {self.radius_m:g}")
        if self.rate_rad_s is not None and not math.isfinite(self.rate_rad_s):
            raise ValueError(f"rate: expected a finite number of rad/s, got {self.rate_rad_s:g}")
        if self.follow_sysid is not None:
            if not 0 <= self.follow_sysid <= 255:
                raise ValueError(f"follow: expected a sysid 1-255 (0: stop following), got {self.follow_sysid}")
            if self.follow_sysid and self.target is not None:
                raise ValueError("a target and following a system contradict each other (follow 0 stops following)")

    @property
    def orbit(self) -> bool:
        """Whether it goes as one DO_ORBIT (a target, or radius and rate together)."""
        return self.target is not None or (self.radius_m is not None and self.rate_rad_s is not None)

    def reads_needed(self) -> tuple[str, ...]:
        """The parameters to read before :func:`plan` (the one of radius and rate a DO_ORBIT keeps)."""
        if not self.orbit or (self.radius_m is None) == (self.rate_rad_s is None):
            return ()
        return (PARAM_ENC_RATE,) if self.rate_rad_s is None else (PARAM_ENC_RADIUS,)


@dataclass(frozen=True)
class SetParam:
    name: str
    value: float

    def describe(self) -> str:
        return f"{self.name} = {format_value(self.value, PARAM_TYPES.get(self.name, M.MAV_PARAM_TYPE_REAL32))}"


@dataclass(frozen=True)
class Orbit:
    """MAV_CMD_DO_ORBIT: radius signed by direction (NaN: keep), speed along the circle (NaN: keep),
    centre (None: keep)."""

    radius_m: float
    speed_m_s: float
    centre: LatLon | NorthEast | None

    def describe(self) -> str:
        parts = ["DO_ORBIT"]
        if self.centre is not None:
            parts.append(f"centre {_format_point(self.centre)}")
        if not math.isnan(self.radius_m):
            direction = "clockwise" if self.radius_m > 0 else "counter-clockwise"
            parts.append(f"radius {abs(self.radius_m):g} m {direction}")
        if not math.isnan(self.speed_m_s):
            parts.append(f"at {self.speed_m_s:g} m/s")
        return " ".join(parts)


@dataclass(frozen=True)
class Follow:
    sysid: int

    def describe(self) -> str:
        return f"DO_FOLLOW {self.sysid}" if self.sysid else "DO_FOLLOW 0 (stop following)"


Request = SetParam | Orbit | Follow


def plan(update: MissionUpdate, current: dict[str, float] | None = None) -> list[Request]:
    """The requests for ``update``, in order; ``current`` holds what :meth:`MissionUpdate.reads_needed` named."""
    current = current or {}
    out: list[Request] = []
    if update.follow_sysid is not None:
        out.append(Follow(update.follow_sysid))
    if update.orbit:
        if update.radius_m is None and update.rate_rad_s is None:
            out.append(Orbit(math.nan, math.nan, update.target))
        else:
            radius = update.radius_m if update.radius_m is not None else abs(current[PARAM_ENC_RADIUS])
            rate = update.rate_rad_s if update.rate_rad_s is not None else current[PARAM_ENC_RATE]
            out.append(Orbit(-radius if rate < 0 else radius, abs(rate) * radius, update.target))
    else:
        if update.radius_m is not None:
            out.append(SetParam(PARAM_ENC_RADIUS, update.radius_m))
        if update.rate_rad_s is not None:
            out.append(SetParam(PARAM_ENC_RATE, update.rate_rad_s))
    return out


# -- answers -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """What became of one request."""

    what: str  # the request, described
    status: Status
    detail: str = ""  # the answer: a MAV_RESULT, a MAV_PARAM_ERROR, the value the companion holds
    statustexts: tuple[str, ...] = ()
    mission_seq: int | None = None  # an accepted command's result_param2

    def line(self) -> str:
        text = f"{self.what}: {self.status.replace('_', ' ')}"
        if self.detail:
            text += f" ({self.detail})"
        if self.statustexts:
            text += ": " + "; ".join(f'"{t}"' for t in self.statustexts)
        return text


@dataclass(frozen=True)
class UpdateResult:
    outcomes: tuple[Outcome, ...]

    @property
    def exit_code(self) -> int:
        """0 all accepted, 2 any request unanswered (or not sent after one), else 1 any refused."""
        statuses = {o.status for o in self.outcomes}
        if statuses & {"no_answer", "not_sent"}:
            return EXIT_NO_ANSWER
        return EXIT_REFUSED if "refused" in statuses else EXIT_ACCEPTED


class NoAnswer(Exception):
    pass


class MissionClient:
    """One ground-station link to one companion: ``async with MissionClient(url, sysid=3) as c: ...``."""

    def __init__(self, url: str, sysid: int = 1, key: bytes | None = None, timeout_s: float = DEFAULT_TIMEOUT_S,
                 attempts: int = DEFAULT_ATTEMPTS, compid: int = MAV_COMP_ID_ONBOARD_COMPUTER) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid: expected 1-255, got {sysid}")
        if not (timeout_s > 0 and attempts >= 1):
            raise ValueError("timeout_s must be > 0 and attempts >= 1")
        self.sysid, self.compid = sysid, compid
        self.timeout_s, self.attempts = timeout_s, attempts
        self.codec = Codec(GCS_SYSID, MAV_COMP_ID_MISSIONPLANNER, key)
        self.link: Link = make_link(url, self._on_data)
        self._listeners: list[Callable[[object], None]] = []
        self.frames_sent = 0

    async def __aenter__(self) -> "MissionClient":
        await self.link.open()
        return self

    async def __aexit__(self, *exc) -> None:
        self.link.close()

    # -- plumbing ----------------------------------------------------------------------

    def _on_data(self, data: bytes, stream: bool) -> None:
        for msg in (self.codec.decode_stream(data) if stream else self.codec.decode(data)):
            if getattr(msg, "sysid", None) != self.sysid or getattr(msg, "compid", None) != self.compid:
                continue
            for listener in list(self._listeners):
                listener(msg)

    def _send(self, frame: bytes) -> None:
        if self.link.send(frame):
            self.frames_sent += 1
        else:
            log.debug("mission: link not ready, frame not sent")

    @contextlib.contextmanager
    def _listening(self, on_message: Callable[[object], None]):
        """``on_message`` gets every message from the companion meanwhile."""
        self._listeners.append(on_message)
        try:
            yield
        finally:
            self._listeners.remove(on_message)

    def _attempts(self) -> Iterator[tuple[int, float]]:
        """(attempt, until): each attempt's wait ends ``timeout_s / attempts`` after it (the last one
        at the deadline, ``timeout_s`` after the first), on the event loop's clock."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.timeout_s
        for attempt in range(self.attempts):
            last = attempt == self.attempts - 1
            yield attempt, deadline if last else min(deadline, loop.time() + self.timeout_s / self.attempts)

    @staticmethod
    async def _wait(fut: asyncio.Future, until: float) -> bool:
        await asyncio.wait({fut}, timeout=max(0.0, until - asyncio.get_running_loop().time()))
        return fut.done()

    async def _exchange(self, make_frame: Callable[[int], bytes], answer: Callable[[object], bool],
                        heard: list[str] | None = None) -> object | None:
        """Send ``make_frame(attempt)`` until a message ``answer`` accepts arrives (it is returned) or
        the deadline passes (None).  ``heard`` collects the companion's STATUSTEXTs meanwhile."""
        got: asyncio.Future = asyncio.get_running_loop().create_future()

        def on_message(msg: object) -> None:
            if isinstance(msg, StatusText) and heard is not None:
                _hear(heard, msg)
            elif not got.done() and answer(msg):
                got.set_result(msg)

        with self._listening(on_message):
            for attempt, until in self._attempts():
                self._send(make_frame(attempt))
                if await self._wait(got, until):
                    return got.result()
        return None

    async def _texts_after_refusal(self, heard: list[str]) -> tuple[str, ...]:
        """The STATUSTEXTs heard; if none yet, the first within ``STATUSTEXT_GRACE_S``."""
        if not heard:
            loop = asyncio.get_running_loop()
            got: asyncio.Future = loop.create_future()

            def on_message(msg: object) -> None:
                if isinstance(msg, StatusText) and not got.done():
                    got.set_result(msg.text)

            with self._listening(on_message):
                if await self._wait(got, loop.time() + STATUSTEXT_GRACE_S):
                    heard.append(got.result())
        return tuple(heard)

    def _no_answer(self, what: str) -> Outcome:
        return Outcome(what, "no_answer", f"nothing from {self.sysid}/{self.compid} in {self.timeout_s:g} s, {self.attempts} attempts")

    # -- requests ----------------------------------------------------------------------

    async def read_param(self, name: str) -> ParamValue | ParamError | None:
        """PARAM_REQUEST_READ by name: its PARAM_VALUE, a PARAM_ERROR, or None (no answer)."""
        msg = await self._exchange(
            lambda _: self.codec.param_request_read(self.sysid, self.compid, name),
            lambda m: isinstance(m, (ParamValue, ParamError)) and m.param_id == name,
        )
        assert msg is None or isinstance(msg, (ParamValue, ParamError))  # what the answer accepts
        return msg

    async def list_params(self) -> dict[str, ParamValue]:
        """PARAM_REQUEST_LIST: every parameter (asking again for the missing ones by index); ``NoAnswer`` if none came."""
        got: dict[int, ParamValue] = {}
        complete: asyncio.Future = asyncio.get_running_loop().create_future()

        def on_message(msg: object) -> None:
            if isinstance(msg, ParamValue) and 0 <= msg.param_index < msg.param_count:
                got[msg.param_index] = msg
                if len(got) >= msg.param_count and not complete.done():
                    complete.set_result(msg.param_count)

        with self._listening(on_message):
            for _, until in self._attempts():
                if not got:
                    self._send(self.codec.param_request_list(self.sysid, self.compid))
                else:
                    count = next(iter(got.values())).param_count
                    for index in range(count):
                        if index not in got:
                            self._send(self.codec.param_request_read(self.sysid, self.compid, param_index=index))
                if await self._wait(complete, until):
                    break
        if not got:
            raise NoAnswer(f"no parameters from {self.sysid}/{self.compid} in {self.timeout_s:g} s, {self.attempts} attempts")
        return {v.param_id: v for _, v in sorted(got.items())}

    async def set_param(self, name: str, value: float) -> Outcome:
        req = SetParam(name, value)
        heard: list[str] = []
        ptype = PARAM_TYPES.get(name, M.MAV_PARAM_TYPE_REAL32)
        msg = await self._exchange(
            lambda _: self.codec.param_set(self.sysid, self.compid, name, value, ptype),
            lambda m: isinstance(m, (ParamValue, ParamError)) and m.param_id == name, heard,
        )
        if msg is None:
            return self._no_answer(req.describe())
        assert isinstance(msg, (ParamValue, ParamError))  # what the answer accepts
        if isinstance(msg, ParamValue) and _f32(msg.value) == _f32(value):
            return Outcome(req.describe(), "accepted", statustexts=tuple(heard))
        detail = _param_error(msg) if isinstance(msg, ParamError) else f"it keeps {name} = {format_value(msg.value, msg.param_type)}"
        return Outcome(req.describe(), "refused", detail, await self._texts_after_refusal(heard))

    async def command(self, what: str, command: int, make_frame: Callable[[int], bytes]) -> Outcome:
        """Send a command (``make_frame(attempt)``) until its COMMAND_ACK."""
        heard: list[str] = []
        msg = await self._exchange(
            make_frame,
            lambda m: (isinstance(m, CommandAck) and m.command == command and m.result != M.MAV_RESULT_IN_PROGRESS
                       and m.target_system in (0, GCS_SYSID)),
            heard,
        )
        if msg is None:
            return self._no_answer(what)
        assert isinstance(msg, CommandAck)  # what the answer accepts
        result = _enum_name("MAV_RESULT", msg.result).removeprefix("MAV_RESULT_")
        if msg.result == M.MAV_RESULT_ACCEPTED:
            seq = msg.result_param2 or None
            return Outcome(what, "accepted", f"mission {seq}" if seq else "", tuple(heard), seq)
        return Outcome(what, "refused", result, await self._texts_after_refusal(heard))

    async def orbit(self, req: Orbit) -> Outcome:
        if req.centre is None:
            frame, x, y = M.MAV_FRAME_GLOBAL, INT32_MAX, INT32_MAX
        else:
            frame, x, y = xy_of(req.centre)
        return await self.command(req.describe(), MAV_CMD_DO_ORBIT, lambda _: self.codec.command_int(
            self.sysid, self.compid, MAV_CMD_DO_ORBIT, frame, req.radius_m, req.speed_m_s, math.nan, math.nan, x, y, math.nan))

    async def follow(self, req: Follow) -> Outcome:
        return await self.command(req.describe(), MAV_CMD_DO_FOLLOW, lambda attempt: self.codec.command_long(
            self.sysid, self.compid, MAV_CMD_DO_FOLLOW, float(req.sysid), confirmation=attempt))

    async def request(self, req: Request) -> Outcome:
        if isinstance(req, SetParam):
            return await self.set_param(req.name, req.value)
        if isinstance(req, Orbit):
            return await self.orbit(req)
        return await self.follow(req)

    async def update(self, update: MissionUpdate, on_outcome: Callable[[Outcome], None] | None = None) -> UpdateResult:
        """Everything ``update`` asks for, in :func:`plan`'s order; after a request without an answer
        the rest are not sent."""
        outcomes: list[Outcome] = []

        def done(o: Outcome) -> None:
            outcomes.append(o)
            if on_outcome is not None:
                on_outcome(o)

        current: dict[str, float] = {}
        for name in update.reads_needed():
            msg = await self.read_param(name)
            if not isinstance(msg, ParamValue):
                what = f"reading {name} (the DO_ORBIT keeps it)"
                done(self._no_answer(what) if msg is None else Outcome(what, "refused", _param_error(msg)))
                return UpdateResult(tuple(outcomes))
            current[name] = msg.value
        for req in plan(update, current):
            if any(o.status == "no_answer" for o in outcomes):
                done(Outcome(req.describe(), "not_sent", "no answer to the request before"))
            else:
                done(await self.request(req))
        return UpdateResult(tuple(outcomes))


async def send_update(url: str, update: MissionUpdate, *, sysid: int = 1, key: bytes | None = None,
                      timeout_s: float = DEFAULT_TIMEOUT_S, attempts: int = DEFAULT_ATTEMPTS,
                      on_outcome: Callable[[Outcome], None] | None = None) -> UpdateResult:
    """Open a link to ``url``, send ``update`` to companion ``sysid``, close; what became of each request."""
    async with MissionClient(url, sysid, key, timeout_s, attempts) as client:
        return await client.update(update, on_outcome)


async def read_params(url: str, *, sysid: int = 1, key: bytes | None = None, timeout_s: float = DEFAULT_TIMEOUT_S,
                      attempts: int = DEFAULT_ATTEMPTS) -> dict[str, ParamValue]:
    """The companion's parameters (PARAM_REQUEST_LIST); ``NoAnswer`` if none came."""
    async with MissionClient(url, sysid, key, timeout_s, attempts) as client:
        return await client.list_params()
