"""The fault injector's decisions and statistics, on a virtual clock (no sockets, no waiting)."""

import asyncio
import heapq
import itertools

import pytest

from companion.link.impair import Blackout, Impairer, LinkFaults

N = 10_000


class VirtualTime:
    """A call_later on a virtual clock: ``run()`` fires the timers in time order."""

    def __init__(self) -> None:
        self.now_s = 0.0
        self._queue: list = []
        self._ids = itertools.count()

    def call_later(self, delay_s, callback, *args):
        assert delay_s >= 0.0
        entry = [self.now_s + delay_s, next(self._ids), callback, args, False]
        heapq.heappush(self._queue, entry)
        return _Handle(entry)

    def advance(self, dt_s: float) -> None:
        """Move the clock by ``dt_s``, firing every timer due on the way."""
        end = self.now_s + dt_s
        while self._queue and self._queue[0][0] <= end:
            when, _, cb, args, cancelled = heapq.heappop(self._queue)
            self.now_s = when
            if not cancelled:
                cb(*args)
        self.now_s = end


class _Handle:
    def __init__(self, entry) -> None:
        self.entry = entry

    def cancel(self) -> None:
        self.entry[4] = True


def run_stream(faults: LinkFaults, n: int = N, interval_s: float = 0.02, time_scale: float = 1.0, clock=None):
    """Submit datagrams 0..n-1 every ``interval_s``; return [(seq, submitted_s, delivered_s)] and the impairer."""
    vt = VirtualTime()
    sent: dict[int, float] = {}
    got: list[tuple[int, float, float]] = []
    imp = Impairer(faults, lambda seq: got.append((seq, sent[seq], vt.now_s)), time_scale=time_scale,
                   clock=(lambda: vt.now_s) if clock is None else clock, schedule=vt.call_later, stream="test")
    for seq in range(n):
        sent[seq] = vt.now_s
        imp.submit(seq)
        vt.advance(interval_s)
    vt.advance(10.0)  # everything in flight lands
    return got, imp


def test_clean_faults_are_inactive_and_make_no_impairer():
    assert not LinkFaults().active
    assert Impairer.maybe(LinkFaults(), print) is None
    assert Impairer.maybe(LinkFaults(loss_pct=1), print) is not None


def test_loss_fraction_within_tolerance():
    got, imp = run_stream(LinkFaults(loss_pct=20, seed=3))
    lost = N - len(got)
    # binomial: sigma = sqrt(0.2 * 0.8 / 1e4) = 0.4 %; 5 sigma
    assert abs(lost / N - 0.20) < 0.02
    assert imp.counts["dropped_loss"] == lost and imp.counts["submitted"] == N
    assert imp.counts["delivered"] == len(got)
    assert [s for s, _, _ in got] == sorted(s for s, _, _ in got)  # loss alone never reorders
    assert all(d == t for _, t, d in got)  # and adds no delay


def test_seeded_draws_repeat_and_streams_differ():
    a, _ = run_stream(LinkFaults(loss_pct=30, seed=1), n=2000)
    b, _ = run_stream(LinkFaults(loss_pct=30, seed=1), n=2000)
    c, _ = run_stream(LinkFaults(loss_pct=30, seed=2), n=2000)
    assert a == b
    assert [s for s, _, _ in a] != [s for s, _, _ in c]


def test_latency_and_jitter_stay_within_their_bounds():
    got, imp = run_stream(LinkFaults(latency_ms=50, jitter_ms=10))
    delays_ms = [(d - t) * 1000 for _, t, d in got]
    assert len(got) == N and imp.counts["delayed"] == N
    assert min(delays_ms) >= 40 - 1e-6 and max(delays_ms) <= 60 + 1e-6
    assert sum(delays_ms) / N == pytest.approx(50, abs=0.5)
    assert max(delays_ms) - min(delays_ms) > 19  # the jitter spans its range (uniform)
    # jitter of +-10 ms on datagrams 20 ms apart cannot reorder them
    assert imp.counts["delivered_out_of_order"] == 0


def test_jitter_wider_than_the_interval_reorders_and_is_counted():
    got, imp = run_stream(LinkFaults(latency_ms=50, jitter_ms=30), interval_s=0.01)
    order = [s for s, _, _ in got]
    inversions = sum(1 for a, b in zip(order, order[1:]) if b < a)
    assert inversions > 0 and imp.counts["delivered_out_of_order"] >= inversions


def test_latency_never_goes_negative():
    got, _ = run_stream(LinkFaults(latency_ms=5, jitter_ms=20), n=2000)
    assert min(d - t for _, t, d in got) >= 0.0


def test_time_scale_converts_emulator_time_to_wall_time():
    # sim-vehicle --speedup 4: 50 ms of vehicle time are 12.5 ms of wall time
    got, _ = run_stream(LinkFaults(latency_ms=50), n=100, time_scale=4.0)
    assert all((d - t) == pytest.approx(0.0125) for _, t, d in got)


def test_duplicates():
    got, imp = run_stream(LinkFaults(duplicate_pct=10, seed=5))
    seqs = [s for s, _, _ in got]
    extra = len(seqs) - len(set(seqs))
    assert extra == imp.counts["duplicated"]
    assert abs(extra / N - 0.10) < 0.015
    assert set(seqs) == set(range(N))


def test_reorder_holds_one_back_until_the_next_one_is_through():
    got, imp = run_stream(LinkFaults(reorder_pct=10, latency_ms=5, seed=9))
    order = [s for s, _, _ in got]
    assert sorted(order) == list(range(N))  # nothing lost
    held = imp.counts["held_for_reorder"]
    assert abs(held / N - 0.10) < 0.02
    # each held datagram comes right after its successor: a swapped adjacent pair
    swaps = [(a, b) for a, b in zip(order, order[1:]) if b < a]
    assert len(swaps) == held == imp.counts["delivered_out_of_order"]
    assert all(a == b + 1 for a, b in swaps)
    when = {s: d for s, _, d in got}
    assert all(when[b] == when[a] for a, b in swaps)  # released at its successor's delivery


def test_a_held_datagram_is_released_after_the_bound_if_nothing_follows():
    vt = VirtualTime()
    got = []
    imp = Impairer(LinkFaults(reorder_pct=100, latency_ms=10, reorder_hold_ms=40), lambda x: got.append((x, vt.now_s)),
                   schedule=vt.call_later)
    imp.submit("only")
    vt.advance(0.049)
    assert got == []
    vt.advance(0.002)
    assert got == [("only", pytest.approx(0.050))]


def test_blackout_drops_everything_inside_its_window_only():
    got, imp = run_stream(LinkFaults(blackouts=(Blackout(10.0, 12.0), Blackout(50.0, 50.5))), n=5000)
    times = [t for _, t, _ in got]
    assert not any(10.0 <= t < 12.0 or 50.0 <= t < 50.5 for t in times)
    assert imp.counts["dropped_blackout"] == 100 + 25  # 2 s and 0.5 s of 50 Hz
    assert len(got) == 5000 - 125


def test_blackouts_follow_the_given_clock_and_ignore_a_clock_not_yet_known():
    now = [None]
    got = []
    imp = Impairer(LinkFaults(blackouts=(Blackout(0.0, 5.0),)), got.append, clock=lambda: now[0])
    imp.submit(1)  # no vehicle clock yet: delivered
    now[0] = 1.0
    imp.submit(2)
    now[0] = 5.0
    imp.submit(3)
    assert got == [1, 3] and imp.counts["dropped_blackout"] == 1


def test_blackout_window_must_end_after_it_starts():
    with pytest.raises(ValueError, match="end_s must be after start_s"):
        Blackout(3.0, 3.0)


def test_close_stops_delivery():
    vt = VirtualTime()
    got = []
    imp = Impairer(LinkFaults(latency_ms=10), got.append, schedule=vt.call_later)
    imp.submit(1)
    imp.close()
    vt.advance(1.0)
    imp.submit(2)
    assert got == [] and imp.counts["dropped_closed"] == 2


def test_flag_text_round_trips():
    from companion.config import parse_faults_flag

    f = LinkFaults(loss_pct=20, latency_ms=12.5, jitter_ms=2.5, reorder_pct=1, seed=7, blackouts=(Blackout(1, 2), Blackout(3.5, 4)))
    assert parse_faults_flag(f.to_flag(), "--faults") == f
    assert LinkFaults().to_flag() == "none" and parse_faults_flag("none", "--faults") == LinkFaults()
    assert f.time_scaled(4.0) == LinkFaults(loss_pct=20, latency_ms=3.125, jitter_ms=0.625, reorder_pct=1, seed=7,
                                           reorder_hold_ms=25.0, blackouts=f.blackouts)


def test_default_schedule_is_the_running_loop():
    async def main():
        loop = asyncio.get_running_loop()
        got = []
        done = asyncio.Event()
        t0 = loop.time()
        imp = Impairer(LinkFaults(latency_ms=20), lambda x: (got.append((x, loop.time() - t0)), done.set()))
        imp.submit("a")
        assert got == []
        await asyncio.wait_for(done.wait(), 5.0)
        return got

    got = asyncio.run(main())
    assert got[0][0] == "a" and got[0][1] >= 0.02 - 1e-3  # never early (a loaded host may make it late)
