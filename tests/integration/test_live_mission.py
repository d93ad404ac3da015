"""``companion mission`` against running daemons: separate processes, real UDP, real MAVLink.

Two emulated vehicles, two daemons on a team bus; the ground station is the CLI, run as a
process, talking to daemon 1's GCS link only.  Free ports (nothing well-known), so no namespace."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from companion.config import companion_yaml
from companion.link.signing import write_key
from tests.integration.harness import REPO, Peer, final_stats, free_udp_ports, wait_for

pytestmark = [pytest.mark.timeout(240), pytest.mark.xdist_group("team")]


def _config(tmp_path, sysid: int, vport: int, bus_port: int, gcs_port: int, key_file: str | None = None):
    p = tmp_path / f"companion-{sysid}.yaml"
    gcs = {"url": f"udpin:127.0.0.1:{gcs_port}"}
    if key_file:
        gcs["signing_key_file"] = key_file
    p.write_text(companion_yaml(f"udpin:127.0.0.1:{vport}", bus_port, model=str(REPO / "configs" / "qball.yaml"),
                                control=str(REPO / "configs" / "control.yaml"), status_interval_s=1.0, gcs=gcs))
    return p


def _mission(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion", "mission", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=REPO)


def _radius(gcs: Peer, sysid: int) -> float:
    p = gcs.get(sysid).position
    return math.hypot(p.north_m, p.east_m)


def test_the_mission_cli_changes_the_whole_teams_circle_and_reports_refusals(procs, tmp_path):
    base = free_udp_ports(7)
    vports, gcs_port, bus_port, ports = (base, base + 1), base + 2, base + 3, (base + 4, base + 5)
    key = tmp_path / "gcs.key"
    write_key(key)
    gcs = Peer(gcs_port)
    try:
        vs = [procs.sim_vehicle(s, vports[s - 1], f"--start={2.0 * math.cos(a)},{2.0 * math.sin(a)}", gcs_port=gcs_port)
              for s, a in ((1, 0.0), (2, math.pi))]
        ds = [procs.spawn(f"companion-{s}", "-m", "companion", "--sysid", str(s), "--config",
                          str(_config(tmp_path, s, vports[s - 1], bus_port, ports[s - 1], str(key) if s == 1 else None)))
              for s in (1, 2)]
        for d in ds:
            wait_for(lambda d=d: "phase climb -> encircle" in d.log(), 60, f"{d.name} to engage", watch=(*vs, *ds))
        url = f"udpout:127.0.0.1:{ports[0]}"

        unsigned = _mission("--url", url, "--radius", "3", "--timeout", "1")
        assert unsigned.returncode == 2, unsigned.stdout + unsigned.stderr  # dropped by daemon 1's signed GCS link: no answer

        ok = _mission("--url", url, "--key", str(key), "--radius", "3")
        assert ok.returncode == 0, ok.stdout + ok.stderr
        assert "accepted" in ok.stdout
        wait_for(lambda: all(abs(_radius(gcs, s) - 3.0) < 0.05 for s in (1, 2)), 60, "both vehicles on the 3 m circle",
                 watch=(*vs, *ds))

        refused = _mission("--url", url, "--key", str(key), "--radius", "100")
        assert refused.returncode == 1, refused.stdout + refused.stderr
        assert "refused" in refused.stdout and "outside mission.limits [1, 30] m" in refused.stdout, refused.stdout  # the whole reason (chunked)

        show = _mission("--url", url, "--key", str(key), "--show")
        assert show.returncode == 0 and "ENC_RADIUS" in show.stdout and "ENC_MIS_SEQ" in show.stdout
        assert "ENC_MIS_SEQ = 1" in show.stdout and "ENC_RADIUS = 3" in show.stdout, show.stdout
    finally:
        gcs.close()
    for d in ds:
        assert d.stop() == 0
    s1, s2 = final_stats(ds[0], "companion"), final_stats(ds[1], "companion")
    assert s1["gcs_rx_errors"].get("unsigned", 0) >= 1
    assert s1["mission"]["seq"] == 1 and s1["mission"]["update_accepted"] == 1 and s1["mission"]["update_refused"] == 1
    assert s2["mission"]["seq"] == 1 and s2["mission"]["origin"] == 1 and s2["mission"]["team_mission_taken"] == 1
