"""Bad input tried, nothing broken: Case 2 flown by 3 emulators + 3 daemons over real UDP while a
fuzzer (tests/integration/fuzzer.py, a separate process) sends >= 100,000 hostile datagrams to
the daemons' vehicle links and ports, the team bus and the emulators' sockets.

Then: every process is alive; no vehicle ever took a setpoint non-finite or farther than
``vehicle.max_setpoint_offset_m`` from itself, lost its setpoint stream or left OFFBOARD;
every category sent shows up in the receivers' counters, by reason (what the kernel dropped
from a full receive buffer, /proc/net/udp, is accounted for), and in the daemons' status
lines; and after the fuzz the formation meets Case 2's networked bounds.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time
from collections import Counter

import numpy as np
import pytest

from companion.lab import report
from companion.config import companion_yaml
from companion.lab.scenario import load_scenario
from tests.conftest import SCENARIOS
from tests.fuzz_frames import FORGED_LOG_LINE
from tests.integration.harness import REPO, Peer, cpu_seconds, final_stats, free_udp_ports, udp_socket_drops, wait_for

pytestmark = pytest.mark.xdist_group("team")  # the team runs, one after another on one worker (make test runs three)

SYSIDS = (1, 2, 3)
SPEEDUP = 4.0
COUNT = 100_000
# paced datagrams a second (floods come on top, at the socket's rate): the fuzz takes ~17 s of wall time
RATE_PER_S = 5000
SETTLE_S, AFTER_S = 10.0, 20.0  # vehicle seconds after the fuzz: allowed to settle, then judged (as the other 40 s team runs)
RADIUS_TOL_M, RATE_TOL_RAD_S, GAP_TOL_RAD = 0.05, 0.01, 0.05  # Case 2 over MAVLink (its swarm_requirements)
LIMIT_M = 5.0  # vehicle.max_setpoint_offset_m
# PX4's offboard-loss timeout (COM_OF_LOSS_T, 1 s) on the emulators' clock, scaled with the speed-up: the
# 1 s of wall time it gives a real vehicle.  Every vehicle's loop here has one more process in it (the
# relay) than a flight has, and a 2-core host that stalls a process for 250 ms (1 s at speed-up 4) must
# not turn a test of bad input into a test of the scheduler.  That no vehicle failed over is asserted.
LOSS_TIMEOUT_S = 1.0 * SPEEDUP


def latest_ms(gcs: Peer, s: int) -> int:
    p = gcs.get(s).position
    return -1 if p is None else p.time_boot_ms


def world_ms(gcs: Peer) -> int:
    """The slowest vehicle's latest sample (the emulators share one world clock)."""
    return min(latest_ms(gcs, s) for s in SYSIDS)


def resampled(gcs: Peer, t0_s: float, t1_s: float) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    grid = np.arange(t0_s, t1_s, 0.1)
    states = {}
    for s in SYSIDS:
        ps = sorted(gcs.get(s).positions, key=lambda p: p.time_boot_ms)
        t = np.array([p.time_boot_ms / 1000 for p in ps])
        x = np.array([(p.north_m, p.east_m, p.vn_m_s, p.ve_m_s) for p in ps])
        states[s] = np.column_stack([np.interp(grid, t, x[:, k]) for k in range(4)])
    return grid, states


def worst_errors(series: report.TeamSeries, mission, window: np.ndarray) -> dict[str, float]:
    return {"radius_m": float(np.max(np.abs(series.radius_m[:, window] - mission.radius_m))),
            "rate_rad_s": float(np.max(np.abs(series.rate_rad_s[:, window] - mission.rate_rad_s))),
            "gap_rad": float(np.max(np.abs(series.gap_ahead_rad[:, window] - 2 * math.pi / len(SYSIDS))))}


@pytest.mark.timeout(300)
def test_hostile_datagrams_break_nothing_and_the_formation_converges(procs, tmp_path):
    t_start = time.monotonic()
    sc = load_scenario(SCENARIOS / "case2.yaml")
    m = sc.mission
    base = free_udp_ports(10)
    dport = {s: base + i for i, s in enumerate(SYSIDS)}  # daemons' udpin vehicle ports
    rport = {s: base + 3 + i for i, s in enumerate(SYSIDS)}  # the relay's, where the emulators send
    gcs_relay, gcs_port, bus_port, inject_port = base + 6, base + 7, base + 8, base + 9
    gcs = Peer(gcs_port)
    try:
        ids, dports = ",".join(map(str, SYSIDS)), ",".join(str(dport[s]) for s in SYSIDS)
        relay = procs.spawn("relay", "-m", "tests.integration.fuzzer", "relay", "--sysids", ids, "--daemon-ports", dports,
                            "--relay-ports", ",".join(str(rport[s]) for s in SYSIDS), "--gcs-relay", f"{gcs_relay}:{gcs_port}",
                            "--inject-port", str(inject_port))
        fz = procs.spawn("fuzzer", "-m", "tests.integration.fuzzer", "fuzz", "--sysids", ids, "--daemon-ports", dports,
                         "--inject-port", str(inject_port), "--bus-port", str(bus_port), "--count", str(COUNT),
                         "--rate", str(RATE_PER_S))
        wait_for(lambda: "relay ready" in relay.log() and "fuzzer ready" in fz.log(), 60, "the relay and the fuzzer", watch=(relay, fz))
        world = tmp_path / "world.clock"
        sim_cfg = tmp_path / "sim_vehicle.yaml"
        # Case 2 as the paper flies it: the Qball plant and the position interface (sc.plant, sc.interface)
        sim_cfg.write_text(f"sim_vehicle:\n  model: {REPO / 'configs' / 'qball.yaml'}\n  plant: {sc.plant}\n"
                           f"  offboard: {{loss_timeout_s: {LOSS_TIMEOUT_S}}}\n")
        vehicles, daemons = {}, {}
        for idx, v in enumerate(sc.vehicles):
            n, e = v.start.position(m.target)
            vehicles[v.sysid] = procs.sim_vehicle(v.sysid, rport[v.sysid], f"--start={n!r},{e!r}", "--world", str(world), "--config", str(sim_cfg),
                                                  "--seed", str(idx), speedup=SPEEDUP, gcs_port=gcs_relay)
        mission = {"target": {"north_m": m.target.north_m, "east_m": m.target.east_m}, "radius_m": m.radius_m, "rate_rad_s": m.rate_rad_s}
        for s in SYSIDS:
            cfg = tmp_path / f"companion-{s}.yaml"
            cfg.write_text(companion_yaml(f"udpin:127.0.0.1:{dport[s]}", bus_port, model=str(REPO / "configs" / "qball.yaml"),
                                          control=str(REPO / "configs" / "control.yaml"), mission=mission, status_interval_s=1.0,
                                          max_setpoint_offset_m=LIMIT_M, interface=sc.interface))
            daemons[s] = procs.spawn(f"companion-{s}", "-m", "companion", "--sysid", str(s), "--config", str(cfg))
        everyone = (relay, fz, *vehicles.values(), *daemons.values())
        wait_for(lambda: all("phase climb -> encircle" in d.log() for d in daemons.values()), 90, "all three daemons to engage", watch=everyone)
        wait_for(lambda: world_ms(gcs) > 0, 10, "telemetry of all three")
        engaged_s = world_ms(gcs) / 1000

        # -- the fuzz, while the team flies
        cpu0 = {p.name: cpu_seconds(p.popen.pid) for p in everyone}
        status0 = {s: d.log().count("status: ") for s, d in daemons.items()}  # the status lines so far (one a wall second)
        os.kill(fz.popen.pid, signal.SIGUSR1)
        wall0, fuzz_start_s = time.monotonic(), world_ms(gcs) / 1000
        wait_for(lambda: "fuzz done" in fz.log(), 180, "the fuzzer to send its datagrams", poll_s=0.2, watch=everyone)
        fuzz_wall_s = time.monotonic() - wall0
        status_during = {s: d.log().count("status: ") - status0[s] for s, d in daemons.items()}
        fuzz_end_s = max(latest_ms(gcs, s) for s in SYSIDS) / 1000
        cpu = {p.name: round(cpu_seconds(p.popen.pid) - cpu0[p.name], 2) for p in everyone}
        fuzz = json.loads(next(line for line in fz.log().splitlines() if line.startswith("fuzz stats "))[len("fuzz stats "):])
        assert fuzz["total"] >= COUNT
        for p in everyone:
            assert p.popen.poll() is None, f"{p.name} died:\n{p.log()[-3000:]}"

        # -- then fly on: settle, and the judged window
        end_s = fuzz_end_s + SETTLE_S + AFTER_S
        wait_for(lambda: world_ms(gcs) / 1000 >= end_s, (end_s - fuzz_end_s) / SPEEDUP + 30, "flight after the fuzz", poll_s=0.1, watch=everyone)
        modes = {s: (gcs.mode(s), gcs.armed(s)) for s in SYSIDS}
        drops = {p.name: udp_socket_drops(p.popen.pid) for p in everyone}
        for p in (*daemons.values(), *vehicles.values()):
            assert p.stop() == 0, p.log()[-3000:]
        assert fz.stop() == 0 and relay.stop() == 0
    finally:
        gcs.close()

    t, states = resampled(gcs, engaged_s, end_s)
    report.write_csv(tmp_path / "flight.csv", t - engaged_s, states)
    series = report.team_series(t, states, m)
    after = worst_errors(series, m, t >= fuzz_end_s + SETTLE_S)
    during = worst_errors(series, m, (t >= fuzz_start_s + 15) & (t <= fuzz_end_s))  # reported: Case 2 settles in ~10 s
    dstats = {s: final_stats(daemons[s], "companion") for s in SYSIDS}
    vstats = {s: final_stats(vehicles[s], "sim-vehicle") for s in SYSIDS}
    sent = {k: Counter(v) for k, v in fuzz["sent"].items()}
    relay_stats = json.loads(next(line for line in relay.log().splitlines() if line.startswith("relay stats "))[len("relay stats "):])
    inject_drops = drops["relay"].get(inject_port, 0)  # what the relay's inject socket could not hold (floods)
    summary = {"fuzz": fuzz, "wall_s": round(time.monotonic() - t_start, 1), "fuzz_wall_s": round(fuzz_wall_s, 1),
               "fuzz_vehicle_s": round(fuzz_end_s - fuzz_start_s, 1), "after": after, "during": during, "cpu_s_during_fuzz": cpu,
               "kernel_drops": drops, "relay": relay_stats, "modes_at_end": modes, "daemons": dstats, "vehicles": vstats}
    (tmp_path / "fuzz-summary.json").write_text(json.dumps(summary, indent=1))
    print("fuzz summary " + json.dumps(summary))

    # -- nobody gave up, no vehicle took a bad setpoint or lost its stream
    assert all(mode == ("OFFBOARD", True) for mode in modes.values()), modes
    for s, st in vstats.items():
        assert st["max_setpoint_offset_m"] <= LIMIT_M, st
        assert [mode for _, mode in st["mode_log"]] == ["OFFBOARD", "ARMED", "AUTO.LOITER"], st["mode_log"]  # the last at SIGTERM
        assert st["max_setpoint_gap_s"] < LOSS_TIMEOUT_S and not st["autopilot_events"].get("offboard_lost_failover"), st
    for s, st in dstats.items():
        assert st["stats"].get("setpoint_non_finite", 0) == 0 and st["stats"].get("control_errors", 0) == 0, st
        assert st["stats"].get("telemetry_lost", 0) == 0 and st["stats"].get("overrides", 0) == 0, st
        # the solver never failed and the reference never had to restart: nothing absurd reached it
        # (the trajectory interface's one reference_start is its engagement)
        assert st["controller_events"] in ({}, {"reference_start": 1}), st

    # -- what was sent shows up, by reason, where it was sent.  Loopback UDP loses nothing but
    # what a full receive buffer drops (floods), so: counter + kernel drops >= what was sent.
    for s in SYSIDS:
        d, link, stranger, tb = dstats[s], sent[f"vehicle_link:{s}"], sent[f"vehicle_port_stranger:{s}"], sent["team_bus"]
        rx, ds, team, bus = Counter(d["vehicle_rx_errors"]), Counter(d["stats"]), Counter(d["team_dropped"]), Counter(d["bus_rx_errors"])
        vdrops, bdrops = drops[f"companion-{s}"].get(dport[s], 0), drops[f"companion-{s}"].get(bus_port, 0)
        sdrops = vdrops  # what a stranger sent straight to the daemon's port was dropped by its kernel or by the daemon
        vdrops += inject_drops  # what went through the relay could also be dropped at its inject socket
        caused = {  # category sent -> the daemon's counters it must raise
            "random_bytes": rx["bad_data"] + rx["truncated"],
            "truncated": rx["truncated"],
            "bitflip": rx["bad_crc"] + rx["bad_data"],
            "mavlink1": rx["non_finite"] + rx["truncated"] + ds["heartbeat_not_autopilot"],
            "unknown_msgid": rx["unknown_message"] + rx["bad_crc"],
            "multi_frame": sum(rx.values()),
            "non_finite": rx["non_finite"],
            "out_of_range": rx["position_out_of_range"] + rx["origin_out_of_range"],
            "wrong_sysid": ds["position_other_sysid"] + ds["heartbeat_not_autopilot"],
            "own_identity": ds["heartbeat_not_autopilot"],
            "wrong_target": ds["ack_not_ours"],
            "replay": ds["position_out_of_order"],
            "cross_vehicle": ds["position_other_sysid"],
            "flood": ds["heartbeat_not_autopilot"],
        }
        for cat, n in link.items():
            if cat != "log_injection":
                assert caused[cat] > 0, (s, cat, n, d)
        assert rx["non_finite"] + vdrops >= link["non_finite"] and rx["truncated"] + vdrops >= link["truncated"], (rx, link, vdrops)
        assert rx["unknown_message"] + rx["bad_crc"] + vdrops >= link["unknown_msgid"], (rx, link, vdrops)
        assert ds["heartbeat_not_autopilot"] + vdrops >= link["flood"] + link["own_identity"], (ds, link, vdrops)
        assert ds["ack_not_ours"] + vdrops >= link["wrong_target"] and ds["position_out_of_order"] + vdrops >= link["replay"], (ds, link)
        assert sum(stranger.values()) - sdrops <= d["vehicle_other_sender"] <= sum(stranger.values())  # dropped unread
        assert team["non_finite"] + bdrops >= tb["non_finite"] and team["out_of_range"] + bdrops >= tb["out_of_range"], (team, tb, bdrops)
        assert team["other_team"] + bdrops >= tb["wrong_team"] + tb["flood"] and team["not_a_share"] + bdrops >= tb["other_message"], (team, tb)
        assert team["out_of_order"] + team["own_echo"] + bdrops >= tb["replay"], (team, tb)
        assert bus["truncated"] + bdrops >= tb["truncated"] and bus["bad_crc"] > 0 and bus["unknown_message"] > 0, (bus, tb)
    for s in SYSIDS:
        v, ports = vstats[s], fuzz["emulator_ports"][str(s)]
        sent_v = sent[f"emulator_offboard:{s}"] + sent[f"emulator_gcs:{s}"]
        vs, ev = Counter(v["stats"]), Counter(v["autopilot_events"])
        rx = Counter(v["rx_errors"]["offboard"]) + Counter(v["rx_errors"]["gcs"])
        vdrops = sum(drops[f"sim-vehicle-{s}"].get(ports[k], 0) for k in ("offboard", "gcs"))
        assert vs["setpoint_non_finite"] + vdrops >= sent_v["non_finite"], (vs, sent_v)
        assert vs["setpoint_wrong_target"] + vs["command_wrong_target"] + vdrops >= sent_v["wrong_target"] + sent_v["flood"], (vs, sent_v)
        assert vs["command_unsupported"] + vdrops >= sent_v["unsupported_command"], (vs, sent_v)
        assert ev["setpoint_bad_frame"] + ev["setpoint_unsupported_mask"] + vdrops >= sent_v["bad_frame"], (ev, sent_v)
        assert rx["truncated"] + vdrops >= sent_v["truncated"] and rx["bad_crc"] > 0 and rx["bad_data"] > 0 and rx["unknown_message"] > 0, rx

    # -- the status lines said so, once a second all along
    for s, d in daemons.items():
        log = d.log()
        lines = [line for line in log.splitlines() if "status: " in line]
        for key in ("vehicle_truncated=", "vehicle_bad_crc=", "vehicle_non_finite=", "vehicle_position_out_of_range=", "vehicle_other_sender=",
                    "vehicle_heartbeat_not_autopilot=", "vehicle_position_out_of_order=", "vehicle_ack_not_ours=", "bus_bad_crc=",
                    "non_finite=", "out_of_range=", "other_team=", "out_of_order=", "not_a_share="):
            assert key in lines[-1], (key, lines[-1])
        assert status_during[s] >= 0.8 * fuzz_wall_s, (s, status_during, fuzz_wall_s)  # its event loop never hung during the fuzz
        assert not any(re.match(r"\s*" + re.escape(FORGED_LOG_LINE), line) for line in log.splitlines())

    # -- and the formation held its shape afterwards
    assert after["radius_m"] <= RADIUS_TOL_M and after["rate_rad_s"] <= RATE_TOL_RAD_S and after["gap_rad"] <= GAP_TOL_RAD, after
