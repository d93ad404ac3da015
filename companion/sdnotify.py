"""systemd's service notification protocol, in pure Python, and what the watchdog vouches for.

``Notifier`` sends ``sd_notify(3)`` datagrams (``READY=1``, ``STATUS=...``,
``WATCHDOG=1``, ``STOPPING=1``) to the AF_UNIX socket named by
``$NOTIFY_SOCKET`` (a path, or ``@name`` for an abstract socket).  Without
that variable (not started by systemd as ``Type=notify``) every call is a
no-op.  A failed send is counted and logged once, never raised: the
service manager going away must not take the daemon down.

The watchdog interval comes from ``$WATCHDOG_USEC``; it is ours only if
``$WATCHDOG_PID`` is unset or names this process.

``ControlHealth`` is the gate for the ``WATCHDOG=1`` pings: the daemon pings
from a task on the same event loop as its control ticks (so a blocked loop
stops the pings by itself), and only while the control path is alive: once
telemetry has moved the vehicle clock on by more than ``bound_ms`` since the
control tick count last changed, the ticks are stuck and the pings stop, so
systemd restarts the service.  A vehicle that sends nothing is not a stuck
daemon (a restart would not help): the vehicle clock then stands still and
the gate stays open.
"""

from __future__ import annotations

import logging
import os
import socket
from typing import Mapping

log = logging.getLogger(__name__)


def watchdog_interval_s(environ: Mapping[str, str]) -> float | None:
    """systemd's watchdog timeout for this process (``WatchdogSec=``), or None."""
    usec, pid = environ.get("WATCHDOG_USEC", ""), environ.get("WATCHDOG_PID", "")
    try:
        timeout_us = int(usec)
        if pid and int(pid) != os.getpid():
            return None  # meant for another process (e.g. our parent)
    except ValueError:
        return None
    return timeout_us / 1e6 if timeout_us > 0 else None


class Notifier:
    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self.address: str | None = None
        if addr.startswith("@"):
            self.address = "\0" + addr[1:]  # abstract namespace
        elif addr.startswith("/"):
            self.address = addr
        elif addr:
            log.warning("NOTIFY_SOCKET=%r is not a unix socket path or @name: not notifying systemd", addr)
        self.watchdog_interval_s = watchdog_interval_s(env) if self.address else None
        self.sent = 0
        self.errors = 0
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, *assignments: str) -> bool:
        """Send ``VAR=value`` lines in one datagram; True if it went out."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto("\n".join(assignments).encode("utf-8", "replace"), self.address)
        except OSError as exc:
            self.errors += 1
            if self.errors == 1:
                log.warning("cannot notify systemd on %r: %s (counted; the daemon sends its STATUS again)", self.address.replace("\0", "@"), exc)
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class ControlHealth:
    """Open while control ticks keep up with the vehicle clock (see the module docstring)."""

    def __init__(self, bound_ms: int) -> None:
        self.bound_ms = bound_ms
        self._ticks: int | None = None
        self._since_ms = 0  # vehicle clock when the tick count was last seen to change

    def check(self, vehicle_time_ms: int | None, control_ticks: int) -> bool:
        if vehicle_time_ms is None:
            return True  # no telemetry yet: waiting for the vehicle is healthy
        if self._ticks is None or control_ticks != self._ticks or vehicle_time_ms < self._since_ms:
            # ticks moved on (or first look, or the vehicle rebooted: its clock went back)
            self._ticks, self._since_ms = control_ticks, vehicle_time_ms
            return True
        return vehicle_time_ms - self._since_ms <= self.bound_ms
