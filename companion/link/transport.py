"""asyncio transports for MAVLink bytes: vehicle link (udpin/udpout/tcp/serial), team bus, tlog.

URLs (as in pymavlink, the subset a companion needs):

* ``udpin:HOST:PORT``  listen on HOST:PORT, reply to whoever sent last (PX4 SITL offboard
  port, ``sim-vehicle``).  Cannot send before something was received.
* ``udpout:HOST:PORT`` send to HOST:PORT from an ephemeral port, receive replies there.
* ``tcp:HOST:PORT``    TCP client (reconnects with back-off).
* ``serial:DEVICE[:BAUD]`` a UART, e.g. ``serial:/dev/ttyAMA0:921600`` (raw termios, no extra
  dependency; default 57600 baud).

Every transport calls ``on_data(bytes, stream: bool)`` for what arrives; ``stream`` is
True for byte streams (TCP, serial) where frames may span reads.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import socket
import struct
import termios
import time
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from companion.link.impair import Impairer, TeamBusFaults

log = logging.getLogger(__name__)

OnData = Callable[[bytes, bool], None]


class LinkError(ValueError):
    pass


@dataclass(frozen=True)
class Endpoint:
    kind: str  # udpin | udpout | tcp | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600


_BAUDS = {b: getattr(termios, f"B{b}") for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000, 3000000) if hasattr(termios, f"B{b}")}


def parse_url(url: str) -> Endpoint:
    kind, _, rest = url.partition(":")
    if kind in ("udpin", "udpout", "tcp"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise LinkError(f"{url!r}: expected {kind}:HOST:PORT with a port 1-65535")
        return Endpoint(kind, host=host, port=int(port))
    if kind == "serial":
        device, _, baud = rest.partition(":")
        if not device:
            raise LinkError(f"{url!r}: expected serial:DEVICE[:BAUD]")
        b = int(baud) if baud.isdigit() else 57600 if not baud else -1
        if b not in _BAUDS:
            raise LinkError(f"{url!r}: unsupported baud rate {baud!r} (one of {', '.join(map(str, _BAUDS))})")
        return Endpoint("serial", device=device, baud=b)
    raise LinkError(f"{url!r}: unknown link type {kind!r} (expected udpin:, udpout:, tcp: or serial:)")


class Link:
    """Base: ``send`` never blocks or raises; it returns whether the bytes went out
    (failures are counted in ``tx_errors`` / ``tx_dropped_no_peer``)."""

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.tx_errors = 0
        self.tx_dropped_no_peer = 0
        self.rx_bytes = 0
        self.tx_bytes = 0

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        if not self.connected:
            self.tx_dropped_no_peer += 1
            return False
        try:
            n = self._write(data)
        except (OSError, RuntimeError):  # BlockingIOError: UART buffer full; RuntimeError: a closing TCP transport
            self.tx_errors += 1
            return False
        self.tx_bytes += n
        if n < len(data):
            self.tx_errors += 1  # partly written: the frame is cut (a newer setpoint follows)
            return False
        return True

    def _write(self, data: bytes) -> int:
        """Hand ``data`` to the OS; the number of bytes taken."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    @property
    def connected(self) -> bool:
        """Whether ``send`` has somewhere to send to."""
        raise NotImplementedError


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: "UdpLink") -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr) -> None:
        self.link._received(data, addr)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        self.link.tx_errors += 1


class UdpLink(Link):
    # A pinned udpin peer silent this long is released (the autopilot restarted on a new port).
    RELEASE_PEER_AFTER_S = 5.0

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        super().__init__(endpoint, on_data)
        self._transport: asyncio.DatagramTransport | None = None
        self.peer: tuple[str, int] | None = None if endpoint.kind == "udpin" else (endpoint.host, endpoint.port)
        self._pinned: tuple[str, int] | None = None
        self._pinned_heard = 0.0
        self.rx_other_peer = 0

    def pin_peer(self) -> None:
        """Keep replying to the current peer only (call once its datagram proved to be the vehicle).

        Without this a ``udpin`` link answers whoever sent last, so one stray
        datagram on the vehicle port would redirect the setpoint stream.
        """
        if self.endpoint.kind == "udpin" and self.peer is not None and self._pinned is None:
            self._pinned = self.peer
            self._pinned_heard = time.monotonic()
            log.info("vehicle link pinned to %s:%d", *self._pinned)

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        if ep.kind == "udpin":
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=(ep.host, ep.port), family=socket.AF_INET
            )
        else:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=("0.0.0.0", 0), family=socket.AF_INET
            )

    @property
    def local_address(self) -> tuple[str, int]:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")

    def _received(self, data: bytes, addr) -> None:
        if self._pinned is not None:
            now = time.monotonic()
            if addr == self._pinned:
                self._pinned_heard = now
            elif now - self._pinned_heard < self.RELEASE_PEER_AFTER_S:
                self.rx_other_peer += 1  # not our vehicle: dropped, counted
                return
            else:
                log.warning("vehicle %s:%d silent for %.0f s: accepting %s:%d", *self._pinned, now - self._pinned_heard, *addr)
                self._pinned = None
        self.rx_bytes += len(data)
        if self.endpoint.kind == "udpin":
            self.peer = addr
        self.on_data(data, False)

    def _write(self, data: bytes) -> int:
        assert self._transport is not None  # send() writes only when connected
        self._transport.sendto(data, self.peer)
        return len(data)

    @property
    def connected(self) -> bool:
        return self._transport is not None and self.peer is not None

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class TcpLink(Link):
    """TCP client that keeps reconnecting (1 s back-off) while open."""

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        super().__init__(endpoint, on_data)
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task | None = None

    async def open(self) -> None:
        self._task = asyncio.create_task(self._run(), name="tcp-link")

    async def _run(self) -> None:
        ep = self.endpoint
        while True:
            try:
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
            except OSError as exc:
                log.warning("tcp %s:%d: %s; retrying in 1 s", ep.host, ep.port, exc.strerror or exc)
                await asyncio.sleep(1.0)
                continue
            self._writer = writer
            log.info("tcp %s:%d connected", ep.host, ep.port)
            try:
                while data := await reader.read(4096):
                    self.rx_bytes += len(data)
                    self.on_data(data, True)
            except OSError as exc:
                log.warning("tcp %s:%d: %s", ep.host, ep.port, exc)
            finally:
                self._writer = None
                writer.close()
            await asyncio.sleep(1.0)

    def _write(self, data: bytes) -> int:
        assert self._writer is not None  # send() writes only when connected
        self._writer.write(data)
        return len(data)

    @property
    def connected(self) -> bool:
        return self._writer is not None

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self._writer is not None:
            self._writer.close()


class SerialLink(Link):
    """A UART in raw mode, read with ``loop.add_reader`` (no thread, no pyserial)."""

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        super().__init__(endpoint, on_data)
        self._fd: int | None = None
        self._pending = bytearray()

    async def open(self) -> None:
        ep = self.endpoint
        try:
            fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"serial {ep.device}: {exc.strerror}") from None
        if os.isatty(fd):
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[4] = attrs[5] = _BAUDS[ep.baud]  # ispeed, ospeed
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        self._fd = fd
        asyncio.get_running_loop().add_reader(fd, self._readable)

    def _readable(self) -> None:
        assert self._fd is not None  # read only while open: close() removes the reader
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EBADF):  # device gone (USB unplugged, pty closed)
                log.error("serial %s: %s", self.endpoint.device, exc.strerror)
                self.close()
            return
        if data:
            self.rx_bytes += len(data)
            self.on_data(data, True)

    def _write(self, data: bytes) -> int:
        assert self._fd is not None  # send() writes only when connected
        return os.write(self._fd, data)

    @property
    def connected(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        if self._fd is not None:
            try:
                asyncio.get_running_loop().remove_reader(self._fd)
            except RuntimeError:
                pass
            os.close(self._fd)
            self._fd = None


def make_link(url: str, on_data: OnData) -> Link:
    ep = parse_url(url)
    if ep.kind in ("udpin", "udpout"):
        return UdpLink(ep, on_data)
    if ep.kind == "tcp":
        return TcpLink(ep, on_data)
    return SerialLink(ep, on_data)


class _BusProtocol(asyncio.DatagramProtocol):
    def __init__(self, bus: "TeamBus") -> None:
        self.bus = bus

    def datagram_received(self, data: bytes, addr) -> None:
        self.bus.rx_bytes += len(data)
        if self.bus.rx_faults is not None:
            self.bus.rx_faults.submit(data, False)
        else:
            self.bus.on_data(data, False)

    def error_received(self, exc: Exception) -> None:
        self.bus.tx_errors += 1


class TeamBus:
    """UDP broadcast: every member binds the same port and sends to the broadcast address.

    On one host use 127.255.255.255; on a mesh, the subnet's broadcast address.
    Everyone (the sender included) receives every packet: filter by sysid.

    ``faults`` (a test/bench knob) impairs what is sent before the socket and
    what arrives before ``on_data`` (own echoes included); latency in wall
    time, blackout windows on ``clock()`` (the daemon's vehicle clock).
    """

    def __init__(self, broadcast_address: str, port: int, on_data: OnData, bind_address: str = "0.0.0.0",
                 faults: TeamBusFaults = TeamBusFaults(), clock: Callable[[], float | None] | None = None) -> None:
        self.broadcast_address, self.port, self.bind_address = broadcast_address, port, bind_address
        self.on_data = on_data
        self._transport: asyncio.DatagramTransport | None = None
        self.tx_errors = 0
        self.rx_bytes = 0
        self.tx_faults = Impairer.maybe(faults.tx, self._sendto, clock=clock, stream="team-tx")
        self.rx_faults = Impairer.maybe(faults.rx, lambda data, stream: self.on_data(data, stream), clock=clock, stream="team-rx")
        if self.tx_faults or self.rx_faults:
            log.warning("team bus faults injected: tx %s, rx %s", faults.tx.to_flag(), faults.rx.to_flag())

    async def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        sock.bind((self.bind_address, self.port))
        sock.setblocking(False)
        self._transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(lambda: _BusProtocol(self), sock=sock)

    def send(self, data: bytes) -> None:
        if self.tx_faults is not None:
            self.tx_faults.submit(data)
        else:
            self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        if self._transport is None:
            return
        try:
            self._transport.sendto(data, (self.broadcast_address, self.port))
        except OSError:
            self.tx_errors += 1

    def fault_counts(self) -> dict[str, dict[str, int]]:
        """What the injected faults did, per direction (empty on a clean bus)."""
        return {name: dict(imp.counts) for name, imp in (("tx", self.tx_faults), ("rx", self.rx_faults)) if imp is not None}

    def close(self) -> None:
        for imp in (self.tx_faults, self.rx_faults):
            if imp is not None:
                imp.close()
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class TlogWriter:
    """Standard .tlog: per MAVLink frame, an 8-byte big-endian UNIX time in microseconds, then the frame.

    Buffered, but handed to the OS at least every ``FLUSH_S``: a flight recorder must keep
    what led up to a crash (SIGKILL, an OOM kill), not lose its last 64 KiB.
    """

    FLUSH_S = 0.5

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("ab", buffering=64 * 1024)
        self.frames = 0
        self._flushed = time.monotonic()

    def write(self, frame: bytes) -> None:
        now = time.time()
        self._fh.write(struct.pack(">Q", int(now * 1e6)) + frame)
        self.frames += 1
        mono = time.monotonic()
        if mono - self._flushed >= self.FLUSH_S:
            self._fh.flush()
            self._flushed = mono

    def close(self) -> None:
        self._fh.flush()
        self._fh.close()
