"""The engagement's start-up, before it takes the vehicle (``companion.engagement``): the
LOCAL_POSITION_NED stream, and this vehicle's frame from its GPS origin, where latitude/longitude
targets and fixes are placed.  Time is the session's clock, as for the engagement; these are its
steps, and they log as its own."""

from __future__ import annotations

import logging

from companion import geo
from companion.config import VehicleLinkSettings
from companion.control.settings import Target
from companion.control_loop import ControlLoop
from companion.link.codec import M
from companion.vehicle import VehicleSession, ack_name

log = logging.getLogger("companion.engagement")  # the engagement's log lines, as they were before this module


async def request_position_stream(s: VehicleSession, v: VehicleLinkSettings) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED, then wait for the stream.

    An autopilot that accepted the request (ACK) but sends nothing yet has no EKF origin:
    ArduPilot sends no local position before (25-40 s after boot at speedup 1, after a GPS
    fix).  That is a normal state, said once and then every ``stream_wait_report_s``; only
    after ``stream_wait_warn_s`` without a position does it become a warning.  No answer at
    all (or a refusal) is re-asked a bounded number of times, and then it is an error: the
    request does not reach the autopilot, or the link is not its companion port.
    """
    clock = s.clock
    interval_us = round(1e6 / v.position_rate_hz)
    t0 = clock.now()
    attempts, accepted_at, next_report, warned, gave_up = 0, None, 0.0, False, False
    has_position = lambda: s.position is not None  # noqa: E731
    while True:
        ack = s.acks.get(M.MAV_CMD_SET_MESSAGE_INTERVAL)
        if accepted_at is None and ack == M.MAV_RESULT_ACCEPTED:
            accepted_at = clock.now()
            log.info("the autopilot accepted the LOCAL_POSITION_NED stream (%g Hz); waiting for its EKF to have an "
                     "origin (no local position before it: ArduPilot needs a GPS fix, 25-40 s after boot)", v.position_rate_hz)
            next_report = accepted_at + v.stream_wait_report_s
        if accepted_at is None and not gave_up:
            answer = "no answer" if ack is None else f"ACK {ack_name(ack)}"
            if attempts == v.command_retries:
                gave_up = True
                s.stats["position_stream_missing"] += 1
                log.error("no LOCAL_POSITION_NED and %s after %d requests: the request does not reach the autopilot, "
                          "or this is not its companion link; nothing engaged, listening for positions", answer, attempts)
            else:
                if attempts:
                    s.stats["position_stream_missing"] += 1
                    log.warning("no LOCAL_POSITION_NED %g s after asking and %s (attempt %d/%d): asking again",
                                v.stream_timeout_s, answer, attempts, v.command_retries)
                attempts += 1
                s.acks.pop(M.MAV_CMD_SET_MESSAGE_INTERVAL, None)
                s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, interval_us)
        if await s.until(has_position, v.stream_timeout_s):
            if accepted_at is not None or attempts > 1:
                log.info("LOCAL_POSITION_NED arriving, %.1f s after the first request", clock.now() - t0)
            return
        now = clock.now()
        if accepted_at is not None and now >= next_report:
            waited = now - accepted_at
            next_report = now + v.stream_wait_report_s
            if waited >= v.stream_wait_warn_s and not warned:
                warned = True
                log.warning("still no LOCAL_POSITION_NED %.0f s after the autopilot accepted the stream: check its GPS fix "
                            "and EKF (a vehicle indoors or without GPS never has an origin); nothing engaged", waited)
            elif not warned:
                log.info("waiting for the EKF origin: no local position yet, %.0f s after the stream was accepted", waited)


async def resolve_origin(s: VehicleSession, v: VehicleLinkSettings, loop: ControlLoop, target: Target) -> None:
    """Ask for GPS_GLOBAL_ORIGIN until it comes (a geodetic target, or one to follow); the target is then known locally."""
    place_target(s, loop, target)  # an origin heard before the profile was known; later ones: the session's on_origin
    placed = lambda: loop.target_placed  # noqa: E731
    for attempt in range(1, v.command_retries + 1):
        if placed():
            return
        log.info("asking for GPS_GLOBAL_ORIGIN (attempt %d/%d)", attempt, v.command_retries)
        s.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        if await s.until(placed, v.command_retry_interval_s):
            return
        s.stats["origin_missing"] += 1
    log.error("no GPS_GLOBAL_ORIGIN after %d requests: the lat/lon target cannot be placed; "
              "nothing engaged, listening for one", v.command_retries)
    await s.until(placed)


def place_target(s: VehicleSession, loop: ControlLoop, tgt: Target) -> None:
    """This vehicle's frame from its GPS origin, with its autopilot's own projection: lat/lon targets and fixes placed."""
    o, pr = s.origin, s.profile
    if o is None or pr is None:
        return
    proj = geo.PROJECTIONS[pr.projection]
    loop.set_origin(lambda lat_deg, lon_deg: proj.forward(o.lat_deg, o.lon_deg, lat_deg, lon_deg),
                    lambda north_m, east_m: proj.inverse(o.lat_deg, o.lon_deg, north_m, east_m))
    if tgt.lat_deg is None or tgt.lon_deg is None:  # not a geodetic target
        return
    n, e = proj.forward(o.lat_deg, o.lon_deg, tgt.lat_deg, tgt.lon_deg)
    log.info("target %.7f, %.7f is %.2f m north, %.2f m east of this vehicle's origin %.7f, %.7f (%s projection)",
             tgt.lat_deg, tgt.lon_deg, n, e, o.lat_deg, o.lon_deg, pr.projection)
