"""The daemon's wall clock, injected: the event loop's in flight, a fake one in tests.

Everything in the engagement policy that waits on wall time (command retries, telemetry
staleness, re-engage delays, the EKF-origin wait) asks its ``Clock``.  ``LoopClock`` is the
running event loop's monotonic clock; ``FakeClock`` only moves when a test says so, so a policy
test runs a minute of engagement in microseconds, deterministically, without a process or a socket.

``wait_any(events, timeout_s)`` returns when one of the asyncio events is set or ``timeout_s``
of this clock has passed, whichever is first; it never raises on timeout.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Iterable, Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic seconds."""

    async def wait_any(self, events: Iterable[asyncio.Event], timeout_s: float) -> None:
        """Until one of ``events`` is set or ``timeout_s`` have passed."""


async def _first_of(events: Iterable[asyncio.Event], extra: asyncio.Future | None, timeout_s: float | None) -> None:
    waiters: list[asyncio.Future] = [asyncio.ensure_future(e.wait()) for e in events]
    if extra is not None:
        waiters.append(extra)
    try:
        await asyncio.wait(waiters, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waiters:
            w.cancel()


class LoopClock:
    """The running event loop's clock (``loop.time()``, monotonic)."""

    def now(self) -> float:
        try:
            return asyncio.get_running_loop().time()
        except RuntimeError:  # outside a loop (a log line, a test): the same monotonic clock
            return time.monotonic()

    async def wait_any(self, events: Iterable[asyncio.Event], timeout_s: float) -> None:
        await _first_of(events, None, max(timeout_s, 0.0))


class FakeClock:
    """A clock that moves only with ``advance``; waits on it end when it passes their deadline."""

    def __init__(self, t0: float = 1000.0) -> None:
        self.t = t0
        self._timers: list[tuple[float, int, asyncio.Future]] = []
        self._seq = itertools.count()

    def now(self) -> float:
        return self.t

    async def wait_any(self, events: Iterable[asyncio.Event], timeout_s: float) -> None:
        fut = asyncio.get_running_loop().create_future()
        heapq.heappush(self._timers, (self.t + max(timeout_s, 0.0), next(self._seq), fut))
        if timeout_s <= 0:
            self._fire()
        await _first_of(events, fut, None)

    def _fire(self) -> None:
        while self._timers and self._timers[0][0] <= self.t:
            _, _, fut = heapq.heappop(self._timers)
            if not fut.done():
                fut.set_result(None)

    def advance(self, dt_s: float) -> None:
        self.t += dt_s
        self._fire()
