"""Fault injection on sim-vehicle's offboard link, seen from outside (real process, real UDP)."""

import json
import statistics
import time

import pytest

from companion.link.codec import M
from tests.integration.harness import Peer, free_udp_ports, wait_for

pytestmark = pytest.mark.timeout(120)
SYSID = 4
LOSS_DOWN, LATENCY_MS, LOSS_UP = 30, 100, 50


def final_stats(proc) -> dict:
    lines = [ln for ln in proc.log().splitlines() if ln.startswith("sim-vehicle stats ")]
    assert lines, "no final stats line:\n" + proc.log()[-3000:]
    return json.loads(lines[-1].removeprefix("sim-vehicle stats "))


def arrivals(peer: Peer) -> dict[int, float]:
    """time_boot_ms -> arrival (monotonic s) of every position the peer has seen."""
    with peer._lock:
        seen = peer.seen.get(SYSID)
        return {} if seen is None else {p.time_boot_ms: t for p, t in zip(seen.positions, seen.arrivals_s)}


def test_offboard_link_loses_and_delays_both_ways_while_the_gcs_link_stays_clean(procs):
    base = free_udp_ports(2)
    offboard, gcs = Peer(base), Peer(base + 1)
    try:
        v = procs.sim_vehicle(SYSID, base, "--downlink-faults", f"loss_pct={LOSS_DOWN},latency_ms={LATENCY_MS},seed=1",
                              "--uplink-faults", f"loss_pct={LOSS_UP},seed=2", gcs_port=base + 1)
        wait_for(lambda: len(gcs.get(SYSID).positions) >= 300, 30, "300 positions on the GCS link", watch=(v,))

        # Downlink: the same positions (by time_boot_ms) on both links, a share lost and later on the offboard one.
        g, o = arrivals(gcs), arrivals(offboard)
        stamps = sorted(g)
        judged = [ms for ms in stamps if ms <= stamps[-1] - 1000]  # what is surely no longer in flight
        assert len(judged) >= 200
        steps = [b - a for a, b in zip(stamps, stamps[1:])]
        assert max(steps) <= 21, f"the GCS link lost positions: steps up to {max(steps)} ms"  # 50 Hz (ms truncated)
        kept = [ms for ms in judged if ms in o]
        assert abs(1 - len(kept) / len(judged) - LOSS_DOWN / 100) < 0.12
        extra_s = statistics.median(o[ms] - g[ms] for ms in kept)
        assert extra_s >= 0.7 * LATENCY_MS / 1000  # never early; a stalled host only adds

        # Uplink: heartbeats into the offboard port, then a command acknowledged (so all were read).
        n_hb = 200
        for _ in range(n_hb):
            offboard.send(offboard.codec.heartbeat(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
        n_cmd = 0
        deadline = time.monotonic() + 20
        while not offboard.get(SYSID).acks and time.monotonic() < deadline:
            offboard.send(offboard.codec.command_long(SYSID, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION))
            n_cmd += 1
            try:
                wait_for(lambda: bool(offboard.get(SYSID).acks), 0.5, "an ack")
            except AssertionError:
                pass
        assert offboard.get(SYSID).acks, "no command got through the lossy link in 20 s"
        assert v.stop() == 0
    finally:
        offboard.close()
        gcs.close()

    st = final_stats(v)
    up, down = st["faults"]["uplink"], st["faults"]["downlink"]
    assert n_hb < up["submitted"] <= n_hb + n_cmd
    assert up["submitted"] == up["dropped_loss"] + up["delivered"]
    commands = sum(n for k, n in st["stats"].items() if k.startswith("cmd_"))
    assert st["stats"].get("heartbeats_in", 0) + commands == up["delivered"]
    assert abs(1 - st["stats"].get("heartbeats_in", 0) / n_hb - LOSS_UP / 100) < 0.15
    assert down["dropped_loss"] > 0 and down["delayed"] == down["submitted"] - down["dropped_loss"]


def test_offboard_link_duplicates_and_reorders_while_the_gcs_link_stays_clean(procs):
    """Duplication and reordering, for real: positions arrive twice and out of order on the
    impaired offboard link, exactly once and in order on the clean GCS link."""
    base = free_udp_ports(2)
    offboard, gcs = Peer(base), Peer(base + 1)
    try:
        v = procs.sim_vehicle(SYSID, base, "--downlink-faults", "duplicate_pct=20,reorder_pct=20,seed=3", gcs_port=base + 1)
        wait_for(lambda: len(arrivals(offboard)) >= 500, 30, "500 positions on the offboard link", watch=(v,))
        with offboard._lock:
            got = [p.time_boot_ms for p in offboard.seen[SYSID].positions]
        with gcs._lock:
            clean = [p.time_boot_ms for p in gcs.seen[SYSID].positions]
        assert v.stop() == 0
    finally:
        offboard.close()
        gcs.close()
    duplicates = len(got) - len(set(got))
    inversions = sum(1 for a, b in zip(got, got[1:]) if b < a)
    # 20 % each over >= 500 positions: ~100 of either; far from 0 with any seed
    assert duplicates >= 40 and inversions >= 40, (duplicates, inversions)
    assert len(clean) == len(set(clean)) and clean == sorted(clean)
    counters = final_stats(v)["faults"]["downlink"]
    assert counters["duplicated"] >= duplicates and counters["held_for_reorder"] >= 40, counters
