import csv
import subprocess
import sys

import yaml

from tests.conftest import CONFIGS, SCENARIOS


def run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True, text=True, timeout=timeout)


def test_simulate_case2_writes_csv_plot_and_table(tmp_path):
    csv_path, png = tmp_path / "run.csv", tmp_path / "run.png"
    r = run("simulate", str(SCENARIOS / "case2.yaml"), "--csv", str(csv_path), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert "requirements MET" in r.stdout
    # the table: one row per vehicle
    rows = [ln for ln in r.stdout.splitlines() if ln.strip()[:1].isdigit()]
    assert [ln.split()[0] for ln in rows] == ["1", "2", "3"]
    assert r.stderr == ""  # nothing leaks to the terminal besides the report
    with csv_path.open() as fh:
        reader = csv.reader(fh)
        assert next(reader) == ["t_s", "sysid", "north_m", "east_m", "vn_m_s", "ve_m_s"]
        body = list(reader)
    assert len(body) == 3 * 1201
    assert {row[1] for row in body} == {"1", "2", "3"}
    assert float(body[-1][0]) == 120.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_simulate_exits_1_when_requirements_are_not_met(tmp_path):
    data = yaml.safe_load((SCENARIOS / "case2.yaml").read_text())
    data["model"] = str(CONFIGS / "qball.yaml")
    data["control"] = str(CONFIGS / "control.yaml")
    data["duration_s"] = 20
    data["requirements"] = {"after_s": 2, "radius_tol_m": 0.02, "rate_tol_rad_s": 0.005, "gap_tol_rad": 0.02}
    data["swarm_requirements"] = data["requirements"]
    p = tmp_path / "hard.yaml"
    p.write_text(yaml.safe_dump(data))
    r = run("simulate", str(p))
    assert r.returncode == 1
    assert "requirements NOT MET" in r.stdout


def test_no_command_prints_help_and_exits_2():
    r = run()
    assert r.returncode == 2 and "simulate" in r.stderr


def test_sim_vehicle_step_response_prints_the_documented_numbers():
    r = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", "--step-response", "--config", str(CONFIGS / "qball.yaml")],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "north: wn 1.109 rad/s, zeta 0.555" in r.stdout
    assert "overshoot 12.3 %" in r.stdout


def test_simulate_says_it_ignores_network_faults():
    r = run("simulate", str(SCENARIOS / "case2-lossy.yaml"), "--duration-s", "2")
    assert r.returncode in (0, 1), r.stderr
    assert "faults: not simulated in-process (they apply to companion swarm)" in r.stdout
