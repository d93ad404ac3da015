"""`companion swarm`: N sim-vehicle + N companion processes over real UDP, judged from its CSV."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.lab import report
from companion.lab.scenario import load_scenario
from tests.conftest import SCENARIOS
from tests.integration.harness import free_udp_ports, processes_mentioning

pytestmark = pytest.mark.xdist_group("team")  # the team runs, one after another on one worker (make test runs three)
# Vehicle seconds flown after engagement where a test need not fly the scenario's own: judged over the
# last half (Case 2 settles in 3-5 s there), which is as long as the real processes and sockets need to show it.
FLIGHT_S = 40.0

# The bounds for the networked system, over the last half of the run.
RADIUS_TOL_M, RATE_TOL_RAD_S, GAP_TOL_RAD = 0.05, 0.01, 0.05


def read_csv(path: Path):
    rows = list(csv.DictReader(path.open()))
    sysids = sorted({int(r["sysid"]) for r in rows})
    t = np.array(sorted({float(r["t_s"]) for r in rows}))
    states = {s: np.array([[float(r[k]) for k in ("north_m", "east_m", "vn_m_s", "ve_m_s")] for r in rows if int(r["sysid"]) == s]) for s in sysids}
    return t, states


def run_swarm(procs, tmp_path, name, speedup, duration_s=None, extra=(), base=None, expect_rc=0):
    base = free_udp_ports(24) if base is None else base
    csv_path = tmp_path / "run.csv"
    args = ["-m", "companion", "swarm", str(SCENARIOS / f"{name}.yaml"), "--speedup", str(speedup),
            "--base-port", str(base), "--gcs-port", str(base + 20), "--bus-port", str(base + 21),
            "--csv", str(csv_path), "--log-dir", str(tmp_path / "logs")]
    if duration_s is not None:
        args += ["--duration-s", str(duration_s)]
    sw = procs.spawn("swarm", *args, *extra)
    duration = duration_s or load_scenario(SCENARIOS / f"{name}.yaml").duration_s
    rc = sw.popen.wait(timeout=duration / speedup + 120)
    # every vehicle and daemon names a file under the log dir (--world, --config)
    assert not processes_mentioning(str(tmp_path / "logs")), "swarm left vehicle/daemon processes behind"
    assert rc == expect_rc, sw.log()[-4000:]
    if expect_rc and not csv_path.exists():
        return None, None, sw.log()  # a run expected to fail that never engaged (the log says why)
    t, states = read_csv(csv_path)
    assert t[-1] == pytest.approx(duration, abs=0.2)
    return t, states, sw.log()


def judge(name, t, states, scale=1.0, rate_scale=None):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    series = report.team_series(t, states, sc.mission)
    late = t >= t[-1] / 2
    n = len(states)
    assert np.max(np.abs(series.radius_m[:, late] - 2.0)) <= scale * RADIUS_TOL_M
    assert np.max(np.abs(series.rate_rad_s[:, late] - 0.15)) <= (rate_scale or scale) * RATE_TOL_RAD_S
    assert np.max(np.abs(series.gap_ahead_rad[:, late] - 2 * math.pi / n)) <= scale * GAP_TOL_RAD
    return series


@pytest.mark.timeout(400)
def test_case2_on_emulated_cascaded_autopilots_with_the_trajectory_interface(procs, tmp_path):
    """The emulators fly like the real stacks (sim_vehicle/cascaded.py, a noisy estimate; the GCS
    stream, and so the judge, sees the truth); the daemons send position + velocity + acceleration."""
    t, states, log = run_swarm(procs, tmp_path, "case2-cascaded", speedup=4.0, duration_s=FLIGHT_S)
    sc = load_scenario(SCENARIOS / "case2-cascaded.yaml")
    req = sc.swarm_requirements.for_duration(FLIGHT_S, sc.duration_s)  # the last half, as the swarm judges it
    series = report.team_series(t, states, sc.mission)
    late = t >= req.after_s
    assert np.max(np.abs(series.radius_m[:, late] - 2.0)) <= req.radius_tol_m
    assert np.max(np.abs(series.rate_rad_s[:, late] - 0.15)) <= req.rate_tol_rad_s
    assert np.max(np.abs(series.gap_ahead_rad[:, late] - 2 * math.pi / 3)) <= req.gap_tol_rad
    assert "requirements MET" in log
    for p in sorted((tmp_path / "logs").glob("companion-*.log")):
        assert "trajectory setpoints" in p.read_text()


# Plain Case 2 over MAVLink, judged as above over the last half: flown by the signed team of
# tests/integration/test_spoof.py (the spoofer beside it must change nothing), and, unsigned as shipped,
# after the hostile datagrams of tests/integration/test_fuzz.py; `make demo` flies it too. Case 1 and
# case2-mismatch: in process (tests/test_closed_loop.py).


@pytest.mark.timeout(400)
def test_case2_converges_through_lossy_links(procs, tmp_path):
    """The issue: 20 % loss and 50 ms added latency on every link, within twice the clean bounds.

    Each daemon measures its link's delay (TIMESYNC; 50 ms each way, plus the sample's age) and its
    disturbance observer uses it (case2-lossy.yaml says what happened without).
    """
    t, states, log = run_swarm(procs, tmp_path, "case2-lossy", speedup=4.0)
    judge("case2-lossy", t, states, scale=2.0)
    assert "requirements MET" in log
    for st in swarm_stats(tmp_path):
        if st["process"].startswith("companion"):
            assert 0.09 <= st["link_delay_ms"] / 1000.0 <= 0.25, st  # vehicle time: the same at any speed-up
            assert st["link_delay_replies"] >= 20, st
    # the faults were really there, on every link: each vehicle link both ways, each daemon's bus
    links = []
    for st in json.loads((tmp_path / "logs" / "stats.json").read_text()):
        links += [(st["process"], k, c) for k, c in (st.get("faults", {}) | st.get("bus_faults", {})).items()]
    assert sorted((p.split("-")[0], k) for p, k, _ in links) == sorted(
        [("companion", "rx")] * 3 + [("sim", "downlink")] * 3 + [("sim", "uplink")] * 3)
    for process, link, c in links:
        assert 0.15 < c["dropped_loss"] / c["submitted"] < 0.25, (process, link, c)
        assert c["delayed"] == c["submitted"] - c["dropped_loss"], (process, link, c)


def swarm_stats(tmp_path):
    import json

    return json.loads((tmp_path / "logs" / "stats.json").read_text())


@pytest.mark.timeout(400)
def test_mixed_team_with_their_own_gps_origins_circles_one_lat_lon_target(procs, tmp_path):
    """Three EKF origins tens of metres apart, the target as latitude/longitude, PX4 and ArduCopter together.

    The swarm's CSV is in the common frame (each vehicle's local positions moved by its origin
    offset); judged there, around the target's common-frame position.
    """
    t, states, log = run_swarm(procs, tmp_path, "case2-gps", speedup=4.0, duration_s=FLIGHT_S, extra=("--autopilot", "mixed"))
    judge("case2-gps", t, states)
    assert "(1 px4, 2 ardupilot, 3 px4)" in log
    sc = load_scenario(SCENARIOS / "case2-gps.yaml")
    assert math.hypot(sc.mission.target.north_m, sc.mission.target.east_m) > 20  # the target is not at any origin
    texts = [(tmp_path / "logs" / f"companion-{s}.log").read_text() for s in (1, 2, 3)]
    placed = [next(line for line in tx.splitlines() if "target 47.3979000, 8.5459000 is" in line) for tx in texts]
    assert len({line.split(" is ")[1].split(" of ")[0] for line in placed}) == 3  # three different local coordinates
