"""Fault injection for datagram links: loss, latency, jitter, duplication, reordering, blackouts.

A test and bench knob (the emulator's vehicle link, the daemon's team bus),
never on by default.  ``Impairer`` sits between whoever hands over a
datagram and whoever delivers it::

    imp = Impairer(LinkFaults(loss_pct=20, latency_ms=50), deliver)
    imp.submit(data, addr)       # later (or never, or twice): deliver(data, addr)

Decisions, per submitted datagram, in this order, from one seeded RNG:

1. inside a blackout window (on ``clock()``): dropped;
2. lost with probability ``loss_pct``;
3. duplicated with probability ``duplicate_pct`` (each copy is delayed independently);
4. each copy is delayed by ``latency_ms`` plus a uniform draw in
   [-``jitter_ms``, +``jitter_ms``] (never below 0); jitter larger than the
   interval between datagrams reorders them, as on a real network;
5. with probability ``reorder_pct`` a copy is held back instead (one at a
   time) and delivered right after the next datagram submitted after it, or,
   if none comes, ``reorder_hold_ms`` after its own delay.

Time base.  ``latency_ms``, ``jitter_ms`` and ``reorder_hold_ms`` are in the
time base of the faults; ``time_scale`` says how much faster than wall time
that runs (``sim-vehicle --speedup K``: 50 ms of vehicle time are 50/K ms of
wall time).  Blackout windows are compared with ``clock()`` (the emulator's
``t_s``, or the daemon's vehicle clock); without a clock they never apply.

What happened is counted by reason in ``counts``: submitted, dropped_blackout,
dropped_loss, duplicated, delayed (delivered through a timer),
held_for_reorder, delivered, delivered_out_of_order (a datagram submitted
after it was delivered first: jitter and holds both count), dropped_closed.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import random
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable

from companion.bounds import NonNeg, Percent

log = logging.getLogger(__name__)

# (delay_s, callback, *args) -> a handle with cancel(); asyncio's loop.call_later by default
Schedule = Callable[..., Any]


@dataclass(frozen=True)
class Blackout:
    """Everything is dropped for ``start_s <= clock() < end_s``."""

    start_s: NonNeg
    end_s: NonNeg

    def __post_init__(self) -> None:
        if not self.end_s > self.start_s:
            raise ValueError(f"end_s must be after start_s, got {self.start_s:g}..{self.end_s:g}")


@dataclass(frozen=True)
class LinkFaults:
    """Impairments of one direction of one link.  All zero: a clean link (no impairer at all)."""

    loss_pct: Percent = 0.0
    latency_ms: NonNeg = 0.0
    jitter_ms: NonNeg = 0.0  # uniform in [-jitter, +jitter] around latency_ms, floored at 0
    duplicate_pct: Percent = 0.0
    reorder_pct: Percent = 0.0
    reorder_hold_ms: NonNeg = 100.0  # a held datagram waits at most this long for the next one
    blackouts: tuple[Blackout, ...] = ()
    seed: int = 0

    @property
    def active(self) -> bool:
        return bool(self.loss_pct or self.latency_ms or self.jitter_ms or self.duplicate_pct or self.reorder_pct or self.blackouts)

    def time_scaled(self, speedup: float) -> "LinkFaults":
        """The same faults with latency, jitter and hold in wall time for a clock ``speedup`` x faster.

        Blackouts are left as they are: they are compared with a clock, not waited for.
        """
        return dataclasses.replace(
            self,
            latency_ms=self.latency_ms / speedup,
            jitter_ms=self.jitter_ms / speedup,
            reorder_hold_ms=self.reorder_hold_ms / speedup,
        )

    def to_flag(self) -> str:
        """The ``KEY=VALUE,...`` text that ``companion.config.parse_faults_flag`` reads back."""
        parts = [f"{f.name}={getattr(self, f.name)!r}" for f in dataclasses.fields(self)
                 if f.name != "blackouts" and getattr(self, f.name) != f.default]
        parts += [f"blackout={b.start_s!r}:{b.end_s!r}" for b in self.blackouts]
        return ",".join(parts) or "none"


@dataclass(frozen=True)
class VehicleLinkFaults:
    """The vehicle link's two directions: uplink = companion -> vehicle, downlink = vehicle -> companion."""

    uplink: LinkFaults = field(default_factory=LinkFaults)
    downlink: LinkFaults = field(default_factory=LinkFaults)


@dataclass(frozen=True)
class TeamBusFaults:
    """The team bus as one daemon sees it: tx before the socket, rx before decoding."""

    tx: LinkFaults = field(default_factory=LinkFaults)
    rx: LinkFaults = field(default_factory=LinkFaults)


class Impairer:
    def __init__(
        self,
        faults: LinkFaults,
        deliver: Callable[..., None],
        *,
        time_scale: float = 1.0,
        clock: Callable[[], float | None] | None = None,
        schedule: Schedule | None = None,
        stream: str = "",
    ) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale!r}")
        self.faults = faults
        self.deliver = deliver
        self.time_scale = time_scale
        self.clock = clock
        self._schedule = schedule
        # A string seed is hashed the same in every process (unlike hash()).
        self.rng = random.Random(f"{faults.seed}/{stream}")
        self.counts: Counter[str] = Counter()
        self._seq = 0
        self._delivered_max = -1
        self._held: tuple[int, tuple, Any] | None = None
        self.closed = False

    @classmethod
    def maybe(cls, faults: LinkFaults, deliver: Callable[..., None], **kw: Any) -> "Impairer | None":
        """An impairer, or None for a clean link (the caller then delivers directly)."""
        return cls(faults, deliver, **kw) if faults.active else None

    # -- decisions ---------------------------------------------------------------

    def submit(self, *args: Any) -> None:
        """Hand over one datagram (``args`` go to ``deliver`` unchanged)."""
        f, rng, counts = self.faults, self.rng, self.counts
        seq = self._seq
        self._seq += 1
        counts["submitted"] += 1
        if self.closed:
            counts["dropped_closed"] += 1
            return
        if f.blackouts and self.clock is not None:
            now = self.clock()
            if now is not None and any(b.start_s <= now < b.end_s for b in f.blackouts):
                counts["dropped_blackout"] += 1
                return
        if f.loss_pct and rng.random() * 100.0 < f.loss_pct:
            counts["dropped_loss"] += 1
            return
        copies = 1
        if f.duplicate_pct and rng.random() * 100.0 < f.duplicate_pct:
            counts["duplicated"] += 1
            copies = 2
        for _ in range(copies):
            delay_s = self._delay_s()
            if f.reorder_pct and self._held is None and rng.random() * 100.0 < f.reorder_pct:
                counts["held_for_reorder"] += 1
                hold_s = delay_s + f.reorder_hold_ms / 1000.0 / self.time_scale
                self._held = (seq, args, self._later(hold_s, self._release_held))
            elif delay_s > 0.0:
                counts["delayed"] += 1
                self._later(delay_s, self._deliver, seq, args)
            else:
                self._deliver(seq, args)

    def _delay_s(self) -> float:
        f = self.faults
        ms = f.latency_ms
        if f.jitter_ms:
            ms += self.rng.uniform(-f.jitter_ms, f.jitter_ms)
        return max(ms, 0.0) / 1000.0 / self.time_scale

    # -- delivery ----------------------------------------------------------------

    def _later(self, delay_s: float, callback: Callable[..., None], *args: Any) -> Any:
        if self._schedule is None:
            self._schedule = asyncio.get_running_loop().call_later
        return self._schedule(delay_s, callback, *args)

    def _deliver(self, seq: int, args: tuple) -> None:
        if self.closed:
            self.counts["dropped_closed"] += 1
            return
        if seq < self._delivered_max:
            self.counts["delivered_out_of_order"] += 1
        self._delivered_max = max(self._delivered_max, seq)
        self.counts["delivered"] += 1
        self.deliver(*args)
        held = self._held
        if held is not None and held[0] < seq:  # the next one is through: now the one held back
            self._held = None
            held[2].cancel()
            self._deliver(held[0], held[1])

    def _release_held(self) -> None:
        held, self._held = self._held, None
        if held is not None:
            self._deliver(held[0], held[1])

    def close(self) -> None:
        """Deliver nothing more (what is still in flight is counted as dropped_closed)."""
        self.closed = True
        if self._held is not None:
            self._held[2].cancel()
            self._held = None
            self.counts["dropped_closed"] += 1
