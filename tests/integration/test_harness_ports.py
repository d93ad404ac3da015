"""The test ports: never in the kernel's ephemeral range, never shared between xdist workers.

A fresh-clone run once failed with a daemon's "Address already in use": ``free_udp_ports`` had
probed a block in 20000-60000, half of it the ephemeral range (32768-60999 here), where any socket
bound to port 0 on the host (another worker's peers and emulators) may land between the probe and
the daemon's bind.
"""

import socket

import pytest

from tests.integration.harness import PORTS_LOW, ephemeral_range, free_udp_ports, port_window


def ephemeral_low() -> int:
    return ephemeral_range()[0]


def test_each_workers_window_lies_below_the_ephemeral_range_and_apart_from_the_others():
    if ephemeral_low() < PORTS_LOW + 4000:
        pytest.skip(f"this host's ephemeral range starts at {ephemeral_low()}: the windows lie above it")
    windows = [port_window(f"gw{k}", 3) for k in range(3)]
    assert windows[0][0] == PORTS_LOW and all(hi <= ephemeral_low() for _, hi in windows)
    assert all(a[1] <= b[0] for a, b in zip(windows, windows[1:]))  # disjoint, in order
    assert all(hi - lo >= 1000 for lo, hi in windows)
    whole = port_window("master", 1)  # no xdist: the whole range
    assert whole[0] == PORTS_LOW and windows[-1][1] <= whole[1] <= min(ephemeral_low(), 32768)
    assert port_window("gw4", 3) == windows[1]  # a replacement worker takes a slice of the three, not a fourth


def test_successive_blocks_are_free_distinct_and_in_the_window():
    low, high = port_window()
    blocks = [free_udp_ports(24) for _ in range(5)]
    assert len(set(blocks)) == 5 and all(low <= b and b + 24 <= high for b in blocks)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # what was handed out can be bound
        s.bind(("127.0.0.1", blocks[-1]))
