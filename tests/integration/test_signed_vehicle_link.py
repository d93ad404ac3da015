"""MAVLink 2 signing on the vehicle link, end to end: sim-vehicle --signing-key + the daemon."""

import json
import math

import pytest

from companion.link.signing import fingerprint, write_key
from tests.integration.harness import Peer, free_udp_ports, wait_for
from tests.integration.test_daemon import daemon_config

pytestmark = pytest.mark.timeout(180)


def final_stats(proc, tag: str) -> dict:
    for line in proc.log().splitlines():
        if line.startswith(tag + " stats "):
            return json.loads(line[len(tag) + 7:])
    raise AssertionError(f"no final stats line in {proc.name}'s log:\n{proc.log()[-2000:]}")


def test_daemon_flies_a_vehicle_over_a_signed_link(procs, tmp_path):
    key = write_key(tmp_path / "fc.key")
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)  # the ground-station stream is not signed: it reads what it gets
    try:
        v = procs.sim_vehicle(1, vport, "--start=2.0,0.0", "--signing-key", str(tmp_path / "fc.key"), gcs_port=gcs_port)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, signing_key_file="fc.key")
        d = procs.spawn("companion-1", "-m", "companion", "--sysid", "1", "--config", str(cfg))
        wait_for(lambda: "phase climb -> encircle" in d.log(), 40, "the daemon to engage over the signed link", watch=(v, d))
        p0 = gcs.get(1).position
        wait_for(lambda: abs(math.atan2(gcs.get(1).position.east_m, gcs.get(1).position.north_m)
                             - math.atan2(p0.east_m, p0.north_m)) > 0.1, 20, "the vehicle to circle")
        assert gcs.mode(1) == "OFFBOARD" and gcs.armed(1)
        assert f"vehicle link udpin:127.0.0.1:{vport} (signed, key {fingerprint(key)})" in d.log()
        assert d.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    ds, vs = final_stats(d, "companion"), final_stats(v, "sim-vehicle")
    assert ds["stats"]["setpoints_sent"] > 100
    for reason in ("unsigned", "bad_signature", "replay"):
        assert reason not in ds["vehicle_rx_errors"], ds
        assert reason not in vs["rx_errors"]["offboard"], vs


def test_wrong_key_or_no_key_gets_no_control_of_a_signed_vehicle(procs, tmp_path):
    """Two daemons, each against its own signed vehicle: one with another key, one with none."""
    write_key(tmp_path / "fc.key")
    write_key(tmp_path / "other.key")
    base = free_udp_ports(4)
    vehicles, daemons = {}, {}
    for sysid, vport, key in ((1, base, "other.key"), (2, base + 1, None)):
        vehicles[sysid] = procs.sim_vehicle(sysid, vport, "--signing-key", str(tmp_path / "fc.key"))
        sub = tmp_path / f"d{sysid}"
        sub.mkdir()
        if key:
            (sub / key).write_bytes((tmp_path / key).read_bytes())
            (sub / key).chmod(0o600)
        extra = {"signing_key_file": key} if key else {}
        cfg = daemon_config(sub, f"udpin:127.0.0.1:{vport}", base + 3, **extra)
        daemons[sysid] = procs.spawn(f"companion-{sysid}", "-m", "companion", "--sysid", str(sysid), "--config", str(cfg))
    watch = (*vehicles.values(), *daemons.values())
    # The wrong-key daemon hears nothing it believes: its status line counts the vehicle's frames.
    wait_for(lambda: "vehicle_bad_signature=" in daemons[1].log(), 30, "the wrong-key daemon to count bad signatures", watch=watch)
    # The keyless daemon believes the vehicle (it checks nothing) and asks for OFFBOARD, in vain.
    wait_for(lambda: "request OFFBOARD (attempt 3/" in daemons[2].log(), 40, "the keyless daemon to retry OFFBOARD", watch=watch)
    assert "phase wait_vehicle -> " not in daemons[1].log()  # never saw a heartbeat it accepts
    for p in daemons.values():
        assert p.stop() == 0
    for sysid, p in vehicles.items():
        assert p.stop() == 0
    v1, v2 = final_stats(vehicles[1], "sim-vehicle"), final_stats(vehicles[2], "sim-vehicle")
    assert v1["rx_errors"]["offboard"].get("bad_signature", 0) >= 1, v1  # its heartbeats (1 Hz)
    assert v2["rx_errors"]["offboard"].get("unsigned", 0) >= 20, v2  # heartbeats, setpoints, commands
    for vs in (v1, v2):
        assert [m for _, m in vs["mode_log"] if "OFFBOARD" in m] == [], vs["mode_log"]
        assert not any(k.startswith("cmd_") for k in vs["stats"]), vs["stats"]  # no command was even considered
    d1 = final_stats(daemons[1], "companion")
    assert d1["vehicle_rx_errors"].get("bad_signature", 0) >= 20 and d1["phase"] in ("wait_vehicle", "stopping")
