"""`companion swarm`: N sim-vehicle + N companion processes over real UDP, judged from its CSV."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from companion import report
from companion.scenario import load_scenario
from tests.conftest import SCENARIOS
from tests.integration.harness import free_udp_ports, processes_mentioning

# The bounds for the networked system, over the last half of the run.
RADIUS_TOL_M, RATE_TOL_RAD_S, GAP_TOL_RAD = 0.05, 0.01, 0.05


def read_csv(path: Path):
    rows = list(csv.DictReader(path.open()))
    sysids = sorted({int(r["sysid"]) for r in rows})
    t = np.array(sorted({float(r["t_s"]) for r in rows}))
    states = {s: np.array([[float(r[k]) for k in ("north_m", "east_m", "vn_m_s", "ve_m_s")] for r in rows if int(r["sysid"]) == s]) for s in sysids}
    return t, states


def run_swarm(procs, tmp_path, name, speedup, duration_s=None):
    base = free_udp_ports(24)
    csv_path = tmp_path / "run.csv"
    args = ["-m", "companion", "swarm", str(SCENARIOS / f"{name}.yaml"), "--speedup", str(speedup),
            "--base-port", str(base), "--gcs-port", str(base + 20), "--bus-port", str(base + 21),
            "--csv", str(csv_path), "--log-dir", str(tmp_path / "logs")]
    if duration_s is not None:
        args += ["--duration-s", str(duration_s)]
    sw = procs.spawn("swarm", *args)
    duration = duration_s or load_scenario(SCENARIOS / f"{name}.yaml").duration_s
    rc = sw.popen.wait(timeout=duration / speedup + 120)
    # every vehicle and daemon names a file under the log dir (--world, --config)
    assert not processes_mentioning(str(tmp_path / "logs")), "swarm left vehicle/daemon processes behind"
    assert rc == 0, sw.log()[-4000:]
    t, states = read_csv(csv_path)
    assert t[-1] == pytest.approx(duration, abs=0.2)
    return t, states, sw.log()


def judge(name, t, states):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    series = report.team_series(t, states, sc.mission)
    late = t >= t[-1] / 2
    n = len(states)
    assert np.max(np.abs(series.radius_m[:, late] - 2.0)) <= RADIUS_TOL_M
    assert np.max(np.abs(series.rate_rad_s[:, late] - 0.15)) <= RATE_TOL_RAD_S
    assert np.max(np.abs(series.gap_ahead_rad[:, late] - 2 * math.pi / n)) <= GAP_TOL_RAD
    return series


@pytest.mark.timeout(400)
@pytest.mark.parametrize("name", ["case1", "case2", "case2-mismatch"])
def test_paper_cases_over_mavlink_at_speedup(procs, tmp_path, name):
    t, states, log = run_swarm(procs, tmp_path, name, speedup=4.0)
    judge(name, t, states)
    assert "requirements MET" in log


@pytest.mark.timeout(400)
def test_six_vehicles_spread_to_a_sixth_of_the_circle(procs, tmp_path):
    t, states, _ = run_swarm(procs, tmp_path, "hex6", speedup=4.0)
    series = judge("hex6", t, states)
    assert series.lyapunov[-1] < 0.01 * series.lyapunov[0]


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_case2_in_real_time(procs, tmp_path):
    t, states, _ = run_swarm(procs, tmp_path, "case2", speedup=1.0, duration_s=40)
    judge("case2", t, states)
