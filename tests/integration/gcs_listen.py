"""A ground station's ear: listen to one vehicle's GCS stream for a while, print what it said as JSON.

    python -m tests.integration.gcs_listen [--port 14550] [--sysid 1] [--seconds 5] [--until-modes A,B,...]

``tests/integration/test_systemd_boot.py`` runs it in the booted container's
network namespace (``nsenter --net=/proc/<init>/ns/net``), where the
``sim-vehicle@1`` unit streams its truth (HEARTBEAT, LOCAL_POSITION_NED) to
127.0.0.1:14550 as a vehicle streams to a ground station. What it prints is the
vehicle's side of the story, not the daemon's: mode and arming from the
autopilot's HEARTBEAT, the true position. It stops after ``--seconds``, at
SIGTERM/SIGINT, or (``--until-modes``) once the modes it heard, each change
counted once, have gone through the ones given, and prints one JSON object:

    {"heartbeats": [[wall_s, autopilot, custom_mode, mode_name, armed], ...],
     "positions": [[time_boot_s, north_m, east_m, down_m, vn_m_s, ve_m_s], ...]}

``wall_s`` counts from the start of the listener.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import time

from companion.autopilots import mode_name
from companion.link.codec import Codec, Heartbeat, LocalPosition


def _went_through(changes: list[str], modes: list[str]) -> bool:
    """``modes`` is a subsequence of ``changes``."""
    it = iter(changes)
    return all(m in it for m in modes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs_listen")
    p.add_argument("--port", type=int, default=14550)
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--seconds", type=float, default=5.0, help="the longest it listens")
    p.add_argument("--until-modes", default="", help="stop once the mode changes heard include these, in order")
    args = p.parse_args(argv)
    until = [m for m in args.until_modes.split(",") if m]
    stop = False

    def on_signal(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", args.port))
    sock.settimeout(0.2)
    print("listening", file=sys.stderr, flush=True)  # the caller may wait for this before acting
    codec = Codec(255, 190)
    heartbeats, positions = [], []
    changes: list[str] = []
    t0 = time.monotonic()
    while not stop and time.monotonic() - t0 < args.seconds and not (until and _went_through(changes, until)):
        try:
            data = sock.recv(65536)
        except (TimeoutError, InterruptedError):
            continue
        for m in codec.decode(data):
            if getattr(m, "sysid", None) != args.sysid:
                continue
            if isinstance(m, Heartbeat):
                name = mode_name(m.autopilot, m.custom_mode)
                heartbeats.append([round(time.monotonic() - t0, 3), m.autopilot, m.custom_mode, name, m.armed])
                if not changes or changes[-1] != name:
                    changes.append(name)
            elif isinstance(m, LocalPosition):
                positions.append([m.time_boot_ms / 1000.0, m.north_m, m.east_m, m.down_m, m.vn_m_s, m.ve_m_s])
    sock.close()
    json.dump({"heartbeats": heartbeats, "positions": positions}, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
