"""Config errors: one clear message naming file and key, exit code 2, no traceback."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.config import ConfigError, load_control, load_model
from companion.scenario import load_scenario
from companion.control.controller import ControllerSettings
from tests.conftest import CONFIGS, SCENARIOS


def test_shipped_configs_load():
    for p in sorted(SCENARIOS.glob("*.yaml")):
        sc = load_scenario(p)
        assert sc.vehicles and sc.duration_s > sc.requirements.after_s
    load_model(CONFIGS / "qball.yaml")


def test_control_yaml_documents_the_built_in_defaults():
    assert load_control(CONFIGS / "control.yaml") == ControllerSettings()


def write_scenario(tmp_path: Path, mutate) -> Path:
    data = yaml.safe_load((SCENARIOS / "case2.yaml").read_text())
    data["model"] = str(CONFIGS / "qball.yaml")
    data["control"] = str(CONFIGS / "control.yaml")
    mutate(data)
    p = tmp_path / "scenario.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def set_in(path, value):
    def mutate(d):
        keys = path.split(".")
        for k in keys[:-1]:
            d = d[int(k)] if isinstance(d, list) else d.setdefault(k, {})
        d[keys[-1]] = value

    return mutate


CASES = [
    ("unknown key", set_in("mission.raduis_m", 2.0), "mission.raduis_m", "unknown key"),
    ("wrong type", set_in("mission.radius_m", "two"), "mission.radius_m", "expected a finite number > 0"),
    ("out of range", set_in("mission.radius_m", -1.0), "mission.radius_m", "expected a number > 0"),
    ("bool for number", set_in("duration_s", True), "duration_s", "expected a finite number"),
    ("integer wanted", set_in("seed", 1.5), "seed", "expected an integer"),
    ("inline control horizon", set_in("control", {"mpc": {"horizon": 0}}), "control.mpc.horizon", "expected an integer >= 1"),
    ("inline control typo", set_in("control", {"mpc": {"wieghts": {}}}), "control.mpc.wieghts", "unknown key"),
    ("bad start", lambda d: d["vehicles"][0].update(start={"north_m": 1.0}), "vehicles[0].start", "give both north_m and east_m"),
    ("duplicate sysid", lambda d: d["vehicles"][1].update(sysid=1), "vehicles[1].sysid", "duplicate sysid 1"),
    ("sysid range", lambda d: d["vehicles"][1].update(sysid=300), "vehicles[1].sysid", "<= 255"),
    ("missing model file", set_in("model", "nowhere.yaml"), "model", "file not found"),
    ("after_s past the end", set_in("requirements.after_s", 500.0), "requirements.after_s", "before duration_s"),
    ("vehicles not a list", set_in("vehicles", {"a": 1}), "vehicles", "expected a list"),
]


@pytest.mark.parametrize("label,mutate,key,expect", CASES, ids=[c[0] for c in CASES])
def test_config_errors_name_file_and_key(tmp_path, label, mutate, key, expect):
    p = write_scenario(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_scenario(p)
    assert info.value.file == str(p)
    assert info.value.key == key
    assert expect in info.value.message


def run_simulate(path):
    return subprocess.run(
        [sys.executable, "-m", "companion", "simulate", str(path), "--duration-s", "1"],
        capture_output=True, text=True, timeout=120,
    )


@pytest.mark.parametrize("label,mutate,key,expect", CASES[:4], ids=[c[0] for c in CASES[:4]])
def test_cli_config_error_exits_2_without_traceback(tmp_path, label, mutate, key, expect):
    p = write_scenario(tmp_path, mutate)
    r = run_simulate(p)
    assert r.returncode == 2
    assert f"{p}: {key}: " in r.stderr and expect in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_error_inside_a_referenced_file_names_that_file(tmp_path):
    bad_model = tmp_path / "model.yaml"
    bad_model.write_text("model:\n  north: {a1_per_s: 1, a0_per_s2: 1, b_per_s2: 0}\n  east: {a1_per_s: 1, a0_per_s2: 1, b_per_s2: 1}\n")
    p = write_scenario(tmp_path, set_in("model", str(bad_model)))
    r = run_simulate(p)
    assert r.returncode == 2
    assert f"{bad_model}: model.north.b_per_s2: expected a number > 0, got 0" in r.stderr


def test_missing_file_and_invalid_yaml(tmp_path):
    r = run_simulate(tmp_path / "absent.yaml")
    assert r.returncode == 2 and "absent.yaml: file not found" in r.stderr and "Traceback" not in r.stderr
    p = tmp_path / "broken.yaml"
    p.write_text("name: x\nvehicles: [\n")
    r = run_simulate(p)
    assert r.returncode == 2 and "broken.yaml: invalid YAML at line" in r.stderr and "Traceback" not in r.stderr


def test_missing_required_key(tmp_path):
    p = write_scenario(tmp_path, lambda d: d.pop("vehicles"))
    with pytest.raises(ConfigError) as info:
        load_scenario(p)
    assert info.value.key == "vehicles" and "missing required key" in info.value.message


def test_swarm_writes_loadable_daemon_configs_with_its_bus_address(tmp_path):
    """One host by default; across machines the subnet's broadcast, and telemetry to a GCS elsewhere."""
    from companion.config import load_companion
    from companion.swarm import Swarm, SwarmOptions, write_configs

    sc = load_scenario(SCENARIOS / "case2.yaml")
    for address in (None, "10.77.3.255"):
        extra = {} if address is None else {"bus_address": address}
        opts = SwarmOptions(log_dir=tmp_path / str(address), bus_port=15000, **extra)
        cpaths, spath = write_configs(sc, opts, 14550)
        for sysid, path in cpaths.items():
            team = load_companion(path).team
            assert (team.broadcast_address, team.port, team.bind_address) == (address or "127.255.255.255", 15000, "0.0.0.0")
        sw = Swarm(sc, opts)
        default = sw.commands(cpaths, spath, world=tmp_path / "w.clock")
        apart = sw.commands(cpaths, spath, world=None, gcs_host="10.77.3.254")
        assert [(s, n) for s, n, _ in default] == [(s, n) for s, n, _ in apart] == \
            [(1, "sim-vehicle-1"), (2, "sim-vehicle-2"), (3, "sim-vehicle-3"), (1, "companion-1"), (2, "companion-2"), (3, "companion-3")]
        for (_, name, a), (_, _, b) in zip(default, apart):
            if name.startswith("sim-vehicle"):
                assert "--world" in a and "--world" not in b
                assert a[a.index("--gcs") + 1] == f"127.0.0.1:{sw.gcs_port}" and b[b.index("--gcs") + 1] == f"10.77.3.254:{sw.gcs_port}"
            else:
                assert a == b
