"""The vehicle link's delay, measured by the daemon (TIMESYNC) and used by its disturbance observer.

On the fake-clock bench (tests/bench.py): real daemons and emulated vehicles, real MAVLink bytes, the
emulator's own link impairers delaying every datagram 50 ms each way, scheduled on the bench clock --
so the figures are deterministic and do not depend on the host's load.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from companion.link.codec import Timesync
from companion.link.impair import LinkFaults
from tests.bench import CFG, Bench, daemon_config, run

LATENCY = LinkFaults(loss_pct=20.0, latency_ms=50.0, jitter_ms=10.0)  # case2-lossy.yaml's vehicle link
SEEDS = (0, 4)  # the impairers' draws
CASE2 = ((1, 2.0, 0.0), (2, 1.5, 150.0), (3, 2.5, 210.0))  # sysid, radius [m], angle [deg]


def config(measured_delay: bool):
    cfg = daemon_config(interface="position")
    dob = replace(cfg.control.disturbance_observer, measured_delay=measured_delay)
    return replace(cfg, control=replace(cfg.control, disturbance_observer=dob))


def rate_errors(b: Bench, sysid: int, after_ms: int) -> np.ndarray:
    """|rate - 0.15| of the vehicle's truth (its GCS stream) after ``after_ms`` of its clock."""
    p = [m for m in b.telemetry[sysid] if m.time_boot_ms >= after_ms]
    rate = np.array([(m.north_m * m.ve_m_s - m.east_m * m.vn_m_s) / (m.north_m**2 + m.east_m**2) for m in p])
    return np.abs(rate - 0.15)


def fly_case2(measured_delay: bool, seed: int = 0, seconds: float = 60.0):
    out = {}

    async def scenario(b: Bench):
        for s, r, a in CASE2:
            b.add_vehicle(s, r * math.cos(math.radians(a)), r * math.sin(math.radians(a)), link=replace(LATENCY, seed=seed))
        ds = {s: b.add_daemon(s, config(measured_delay)) for s, _, _ in CASE2}
        await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()), 40, "the team to engage")
        t0_ms = b.vehicles[1].time_boot_ms
        await b.run_for(seconds)
        after = t0_ms + int(seconds * 500)  # the last half
        out["rate_err"] = max(float(rate_errors(b, s, after).max()) for s, _, _ in CASE2)
        out["delays"] = [d.session.link_delay.delay_s for d in ds.values()]
        out["status"] = ds[1].status_line()
        out["timesync"] = [m for _, m in b.sent[1].messages() if isinstance(m, Timesync)]
        out["replies"] = ds[1].session.link_delay.replies

    run(scenario)
    return out


def test_the_daemon_measures_its_link_delay_and_its_team_holds_the_rate_through_it():
    told = [fly_case2(True, seed) for seed in SEEDS]
    blind = [fly_case2(False, seed) for seed in SEEDS]
    # 50 ms down + 50 ms up (+-10 each), on the vehicle clock as the bench quantizes it to its 10 ms
    # physics steps, and the wait for the first setpoint send after a tick (0 or one 20 ms sample)
    for run in told:
        for d in run["delays"]:
            assert 0.08 <= d <= 0.15, run["delays"]
        reqs = run["timesync"]
        assert all(m.tc1_ns == 0 for m in reqs)
        assert 0.5 * len(reqs) <= run["replies"] <= len(reqs)  # 20 % lost each way: 64 % answered
        assert f"link delay {run['delays'][0] * 1000:.0f} ms" in run["status"]
    worst_told, worst_blind = (max(r["rate_err"] for r in runs) for runs in (told, blind))
    print(f"rate error: told the delay {[round(r['rate_err'], 4) for r in told]} rad/s, blind {[round(r['rate_err'], 4) for r in blind]}")
    # seeds 0-5: 0.0064-0.0076 told, 0.0084-0.0153 blind (in processes, tests/integration/test_swarm.py:
    # 0.006-0.009 against 0.010-0.025)
    assert worst_told < 0.7 * worst_blind
    assert worst_told <= 0.01  # Case 2's bound over MAVLink on a clean link
