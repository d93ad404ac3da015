"""Nobody gets in: an attacker on the team bus against a signed team (and, for contrast, an unsigned one).

Three sim-vehicles + three daemons (``companion swarm``) fly Case 2 while
``tests/integration/spoofer.py`` broadcasts on the team port: unsigned
shares claiming to be a 4th teammate, unsigned shares impersonating teammate
2, shares signed with a wrong key claiming to be a 5th, and replays of
genuine signed frames it captured a second earlier.
"""

import json
import math
import re

import numpy as np
import pytest

from companion.lab import report
from companion.lab.scenario import load_scenario
from tests.conftest import SCENARIOS
from tests.integration.harness import free_udp_ports
from tests.integration.test_swarm import judge, run_swarm

pytestmark = [pytest.mark.timeout(400), pytest.mark.xdist_group("team")]
DURATION_S = 40.0  # vehicle seconds (Case 2 settles in ~10 s; judged over the last half)
ENGAGE_S = 30.0
SPOOF_RATE_HZ = 30.0  # each kind of attempt: > 200 of each in the ~14 s of wall time a run takes


def spoofed_run(procs, tmp_path, signed: bool, expect_rc: int):
    base = free_udp_ports(24)
    out = tmp_path / "spoof.json"
    spoofer = procs.spawn("spoofer", "-m", "tests.integration.spoofer", "--bus-port", str(base + 21), "--out", str(out),
                          "--rate-hz", str(SPOOF_RATE_HZ))
    # Unsigned, the phantoms hold the team's take-off (below): the swarm gives up on engaging after
    # ENGAGE_S vehicle seconds, not its default 60 (the take-off is held from the first seconds on).
    extra = ["--team-signing"] if signed else ["--engage-timeout-s", str(ENGAGE_S)]
    t, states, log = run_swarm(procs, tmp_path, "case2", 4.0, duration_s=DURATION_S, extra=extra, base=base, expect_rc=expect_rc)
    assert spoofer.stop() == 0, spoofer.log()
    sent = json.loads(out.read_text())
    stats = tmp_path / "logs" / "stats.json"  # written when the run engaged
    daemons = {st["sysid"]: st for st in json.loads(stats.read_text())
               if st["process"].startswith("companion")} if stats.exists() else {}
    logs = {s: (tmp_path / "logs" / f"companion-{s}.log").read_text() for s in (1, 2, 3)}
    return t, states, log, sent, daemons, logs


def team_sizes(daemon_log: str) -> set[int]:
    return {int(n) for n in re.findall(r"status: phase \w+; team (\d+)", daemon_log)}


def test_spoofed_teammates_have_no_effect_on_a_signed_team(procs, tmp_path):
    t, states, log, sent, daemons, logs = spoofed_run(procs, tmp_path, signed=True, expect_rc=0)
    print("\nspoofer sent:", sent)
    for s, st in sorted(daemons.items()):
        print(f"companion {s}: bus rejections {st['bus_rx_errors']}, team accepted {st['team_accepted']}, team drops {st['team_dropped']}")
    assert sent["unsigned"] > 200 and sent["wrong_key"] > 200 and sent["replayed"] > 200, sent
    # The formation is the team's own: gaps 2pi/3 (not 2pi/4 or 2pi/5), radius and rate
    # within the swarm bounds over the last half of the run.
    judge("case2", t, states)
    assert "requirements MET" in log
    for s, st in daemons.items():
        rej = st["bus_rx_errors"]
        # every attempt that reached a running daemon was rejected at the link, by reason
        assert rej.get("unsigned", 0) >= 100, (s, rej)  # both unsigned kinds
        assert rej.get("bad_signature", 0) >= 50, (s, rej)
        assert rej.get("replay", 0) >= 50, (s, rej)
        assert set(rej) <= {"unsigned", "bad_signature", "replay"}, (s, rej)
        # nothing spoofed reached the team table: no stranger, no out-of-order teammate 2
        assert st["team_dropped"].get("out_of_order", 0) == 0, (s, st["team_dropped"])
        assert "teammate 4 joined" not in logs[s] and "teammate 5 joined" not in logs[s]
        assert team_sizes(logs[s]) <= {1, 2, 3}, team_sizes(logs[s])
        assert re.search(r"team 'encircle' on \S+ \(signed, key [0-9a-f]{16}\)", logs[s])


def test_the_same_spoofer_breaks_an_unsigned_team(procs, tmp_path):
    """The control experiment: without signing the attack works, so the test above has teeth."""
    t, states, log, sent, daemons, logs = spoofed_run(procs, tmp_path, signed=False, expect_rc=1)
    assert any("teammate 4 joined" in text for text in logs.values())
    assert any(max(team_sizes(text), default=0) >= 4 for text in logs.values())
    if t is None:
        # The phantoms sit on the circle, where the vehicles' take-off points are: a vehicle waits to
        # take off while a teammate is above it, so the team never engages.
        assert "not engaged after" in log, log[-2000:]
        assert any(re.search(r"take-off held: teammate [245] is", text) for text in logs.values())
        print("\nunsigned bus: the spoofed teammates held the team's take-off")
        return
    assert "requirements NOT MET" in log or "requirements not met" in log.lower()
    sc = load_scenario(SCENARIOS / "case2.yaml")
    series = report.team_series(t, states, sc.mission)
    late = t >= t[-1] / 2
    worst = float(np.max(np.abs(series.gap_ahead_rad[:, late] - 2 * math.pi / 3)))
    print(f"\nunsigned bus: team sizes seen {sorted(set().union(*map(team_sizes, logs.values())))}, worst gap error {worst:.3f} rad")
    assert worst > 0.2  # far outside the 0.05 rad bound
