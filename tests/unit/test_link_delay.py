"""The vehicle link's delay from TIMESYNC (companion.link.latency), and its bytes (companion.link.codec)."""

import pytest

from companion.link.codec import Codec, Timesync
from companion.link.latency import NS_PER_MS, LinkDelay


def answer(ld: LinkDelay, sample_ms: int, arrived_ms: float) -> float | None:
    ts1 = ld.request(sample_ms)
    assert ts1 is not None
    return ld.on_reply(int(arrived_ms * NS_PER_MS), ts1)


def test_the_delay_is_the_vehicle_clock_at_the_request_less_the_sample_time():
    ld = LinkDelay()
    assert ld.delay_s is None
    assert answer(ld, 10_000, 10_112.5) == pytest.approx(0.1125)
    assert ld.delay_s == pytest.approx(0.1125) and ld.replies == 1


def test_one_request_per_interval_of_vehicle_time_and_again_after_the_clock_goes_back():
    ld = LinkDelay(interval_ms=1000)
    assert ld.request(5000) is not None
    assert ld.request(5999) is None
    assert ld.request(6000) is not None
    assert ld.request(100) is not None  # the clock went back (a reboot): not "within the interval"


def test_the_median_of_the_recent_replies_ignores_one_late_trip():
    ld = LinkDelay(interval_ms=1, window=5)
    for k, d_ms in enumerate([100, 104, 98, 600, 102]):
        answer(ld, 1000 + 10 * k, 1000 + 10 * k + d_ms)
    assert ld.delay_s == pytest.approx(0.102)


def test_a_reply_to_no_request_of_ours_or_an_implausible_one_is_counted_and_dropped():
    ld = LinkDelay(max_s=1.0)
    assert ld.on_reply(5 * 10**9, 123) is None  # another program's request, answered on our link
    ts1 = ld.request(2000)
    assert ld.on_reply(1_900 * NS_PER_MS, ts1) is None  # well before the sample: not a delay
    assert ld.on_reply(2_100 * NS_PER_MS, ts1) is None  # answered already
    ts1 = ld.request(4000)
    assert ld.on_reply(6_000 * NS_PER_MS, ts1) is None  # 2 s: no link is that slow while it flies
    assert dict(ld.dropped) == {"timesync_not_ours": 2, "timesync_implausible": 2}
    assert ld.delay_s is None


def test_a_restart_forgets_the_requests_in_flight_and_the_delays():
    ld = LinkDelay()
    answer(ld, 1000, 1050)
    ts1 = ld.request(3000)
    ld.restart()
    assert ld.delay_s is None
    assert ld.on_reply(3_050 * NS_PER_MS, ts1) is None


def test_timesync_bytes_round_trip():
    ours, fc = Codec(1, 191), Codec(1, 1)
    (req,) = fc.decode(ours.timesync(0, 12_345 * NS_PER_MS))
    assert req == Timesync(1, 191, 0, 12_345 * NS_PER_MS)
    (rep,) = ours.decode(fc.timesync(12_400 * NS_PER_MS, req.ts1_ns))
    assert rep == Timesync(1, 1, 12_400 * NS_PER_MS, 12_345 * NS_PER_MS)


def test_a_reply_stamped_a_few_ms_before_the_sample_is_a_delay_of_zero():
    """ArduPilot stamps a request with when it began to arrive, reckoned back from the baud rate."""
    ld = LinkDelay(interval_ms=1)
    assert answer(ld, 45_734, 45_732.687) == 0.0
    assert answer(ld, 46_734, 46_740.617) == pytest.approx(0.006617)
    assert ld.replies == 2 and not ld.dropped


def test_the_session_takes_the_flight_controllers_reply_only():
    """A gimbal or camera with the vehicle's sysid answers with its own clock: counted, not a delay."""
    import asyncio

    from companion.clock import FakeClock
    from companion.link.codec import M
    from companion.vehicle import VehicleSession
    from tests.bench import CFG

    sent: list[bytes] = []
    session = VehicleSession(1, CFG.vehicle, Codec(1, 191), sent.append, FakeClock(), asyncio.Event())
    fc, gimbal = Codec(1, 1), Codec(1, 154)
    session.on_data(fc.local_position(5000, 1.0, 2.0, -2.0, 0.0, 0.0, 0.0))
    session.request_timesync(4000)
    (early,) = [m for m in Codec(1, 1).decode(b"".join(sent)) if isinstance(m, Timesync)]
    session.on_data(fc.timesync(4_010 * NS_PER_MS, early.ts1_ns))  # no HEARTBEAT yet: whose component?
    assert session.link_delay.delay_s is None and session.stats["timesync_not_autopilot"] == 1
    sent.clear()
    session.on_data(fc.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4))
    session.request_timesync(5000)
    session.request_timesync(5500)  # within the second: not sent
    (req,) = [m for m in Codec(1, 1).decode(b"".join(sent)) if isinstance(m, Timesync)]
    assert req.tc1_ns == 0 and req.ts1_ns == 5000 * NS_PER_MS
    session.on_data(gimbal.timesync(777 * NS_PER_MS, req.ts1_ns))
    assert session.link_delay.delay_s is None and session.stats["timesync_not_autopilot"] == 2
    session.on_data(fc.timesync(5_012 * NS_PER_MS, req.ts1_ns))
    assert session.link_delay.delay_s == pytest.approx(0.012)
    session.on_data(fc.timesync(0, 42))  # the autopilot's own request: nothing to do, nothing counted
    assert session.stats["timesync_not_autopilot"] == 2 and not session.link_delay.dropped


def test_a_request_never_answered_is_counted_when_it_is_given_up():
    ld = LinkDelay(interval_ms=1, pending_max=3)
    for k in range(5):
        ld.request(1000 + k)
    assert ld.dropped["timesync_unanswered"] == 2


def test_the_newest_reply_says_how_fresh_the_estimate_is():
    ld = LinkDelay(interval_ms=1)
    answer(ld, 1000, 1010)
    late = ld.request(3000)
    answer(ld, 2000, 2010)
    ld.on_reply(3_010 * NS_PER_MS, late)
    assert ld.last_reply_sample_ms == 3000
