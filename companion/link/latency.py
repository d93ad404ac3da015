"""The vehicle link's delay, measured with TIMESYNC: from a position sample to the vehicle acting on it.

What the daemon computes from a LOCAL_POSITION_NED stamped ``t`` (the vehicle's clock) reaches the
vehicle some time later: the sample's trip down the link, the daemon's own queueing and compute
(longer on a loaded host), and the setpoint's trip up.  The disturbance observer needs that delay
to compare a velocity change with the input the vehicle really flew (``companion.control.disturbance``).

How: right after sending the setpoint of a control tick, the daemon sends TIMESYNC with ``tc1`` 0
and ``ts1`` = that tick's sample time in ns.  The autopilot answers at once with ``tc1`` = its own
clock when the request arrived (PX4: ``hrt_absolute_time``, ArduPilot: ``micros64``; the clock of
``time_boot_ms``) and ``ts1`` echoed.  The request went up the link just behind the setpoint, so
``tc1 - ts1`` is the delay, in vehicle time, without knowing the link's own clock or an emulator's
speed-up.  The reply's own trip back does not enter it.

The first setpoint that carries a control step's output may go out a sample or more after the
step (the stream and control deadlines drift apart through a lost sample, or a setpoint rate that
does not divide the control period): the request follows that setpoint, stamped with the step's
sample, so the wait is in the delay.

The estimate is the median of the last ``window`` replies (a lost or late reply, the jitter of one
trip, cannot move it); ``None`` until the first.  A reply that echoes no request of ours (another
program's, an old one) or gives a delay outside ``[-early_s, max_s]`` is counted and dropped.  A
slightly negative one is taken as 0: ArduPilot stamps a request with when it began to arrive,
reckoned back from the port's baud rate (``receive_time_constraint_us``), and on a fast link that
comes out a few ms before the sample (measured on ArduCopter SITL: down to -3.8 ms).  A request
still unanswered when ``pending_max`` newer ones are in flight is counted (``timesync_unanswered``);
the estimate then stays the last one, and the daemon's status line says how old it is.

Pure: no sockets, no clocks; the caller gives vehicle milliseconds.
"""

from __future__ import annotations

import statistics
from collections import Counter, deque

NS_PER_MS = 1_000_000


class LinkDelay:
    def __init__(self, interval_ms: int = 1000, window: int = 9, max_s: float = 1.0, early_s: float = 0.05,
                 pending_max: int = 8) -> None:
        self.interval_ms = interval_ms  # at most one request per this much vehicle time
        self.max_s = max_s  # a longer delay is no reply to a request in flight: dropped
        self.early_s = early_s  # a reply stamped up to this much before the sample: a delay of 0
        self.dropped: Counter[str] = Counter()
        self.replies = 0
        self._recent_s: deque[float] = deque(maxlen=window)
        self._median_s: float | None = None
        self._pending: deque[int] = deque(maxlen=pending_max)  # ts1 of requests not answered yet
        self._last_request_ms: int | None = None
        self.last_reply_sample_ms: int | None = None  # the sample time of the newest request answered

    @property
    def delay_s(self) -> float | None:
        """The median of the recent delays [s], or None before the first reply."""
        return self._median_s

    def request(self, sample_ms: int) -> int | None:
        """The ``ts1`` [ns] to send after the setpoint computed from the sample ``sample_ms``, or None when not due."""
        last = self._last_request_ms
        if last is not None and 0 <= sample_ms - last < self.interval_ms:
            return None
        self._last_request_ms = sample_ms
        ts1 = sample_ms * NS_PER_MS
        if ts1 <= 0:
            return None  # 0 would read as "no stamp"
        if len(self._pending) == self._pending.maxlen:
            self.dropped["timesync_unanswered"] += 1  # the oldest request in flight is given up
        self._pending.append(ts1)
        return ts1

    def on_reply(self, tc1_ns: int, ts1_ns: int) -> float | None:
        """A TIMESYNC reply (``tc1_ns`` != 0): the delay it measured [s], or None (counted)."""
        if ts1_ns not in self._pending:
            self.dropped["timesync_not_ours"] += 1
            return None
        self._pending.remove(ts1_ns)
        delay_s = (tc1_ns - ts1_ns) / 1e9
        if not -self.early_s <= delay_s <= self.max_s:
            self.dropped["timesync_implausible"] += 1
            return None
        delay_s = max(delay_s, 0.0)
        self.replies += 1
        self._recent_s.append(delay_s)
        self._median_s = statistics.median(self._recent_s)
        self.last_reply_sample_ms = max(ts1_ns // NS_PER_MS, self.last_reply_sample_ms or 0)
        return delay_s

    def restart(self) -> None:
        """The vehicle's clock went back (a reboot): its old stamps mean nothing."""
        self._pending.clear()
        self._recent_s.clear()
        self._median_s = None
        self._last_request_ms = None
        self.last_reply_sample_ms = None
