"""Live missions through ``companion swarm``: sim-vehicle + companion processes over real UDP, a
``companion beacon`` process for a moving target, the scripted mission changes sent to the daemons'
GCS links by the mission CLI's ``send_update``.  Judged from the swarm's CSV against where the target
truly was (the beacon's path on the emulators' world clock) and the missions the changes made.

Each run is in a network namespace of its own (``unshare -n``, loopback up): the swarm binds the
well-known ports (offboard 14540+, the GCS stream 14550, the daemons' GCS links 14600+, the team bus
14660), which must never meet a demo, another test or a developer's SITL.  Skipped, saying why,
where a namespace cannot be made.  Re-form times are printed, held only to a sanity bound.
"""

from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest

from companion.lab import live
from companion.lab.scenario import load_scenario
from tests.conftest import SCENARIOS
from tests.integration.harness import processes_mentioning
from tests.integration.test_swarm import read_csv

pytestmark = [pytest.mark.xdist_group("team"), pytest.mark.timeout(400)]

BOUNDS = dict(radius_m=0.05, rate_rad_s=0.01, gap_rad=0.05)  # the issue's, after re-forming
REFORM_SANITY_S = 60.0
ISOLATE = ("unshare", "-n", "--", "sh", "-c", 'ip link set lo up && exec "$0" "$@"')


@pytest.fixture(scope="module", autouse=True)
def namespaces():
    r = subprocess.run([*ISOLATE, "true"], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot make a network namespace here (unshare -n): {r.stderr.strip()}")


def swarm(procs, tmp_path, name: str, duration_s: float | None = None):
    """``companion swarm NAME`` in its own namespace: (stdout, t, states, stats)."""
    csv_path, logs = tmp_path / "run.csv", tmp_path / "logs"
    args = ["-m", "companion", "swarm", str(SCENARIOS / f"{name}.yaml"), "--speedup", "4", "--csv", str(csv_path), "--log-dir", str(logs)]
    if duration_s is not None:
        args += ["--duration-s", str(duration_s)]
    p = procs.spawn("swarm", *args, wrap=ISOLATE)
    rc = p.popen.wait(timeout=(duration_s or load_scenario(SCENARIOS / f"{name}.yaml").duration_s) / 4 + 120)
    out = p.log()
    print(out[-5000:])
    assert not processes_mentioning(str(logs)), "swarm left processes behind"
    assert rc == 0, out[-4000:]
    t, states = read_csv(csv_path)
    return out, t, states, json.loads((logs / "stats.json").read_text())


def reform_times(out: str) -> list[float | None]:
    return [None if m.group(1) == "never" else float(m.group(2))
            for m in re.finditer(r"^  t .*: (never|re-formed in ([0-9.]+) s)$", out, re.M)]


def worst_after(out: str) -> tuple[float, float, float]:
    """The table's worst radius, rate and gap errors over the judged window."""
    rows = [line.split() for line in out.splitlines() if re.match(r"^ +\d+ +[0-9.]+ +[0-9.]+ ", line)]
    return tuple(max(float(r[i]) for r in rows) for i in (2, 4, 6))


def assert_judged_within(out: str) -> None:
    r, w, g = worst_after(out)
    assert r <= BOUNDS["radius_m"] and w <= BOUNDS["rate_rad_s"] and g <= BOUNDS["gap_rad"], (r, w, g)
    assert "requirements MET" in out


def test_a_target_moving_in_a_line_over_mavlink(procs, tmp_path):
    """The beacon (FOLLOW_TARGET at 5 Hz, 0.3 m/s) on the team bus; 80 s after engagement, the last 40 s
    judged about where it truly was."""
    out, t, states, stats = swarm(procs, tmp_path, "case2-moving-line", duration_s=80)
    assert_judged_within(out)
    sc = load_scenario(SCENARIOS / "case2-moving-line.yaml")
    t0 = float(re.search(r"engaged at t ([0-9.]+) s \(world clock\)", out).group(1))
    truth = live.TargetTruth(sc, path_offset_s=t0)
    series = live.judge(sc, t, states, sc.swarm_requirements.for_duration(80, sc.duration_s), truth=truth)[0]
    late = t >= 40.0
    assert np.max(np.abs(series.radius_m[:, late] - 2.0)) <= BOUNDS["radius_m"]  # the CSV judged again here
    assert float(np.hypot(series.reference.north_m[-1], series.reference.east_m[-1])) > 20.0  # it went somewhere
    daemons = [st for st in stats if st["process"].startswith("companion")]
    assert len(daemons) == 3 and all(st["mission"].get("target_fixes", 0) > 300 for st in daemons)  # each heard the beacon
    print(f"moving line over MAVLink: worst radius {worst_after(out)[0]:.4f} m, rate {worst_after(out)[1]:.5f} rad/s, "
          f"gap {worst_after(out)[2]:.4f} rad")


def test_the_retarget_sequence_over_mavlink_every_change_acked(procs, tmp_path):
    """Radius 2 -> 3 m (at 20 s, to vehicle 1: PARAM_SET ENC_RADIUS), rate 0.15 -> -0.1 rad/s (40 s, vehicle 2:
    ENC_RATE), the target 10 m north (60 s, vehicle 3: DO_ORBIT): each answered ACCEPTED, the whole team on
    the last mission, re-formed after each, within the bounds over the last 20 s."""
    out, t, states, stats = swarm(procs, tmp_path, "case2-retarget")
    sent = re.findall(r"^t +[0-9.]+ s \| (t \d+ s via \d): (.*)$", out, re.M)
    assert [head for head, _ in sent] == ["t 20 s via 1", "t 40 s via 2", "t 60 s via 3"]
    for _, answers in sent:
        # accepted, and what the companion's message panel said meanwhile (its first words to a new
        # ground station are the phase it is in: "phase encircle")
        assert re.search(r": accepted( \(mission [^)]*\))?(: .*)?$", answers), answers
    assert "mission changes: 3 of 3 accepted" in out
    assert sorted((st["process"], st["mission"]["seq"]) for st in stats if st["process"].startswith("companion")) == [
        ("companion-1", 3), ("companion-2", 3), ("companion-3", 3)]
    assert_judged_within(out)
    times = reform_times(out)
    assert len(times) == 3 and all(x is not None and x < REFORM_SANITY_S for x in times), times
    print(f"retarget sequence over MAVLink: re-formed in {', '.join(f'{x:.1f} s' for x in times)}; worst after 90 s "
          f"radius {worst_after(out)[0]:.4f} m, rate {worst_after(out)[1]:.5f} rad/s, gap {worst_after(out)[2]:.4f} rad")
