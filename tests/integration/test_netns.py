"""The team across machines: every vehicle + daemon pair in its own network namespace.

Three namespaces ("machines") joined by a bridge, loss on every link (see
``netns.py``), the team bus on the subnet's broadcast address. The processes
are the ones ``companion swarm`` starts, with the same command lines, except
that each pair runs inside its machine and streams telemetry to the bridge's
address, where the test listens as the ground station in the root namespace
and judges Case 2 with the networked swarm's bounds.

The emulators still share the swarm's world clock file (``--world``). It stands
for the one physical time all vehicles live in, not for anything the machines
exchange: the daemons never see it, only their own vehicle's clock and the team
bus (shares are stamped on arrival, so teammates' clocks need not agree). With
an independent clock each, on a loaded 2-core host every emulator slipped 2.4-9
s behind wall time in 70 s (a stalled emulator freezes its vehicle while the
teammates fly on, which no real vehicle does), and that host artefact, not the
network, set the worst rate error at 0.0046-0.0097 rad/s against the bound of
0.01 in four trial runs (0.0013-0.0017 in three with the shared clock, same load).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import sys
import time
import warnings

import numpy as np
import pytest

from companion.lab import report
from companion.lab.scenario import load_scenario
from companion.lab.swarm import Swarm, SwarmOptions, _Gcs, _resample, _watch, write_configs
from tests.conftest import SCENARIOS
from tests.integration.harness import final_stats, free_udp_ports, wait_for
from tests.integration.netns import Lan, Unavailable
from tests.integration.test_swarm import judge

pytestmark = pytest.mark.xdist_group("team")  # the team runs, one after another on one worker (make test runs three)

SPEEDUP = 4.0
DURATION_S = 40.0  # vehicle time after the last vehicle is engaged (the last half judged)
LOSS_PCT = 10.0  # at each end of each veth: a share crosses two (~19 %), telemetry to the ground station one
ALTITUDE_M = 2.0


@pytest.fixture
def lan():
    lan = Lan(3, loss_pct=LOSS_PCT)
    try:
        lan.up()
    except Unavailable as exc:
        pytest.skip(f"cannot create network namespaces here: {exc}")
    try:
        yield lan
    finally:
        lan.down()
        left = lan.leftovers()
        assert not left, f"network namespaces / links left behind: {left}"


def _is_python_inside(pid: int, lan: Lan) -> bool:
    try:
        exe = os.readlink(f"/proc/{pid}/exe")
    except OSError:
        return False
    return "python" in os.path.basename(exe) and pid in lan.pids()


@pytest.mark.timeout(400)
def test_case2_team_across_three_machines_on_lossy_links(lan, procs, tmp_path):
    wall0 = time.monotonic()
    sc = load_scenario(SCENARIOS / "case2.yaml")
    sysids = [v.sysid for v in sc.vehicles]
    machine = dict(zip(sysids, lan.machines))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((lan.host_address, 0))
    gcs_port = sock.getsockname()[1]
    # Inside the machines every port is free; the bus port is chosen free here too, because
    # the bus's broadcasts also reach the root namespace through the bridge.
    opts = SwarmOptions(speedup=SPEEDUP, duration_s=DURATION_S, gcs_port=gcs_port, bus_port=free_udp_ports(1),
                        bus_address=lan.broadcast_address, altitude_m=ALTITUDE_M, log_dir=tmp_path / "logs")
    sw = Swarm(sc, opts)
    cpaths, spath = write_configs(sc, opts, gcs_port)
    by_name = {}
    for sysid, name, argv in sw.commands(cpaths, spath, world=opts.log_dir / "world.clock", gcs_host=lan.host_address):
        assert argv[0] == sys.executable
        by_name[name] = procs.spawn(name, *argv[1:], wrap=machine[sysid].exec_prefix())
    running = tuple(by_name.values())
    # the swarm's own watch and stop run on the processes the fixture spawned (and kills at the end)
    sw.procs = [(p.name, p.popen) for p in running]
    # `ip netns exec` enters the namespace, then execs: the pid we hold (and kill) becomes the
    # Python process itself, inside its machine
    wait_for(lambda: all(_is_python_inside(p.popen.pid, lan) for p in running), 30.0,
             "every process to be Python inside its namespace", watch=running)

    async def fly() -> tuple[float, float, _Gcs]:
        gcs = _Gcs(time.monotonic(), SPEEDUP)
        transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(lambda: gcs, sock=sock)
        try:
            t0, t1 = await _watch(sw, gcs)
        finally:
            transport.close()
        return t0, t1, gcs

    try:
        t0, t1, gcs = asyncio.run(fly())
    except RuntimeError as exc:  # not engaged in time, or a process died
        tails = "\n".join(f"--- {p.name}\n{p.log()[-1500:]}" for p in running)
        raise AssertionError(f"{exc}\n{tails}") from None
    finally:
        sw.stop()  # daemons first (they hand their vehicles to hold), then the vehicles
        sock.close()
    for p in running:
        assert p.popen.returncode == 0, f"{p.name} exited {p.popen.returncode}:\n{p.log()[-3000:]}"

    counts = lan.loss_counts()
    t_s, states = _resample(gcs, sysids, t0, t1, sc.control.mpc.dt_s)
    report.write_csv(tmp_path / "run.csv", t_s, states)  # for a look after a failure
    series = report.team_series(t_s, states, sc.mission)
    late = t_s >= t_s[-1] / 2
    stats = {s: final_stats(by_name[f"companion-{s}"], "companion") for s in sysids}
    shares_sent = sum(st["stats"]["team_shares_sent"] for st in stats.values())
    accepted = sum(st["team_accepted"] for st in stats.values())
    delivered = accepted / (2 * shares_sent)  # every share is meant for two teammates
    figures = {  # printed before any verdict, so a failed run reports them too
        "loss": vars(lan.loss),
        "bounds": {
            "radius_err_max_m": float(np.max(np.abs(series.radius_m[:, late] - sc.mission.radius_m))),
            "rate_err_max_rad_s": float(np.max(np.abs(series.rate_rad_s[:, late] - sc.mission.rate_rad_s))),
            "gap_err_max_rad": float(np.max(np.abs(series.gap_ahead_rad[:, late] - 2 * math.pi / len(sysids)))),
        },
        "team_shares": {"sent": shares_sent, "accepted": accepted, "delivered_ratio": round(delivered, 4),
                        "dropped": {s: st["team_dropped"] for s, st in stats.items()}},
        "qdisc": [vars(c) for c in counts],
        "wall_s": round(time.monotonic() - wall0, 1),
    }
    print("netns figures " + json.dumps(figures))
    (tmp_path / "figures.json").write_text(json.dumps(figures, indent=1))

    judge("case2", t_s, states)
    for s in sysids:
        log = by_name[f"companion-{s}"].log()
        assert f"on {lan.broadcast_address}:{opts.bus_port}" in log  # the daemon's own account of its bus
        for mate in sysids:
            if mate != s:
                assert f"teammate {mate} joined" in log, f"companion {s} never heard {mate}:\n{log[-3000:]}"
        # two teammates, ~10 shares/s each for over a minute, ~19 % lost
        assert stats[s]["team_accepted"] >= 2 * 10 * DURATION_S * 0.6, stats[s]
        assert stats[s]["stats"].get("control_errors", 0) == 0
    if lan.loss.method is None:
        warnings.warn(pytest.PytestWarning(f"links not lossy: {lan.loss.note}"))
    else:
        dropped = sum(c.drops for c in counts)
        sent = sum(c.packets for c in counts)
        assert all(c.drops > 0 for c in counts), counts
        assert 0.5 * LOSS_PCT / 100 <= dropped / (sent + dropped) <= 1.5 * LOSS_PCT / 100, counts
        # and the team bus itself lost shares: each crosses two lossy ends, (1 - 0.1)^2 = 0.81 arrive
        assert 0.7 <= delivered <= 0.9, figures["team_shares"]
