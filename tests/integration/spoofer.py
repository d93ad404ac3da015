"""An attacker on the team bus (a separate process in the spoof tests).

    python -m tests.integration.spoofer --bus-port P [--team NAME] [--rate-hz 20] [--replay-after-s 1] --out FILE

It listens on the team port like a teammate (capturing every genuine frame)
and broadcasts, each cycle:

* ``unsigned``: an unsigned DEBUG_VECT share claiming to be teammate 4, placed
  opposite teammate 1 (a 4th member would spread the team to 2pi/4);
* ``unsigned_impersonation``: an unsigned share claiming to be teammate 2 at a
  wrong angle, with a sender clock far ahead (accepted, it would also lock the
  real teammate 2 out of the table as "out of order");
* ``wrong_key``: a share signed with a key of its own, claiming to be teammate 5;
* ``replayed``: genuine signed frames it captured at least ``--replay-after-s``
  earlier, sent again unchanged (their signing timestamps are old by then).

On SIGTERM/SIGINT it writes what it sent, by kind, as JSON to ``--out``.
It does not know the team key.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import secrets
import signal
import socket
import time

from companion.link.codec import MAV_COMP_ID_ONBOARD_COMPUTER, Codec, TeamShare


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--bus-port", type=int, required=True)
    p.add_argument("--broadcast", default="127.255.255.255")
    p.add_argument("--team", default="encircle")
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--replay-after-s", type=float, default=1.0)
    p.add_argument("--replays-per-cycle", type=int, default=3)
    p.add_argument("--out", required=True)
    a = p.parse_args()

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
    sock.bind(("0.0.0.0", a.bus_port))
    sock.setblocking(False)
    dest = (a.broadcast, a.bus_port)

    listener = Codec(250, 1)  # no key: reads signed frames without checking them
    fake4 = Codec(4, MAV_COMP_ID_ONBOARD_COMPUTER)
    fake2 = Codec(2, MAV_COMP_ID_ONBOARD_COMPUTER)
    fake5 = Codec(5, MAV_COMP_ID_ONBOARD_COMPUTER, secrets.token_bytes(32), link_id=1)
    own = {fake4.sysid, fake5.sysid}
    captured: collections.deque[tuple[float, bytes]] = collections.deque(maxlen=2000)
    seen: set[bytes] = set()
    angle1 = 0.0
    sent: collections.Counter[str] = collections.Counter()
    stop = False

    def on_signal(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    period = 1.0 / a.rate_hz
    t0 = time.monotonic()
    next_t = t0
    while not stop:
        now = time.monotonic()
        while True:  # drain: capture the genuine frames (our own echoes excluded)
            try:
                data, _ = sock.recvfrom(65536)
            except BlockingIOError:
                break
            msgs = listener.decode(data)
            shares = [m for m in msgs if isinstance(m, TeamShare)]
            if shares and shares[0].sysid not in own and data[2] & 0x01 and data not in seen:
                seen.add(data)  # our own replays come back to us too: capture each frame once
                captured.append((now, data))
                if shares[0].sysid == 1:
                    angle1 = shares[0].angle_rad
        if now >= next_t:
            next_t += period
            usec = int((now - t0) * 1e6) + 1
            try:
                sock.sendto(fake4.team_share(a.team, usec, _wrap(angle1 + math.pi), 0.15, 2.0), dest)
                sent["unsigned"] += 1
                sock.sendto(fake2.team_share(a.team, 2**62 + usec, _wrap(angle1 + 0.3), 0.15, 2.0), dest)
                sent["unsigned_impersonation"] += 1
                sock.sendto(fake5.team_share(a.team, usec, _wrap(angle1 + math.pi / 2), 0.15, 2.0), dest)
                sent["wrong_key"] += 1
                old = [f for t, f in captured if now - t >= a.replay_after_s]
                for f in old[-a.replays_per_cycle:]:
                    sock.sendto(f, dest)
                    sent["replayed"] += 1
            except OSError:
                sent["send_errors"] += 1
        time.sleep(max(0.0, min(next_t - time.monotonic(), 0.01)))
    sock.close()
    sent["captured"] = len(captured)
    text = json.dumps(dict(sent))
    tmp = a.out + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, a.out)
    print("spoofer sent " + text, flush=True)


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


if __name__ == "__main__":
    main()
