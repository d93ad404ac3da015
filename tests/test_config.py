"""Config errors: one clear message naming file and key, exit code 2, no traceback."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion import processes
from companion.config import ConfigError, load_control, load_model
from companion.lab.scenario import load_scenario
from companion.control.controller import ControllerSettings
from tests.conftest import CONFIGS, REPO, SCENARIOS, run_companion


def test_shipped_configs_load():
    for p in sorted(SCENARIOS.glob("*.yaml")):
        sc = load_scenario(p)
        assert sc.vehicles and sc.duration_s > sc.requirements.after_s
    load_model(CONFIGS / "qball.yaml")


def test_control_yaml_documents_the_built_in_defaults():
    assert load_control(CONFIGS / "control.yaml") == ControllerSettings()


def test_the_papers_scenarios_are_case1_and_case2_with_the_papers_law():
    import dataclasses

    assert load_control(CONFIGS / "control-paper.yaml") == dataclasses.replace(ControllerSettings(), formation_law="ring")
    for case in ("case1", "case2"):
        ours, paper = load_scenario(SCENARIOS / f"{case}.yaml"), load_scenario(SCENARIOS / f"{case}-paper.yaml")
        assert (ours.control.formation_law, paper.control.formation_law) == ("slots", "ring")
        same = dataclasses.replace(paper, name=ours.name, description=ours.description, source=ours.source,
                                   control=ours.control)
        assert same == ours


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
    ("observer time constant", set_in("control", {"disturbance_observer": {"time_constant_s": 0.0}}),
     "control.disturbance_observer.time_constant_s", "expected a number > 0"),
    ("observer switch not a bool", set_in("control", {"disturbance_observer": {"enabled": "yes"}}),
     "control.disturbance_observer.enabled", "expected true or false"),
    ("bad start", lambda d: d["vehicles"][0].update(start={"north_m": 1.0}), "vehicles[0].start", "give both north_m and east_m"),
    ("duplicate sysid", lambda d: d["vehicles"][1].update(sysid=1), "vehicles[1].sysid", "duplicate sysid 1"),
    ("sysid range", lambda d: d["vehicles"][1].update(sysid=300), "vehicles[1].sysid", "<= 255"),
    ("missing model file", set_in("model", "nowhere.yaml"), "model", "file not found"),
    ("after_s past the end", set_in("requirements.after_s", 500.0), "requirements.after_s", "before duration_s"),
    ("vehicles not a list", set_in("vehicles", {"a": 1}), "vehicles", "expected a list"),
    ("faults typo", set_in("faults.vehicle_link.uplnk", {}), "faults.vehicle_link.uplnk", "unknown key"),
    ("faults key typo", set_in("faults.team_bus.loss", 5), "faults.team_bus.loss", "unknown key (expected one of: blackouts, duplicate_pct"),
    ("loss over 100", set_in("faults.team_bus.loss_pct", 120), "faults.team_bus.loss_pct", "expected a number >= 0 and <= 100"),
    ("negative latency", set_in("faults.vehicle_link.downlink.latency_ms", -5), "faults.vehicle_link.downlink.latency_ms", "expected a number >= 0"),
    ("jitter not a number", set_in("faults.vehicle_link.uplink.jitter_ms", "10ms"), "faults.vehicle_link.uplink.jitter_ms", "expected a finite number >= 0"),
    ("negative duplicate", set_in("faults.team_bus.duplicate_pct", -1), "faults.team_bus.duplicate_pct", ">= 0 and <= 100"),
    ("blackout backwards", set_in("faults.team_bus.blackouts", [{"start_s": 5, "end_s": 1}]), "faults.team_bus.blackouts[0]", "end_s must be after start_s"),
    ("blackout as a pair", set_in("faults.team_bus.blackouts", [[1, 2]]), "faults.team_bus.blackouts[0]", "expected a mapping"),
    ("unknown plant", set_in("plant", "rigid"), "plant", "expected one of 'qball', 'cascaded'"),
    ("cascaded typo", set_in("cascaded.velocity_p", 2.0), "cascaded.velocity_p", "unknown key (expected one of: attitude_time_constant_s"),
    ("cascaded zero accel", set_in("cascaded.max_accel_m_s2", 0.0), "cascaded.max_accel_m_s2", "expected a number > 0 and <= 50"),
    ("cascaded negative noise", set_in("cascaded.estimator.position_gm_std_m", -0.01), "cascaded.estimator.position_gm_std_m",
     "expected a number >= 0"),
    ("cascaded switch not a bool", set_in("cascaded.extrapolate_target", 1), "cascaded.extrapolate_target", "expected true or false"),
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
    return run_companion("simulate", str(path), "--duration-s", "1")  # in process: these runs end at the config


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


def test_scenario_faults_load_in_vehicle_time():
    sc = load_scenario(SCENARIOS / "case2-lossy.yaml")
    for f in (sc.faults.vehicle_link.uplink, sc.faults.vehicle_link.downlink, sc.faults.team_bus):
        assert (f.loss_pct, f.latency_ms, f.jitter_ms) == (20.0, 50.0, 10.0)
    assert not load_scenario(SCENARIOS / "case2.yaml").faults.active
    # what the lossy run must achieve: twice Case 2's networked bounds, over the last half of its 60 s
    base, lossy = load_scenario(SCENARIOS / "case2.yaml").swarm_requirements, sc.swarm_requirements
    assert lossy == dataclasses.replace(base.scaled(2.0), after_s=sc.duration_s / 2)


def test_swarm_hands_each_vehicle_its_faults(tmp_path):
    from companion.config import load_companion
    from companion.lab.swarm import Swarm, SwarmOptions, write_configs

    sc = load_scenario(SCENARIOS / "case2-lossy.yaml")
    opts = SwarmOptions(speedup=4.0, log_dir=tmp_path)
    cpaths, _ = write_configs(sc, opts, 14550)
    seeds = set()
    for sysid, path in cpaths.items():
        bus = load_companion(path).team.faults
        assert not bus.tx.active  # each receiver loses on its own: rx only
        # vehicle time -> wall time: the daemon does not know the speedup
        assert (bus.rx.loss_pct, bus.rx.latency_ms, bus.rx.jitter_ms) == (20.0, 12.5, 2.5)
        seeds.add(bus.rx.seed)
        flags = Swarm(sc, opts)._fault_flags(sysid)
        assert flags[0::2] == ["--uplink-faults", "--downlink-faults"]
        assert all("latency_ms=50.0" in f and "loss_pct=20.0" in f for f in flags[1::2])
    assert len(seeds) == len(cpaths)  # independent draws per vehicle
    assert Swarm(load_scenario(SCENARIOS / "case2.yaml"), opts)._fault_flags(1) == []


def test_companion_config_team_faults(tmp_path):
    from companion.config import load_companion

    p = tmp_path / "companion.yaml"
    good = yaml.safe_load((CONFIGS / "companion.yaml").read_text())
    good["model"], good["control"] = str(CONFIGS / "qball.yaml"), str(CONFIGS / "control.yaml")
    good["team"]["faults"] = {"tx": {"loss_pct": 10}, "rx": {"latency_ms": 25, "blackouts": [{"start_s": 30, "end_s": 31}]}}
    p.write_text(yaml.safe_dump(good))
    f = load_companion(p).team.faults
    assert f.tx.loss_pct == 10 and f.rx.latency_ms == 25 and f.rx.blackouts[0].end_s == 31
    good["team"]["faults"] = {"rx": {"reorder_pct": 101}}
    p.write_text(yaml.safe_dump(good))
    with pytest.raises(ConfigError) as info:
        load_companion(p)
    assert info.value.key == "team.faults.rx.reorder_pct" and "<= 100" in info.value.message


def test_sim_vehicle_config_faults(tmp_path):
    from sim_vehicle.config import load_sim_vehicle

    data = yaml.safe_load((CONFIGS / "sim_vehicle.yaml").read_text())
    data["sim_vehicle"]["model"] = str(CONFIGS / "qball.yaml")
    data["sim_vehicle"]["faults"] = {"downlink": {"loss_pct": 20, "latency_ms": 50}}
    p = tmp_path / "sim.yaml"
    p.write_text(yaml.safe_dump(data))
    f = load_sim_vehicle(p).settings.faults
    assert f.downlink.latency_ms == 50 and not f.uplink.active
    data["sim_vehicle"]["faults"] = {"sideways": {}}
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        load_sim_vehicle(p)
    assert info.value.key == "sim_vehicle.faults.sideways" and "expected one of: downlink, uplink" in info.value.message


FLAG_CASES = [
    (["--faults", "loss_pct=200"], "--faults: loss_pct: expected a number >= 0 and <= 100, got 200"),
    (["--faults", "loss=20"], "--faults: loss: unknown key"),
    (["--uplink-faults", "latency_ms=fast"], "--uplink-faults: latency_ms: expected a finite number >= 0, got 'fast'"),
    (["--downlink-faults", "20"], "--downlink-faults: expected KEY=VALUE"),
    (["--faults", "blackout=5"], "--faults: blackout: expected START_S:END_S"),
    (["--faults", "blackout=5:3"], "--faults: blackouts[0]: end_s must be after start_s"),
    (["--faults", "loss_pct=1,loss_pct=2"], "--faults: loss_pct: given twice"),
]


@pytest.mark.parametrize("flags,expect", FLAG_CASES, ids=[" ".join(c[0]) for c in FLAG_CASES])
def test_sim_vehicle_fault_flag_errors_name_the_flag(flags, expect):
    r = subprocess.run([sys.executable, "-m", "sim_vehicle", "--sysid", "1", "--gcs", "off", *flags],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().startswith("sim-vehicle: config error: " + expect), r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_fault_flags_replace_per_direction():
    import argparse

    from companion.config import parse_faults_flag
    from sim_vehicle.cli import _with_fault_flags
    from sim_vehicle.config import load_sim_vehicle

    cfg = load_sim_vehicle(CONFIGS / "sim_vehicle.yaml")
    args = argparse.Namespace(faults="loss_pct=20,latency_ms=50", uplink_faults="none", downlink_faults=None)
    f = _with_fault_flags(cfg, args, parse_faults_flag).settings.faults
    assert not f.uplink.active
    assert (f.downlink.loss_pct, f.downlink.latency_ms) == (20.0, 50.0)


SIM_FLAG_CASES = [
    (["--wind", "0.1"], "sim-vehicle: error: --wind: expected NORTH_M_S2,EAST_M_S2[,GUST_STD_M_S2]"),
    (["--wind", "0.1,nan"], "sim-vehicle: error: --wind: expected NORTH_M_S2,EAST_M_S2[,GUST_STD_M_S2]"),
    (["--wind", "0.1,0.2,-1"], "sim-vehicle: error: --wind: expected NORTH_M_S2,EAST_M_S2[,GUST_STD_M_S2]"),
    (["--origin", "91,8"], "sim-vehicle: error: --origin: expected LAT_DEG,LON_DEG[,ALT_M]"),
    (["--origin", "47"], "sim-vehicle: error: --origin: expected LAT_DEG,LON_DEG[,ALT_M]"),
    (["--autopilot", "inav"], "sim-vehicle: error: argument --autopilot: invalid choice: 'inav'"),
    (["--model", "/nonexistent/model.yaml"], "sim-vehicle: config error: /nonexistent/model.yaml: file not found"),
]


@pytest.mark.parametrize("flags,expect", SIM_FLAG_CASES, ids=[" ".join(c[0]) for c in SIM_FLAG_CASES])
def test_sim_vehicle_flag_errors_are_one_clear_line(flags, expect):
    r = subprocess.run([sys.executable, "-m", "sim_vehicle", "--sysid", "1", "--gcs", "off", *flags],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert expect in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_sim_vehicle_wind_and_model_flags_reach_the_emulator(tmp_path):
    import json
    import signal

    model = tmp_path / "heavy.yaml"
    model.write_text("model:\n  north: {a1_per_s: 1.5, a0_per_s2: 1.0, b_per_s2: 1.0}\n  east: {a1_per_s: 1.1, a0_per_s2: 1.4, b_per_s2: 1.4}\n")
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(30)
    p = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--sysid", "1", "--gcs", "off",
                          "--offboard", f"127.0.0.1:{sock.getsockname()[1]}",
                          "--wind", "0.1,-0.2,0.05", "--model", str(model), "--autopilot", "ardupilot", "--origin=-33.9,151.2,40"],
                         stderr=subprocess.PIPE, text=True, preexec_fn=processes.die_with_parent)
    try:
        sock.recvfrom(65536)  # its first HEARTBEAT: it is up and handles SIGTERM
    finally:
        sock.close()
        p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=30)[1]
    assert p.returncode == 0, err
    st = json.loads(next(line for line in err.splitlines() if line.startswith("sim-vehicle stats "))[len("sim-vehicle stats "):])
    assert st["autopilot"] == "ardupilot"
    assert st["disturbance"]["constant_north_m_s2"] == 0.1 and st["disturbance"]["constant_east_m_s2"] == -0.2
    assert st["disturbance"]["gust_std_m_s2"] == 0.05
    assert st["model"]["north"]["a1_per_s"] == 1.5 and st["model"]["east"]["b_per_s2"] == 1.4


def write_sim_vehicle(tmp_path: Path, mutate) -> Path:
    data = yaml.safe_load((CONFIGS / "sim_vehicle.yaml").read_text())
    data["sim_vehicle"]["model"] = str(CONFIGS / "qball.yaml")
    mutate(data["sim_vehicle"])
    p = tmp_path / "sim.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_sim_vehicle_yaml_documents_the_cascaded_defaults_and_flies_the_cascaded_plant():
    from sim_vehicle.cascaded import CascadedSettings
    from sim_vehicle.config import _SimVehicleFile, load_sim_vehicle

    settings = load_sim_vehicle(CONFIGS / "sim_vehicle.yaml").settings
    # like the real stacks by default, in the file and in the code (the paper's scenarios say qball)
    assert settings.plant == "cascaded" == _SimVehicleFile.plant
    assert settings.cascaded == CascadedSettings()


@pytest.mark.parametrize("key,value,expect", [
    ("plant", "px4", "expected one of 'qball', 'cascaded'"),
    ("cascaded.position_p_per_s", 0, "expected a number > 0 and <= 20"),
    ("cascaded.estimator.velocity_gm_tau_s", 0.0, "expected a number > 0"),
    ("cascaded.estimator.sigma", 1.0, "unknown key (expected one of: position_gm_std_m"),
    ("cascaded.setpoint_latency_s", "20ms", "expected a finite number >= 0 and <= 2"),
])
def test_sim_vehicle_cascaded_config_errors_name_file_and_key(tmp_path, key, value, expect):
    from sim_vehicle.config import load_sim_vehicle

    p = write_sim_vehicle(tmp_path, set_in(key, value))
    with pytest.raises(ConfigError) as info:
        load_sim_vehicle(p)
    assert (info.value.file, info.value.key) == (str(p), "sim_vehicle." + key)
    assert expect in info.value.message


def test_sim_vehicle_cascaded_section_and_plant_flag(tmp_path):
    from sim_vehicle.config import load_sim_vehicle

    p = write_sim_vehicle(tmp_path, lambda d: d.update(plant="cascaded", cascaded={"velocity_d": 0.2, "estimator": {"position_gm_std_m": 0.05}}))
    s = load_sim_vehicle(p).settings
    assert s.plant == "cascaded" and s.cascaded.velocity_d == 0.2 and s.cascaded.estimator.position_gm_std_m == 0.05
    assert s.cascaded.velocity_p_per_s == 2.0  # the rest keeps its defaults
    r = subprocess.run([sys.executable, "-m", "sim_vehicle", "--sysid", "1", "--gcs", "off", "--plant", "rigid"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--plant: invalid choice: 'rigid'" in r.stderr and "Traceback" not in r.stderr


def test_scenario_plant_reaches_every_emulator(tmp_path):
    from sim_vehicle.config import load_sim_vehicle
    from companion.lab.swarm import Swarm, SwarmOptions, write_configs

    default = load_scenario(SCENARIOS / "case2.yaml")
    assert default.plant == "qball"
    p = write_scenario(tmp_path, lambda d: d.update(plant="cascaded", cascaded={"max_speed_m_s": 4.0, "estimator": {"velocity_gm_std_m_s": 0.0}}))
    sc = load_scenario(p)
    assert sc.plant == "cascaded" and sc.cascaded.max_speed_m_s == 4.0 and sc.cascaded.estimator.velocity_gm_std_m_s == 0.0
    for scenario, kind in ((default, "qball"), (sc, "cascaded")):
        opts = SwarmOptions(log_dir=tmp_path / kind)
        cpaths, spath = write_configs(scenario, opts, 14550)
        settings = load_sim_vehicle(spath).settings
        assert settings.plant == kind and settings.cascaded == scenario.cascaded
        for sysid, name, argv in Swarm(scenario, opts).commands(cpaths, spath, world=None):
            if name.startswith("sim-vehicle"):
                assert argv[argv.index("--plant") + 1] == kind


def test_swarm_writes_loadable_daemon_configs_with_its_bus_address(tmp_path):
    """One host by default; across machines the subnet's broadcast, and telemetry to a GCS elsewhere."""
    from companion.config import load_companion
    from companion.lab.swarm import Swarm, SwarmOptions, write_configs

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


def test_the_documented_px4_sih_like_set_loads():
    """README's PX4-SIH-like `cascaded:` set (also in configs/sim_vehicle.yaml's comments) is valid."""
    from companion.config import build
    from sim_vehicle.cascaded import CascadedSettings

    readme = (CONFIGS.parent / "README.md").read_text()
    block = readme.split("PX4-SIH-like set", 1)[1].split("```yaml", 1)[1].split("```", 1)[0]
    s = build(CascadedSettings, yaml.safe_load(block)["cascaded"], "README.md", "cascaded")
    assert (s.position_p_per_s, s.velocity_p_per_s, s.extrapolate_target) == (1.5, 3.0, False)
    commented = (CONFIGS / "sim_vehicle.yaml").read_text().split("A PX4-SIH-like set", 1)[1]
    lines = [ln.strip()[1:].strip() for ln in commented.splitlines() if ln.strip().startswith("#")]
    text = "\n".join(ln for ln in lines if ln.startswith(("cascaded:", "velocity", "extrapolate", "estimator", "max_", "position")))
    assert build(CascadedSettings, yaml.safe_load(text)["cascaded"], "sim_vehicle.yaml", "cascaded") == s


def test_bounds_live_next_to_their_fields_whoever_loads_them_first(tmp_path):
    """A bound is the field's own annotation (companion.bounds), not a table another module has to
    fill at import: sim-vehicle alone, without the scenario loader ever imported, refuses a negative
    gust spread, naming the file and the key."""
    p = write_sim_vehicle(tmp_path, lambda s: s.setdefault("disturbance", {}).update(gust_std_m_s2=-1.0))
    code = ("import sys\nfrom sim_vehicle.config import load_sim_vehicle\nfrom companion.config import ConfigError\n"
            f"try:\n    load_sim_vehicle({str(p)!r})\nexcept ConfigError as exc:\n    print(exc)\n"
            "assert 'companion.lab.scenario' not in sys.modules\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"{p}: sim_vehicle.disturbance.gust_std_m_s2: expected a number >= 0, got -1.0"


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_swarm_options_refuse_a_speedup_or_engage_timeout_that_is_not_a_finite_positive_number(value):
    from companion.lab.swarm import SwarmOptions

    for name in ("speedup", "engage_timeout_s"):
        with pytest.raises(ValueError, match=f"SwarmOptions.{name}: expected a finite number > 0"):
            SwarmOptions(**{name: value})


@pytest.mark.parametrize("flag", ["--speedup", "--engage-timeout-s"])
def test_swarm_cli_refuses_a_zero_speedup_or_engage_timeout_naming_the_flag(flag):
    r = run_companion("swarm", str(SCENARIOS / "case2.yaml"), flag, "0")
    assert r.returncode == 2 and f"argument {flag}: expected a number > 0, got '0'" in r.stderr
