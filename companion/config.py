"""YAML configuration -> frozen dataclasses, validated once at load.

Every mistake raises ``ConfigError`` whose message names the file, the key
(dotted path, list items as ``[i]``) and what was expected, e.g.::

    configs/scenarios/case2.yaml: control.mpc.horizon: expected an integer >= 1, got -3

Unknown keys are rejected (a typo never silently falls back to a default).
A field's valid range is its annotation (``companion.bounds``: ``Positive``,
``Annotated[int, Range(ge=1, le=100)]``), read here when the field is built.
Files may reference other files by path (``model: ../qball.yaml``); paths
are relative to the file that names them.

Where things live:

* vehicle model (a1, a0, b per axis): ``configs/qball.yaml`` (``model:``)
* controller tuning (horizon, weights, limits, solver, formation gain):
  ``configs/control.yaml`` (``control:``)
* the daemon (vehicle link, team bus, mission): ``configs/companion.yaml``
* scenarios (the team, start positions, what a run must achieve):
  ``companion.lab.scenario``, e.g. ``configs/scenarios/case2.yaml``
"""

from __future__ import annotations

import dataclasses
import math
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from companion.control.model import AxisModel, VehicleModel
from companion.bounds import Positive, Range
from companion.control.settings import ControllerSettings, Mission
from companion.errors import ConfigError  # noqa: F401 (re-exported: the loaders' error)
from companion.link.impair import LinkFaults, TeamBusFaults


# ---------------------------------------------------------------------------
# Generic builder
# ---------------------------------------------------------------------------

def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return str(tp)


def _got(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def build(cls: type, data: Any, file: str | Path, key: str = "") -> Any:
    """Build dataclass ``cls`` from parsed YAML ``data``; reject unknown keys."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(file, key or "(top level)", f"expected a mapping, got {_got(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = get_type_hints(cls, include_extras=True)
    unknown = [k for k in data if k not in fields]
    if unknown:
        k = unknown[0]
        raise ConfigError(
            file, _join(key, str(k)), f"unknown key (expected one of: {', '.join(sorted(fields))})"
        )
    kwargs = {}
    for name, f in fields.items():
        sub = _join(key, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(file, sub, f"missing required key ({_type_name(_bare(hints[name]))})")
            continue
        kwargs[name] = _value(hints[name], data[name], file, sub, None)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(file, key or "(top level)", str(exc)) from None


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _bare(tp: Any) -> Any:
    """The type under ``Annotated[...]`` (its bounds stripped)."""
    return get_args(tp)[0] if get_origin(tp) is Annotated else tp


def _value(tp: Any, value: Any, file: str | Path, key: str, rule: Range | None) -> Any:
    if get_origin(tp) is Annotated:  # Annotated[float, Range(...)]: the field's bounds (companion.bounds)
        base, *meta = get_args(tp)
        return _value(base, value, file, key, next((m for m in meta if isinstance(m, Range)), rule))
    if tp is Any:  # resolved later by the caller (e.g. a path or an inline section)
        return value
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        inner = [o for o in options if o is not type(None)]
        return _value(inner[0], value, file, key, rule)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(file, key, f"expected one of {', '.join(map(repr, choices))}, got {_got(value)}")
        return value
    if origin is tuple:
        (item_tp, _ellipsis) = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(file, key, f"expected a list, got {_got(value)}")
        return tuple(_value(item_tp, v, file, f"{key}[{i}]", rule) for i, v in enumerate(value))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return build(tp, value, file, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, f"expected true or false, got {_got(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, key, f"expected {rule.describe('an integer') if rule else 'an integer'}, got {_got(value)}")
        _check_range(value, file, key, rule, "an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(file, key, f"expected {rule.describe('a finite number') if rule else 'a finite number'}, got {_got(value)}")
        _check_range(float(value), file, key, rule, "a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, f"expected a string, got {_got(value)}")
        return value
    raise TypeError(f"config type {tp!r} at {key} not supported")  # programming error


def _check_range(value: float, file: str | Path, key: str, rule: Range | None, kind: str) -> None:
    if rule is not None and not rule.contains(value):
        raise ConfigError(file, key, f"expected {rule.describe(kind)}, got {_got(value)}")


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------


def read_yaml(path: str | Path) -> Any:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(path, "", f"invalid YAML{where}: {problem}") from None


def only_section(data: Any, path: Path, section: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(path, "(top level)", f"expected a mapping with key '{section}', got {_got(data)}")
    extra = [k for k in data if k != section]
    if extra:
        raise ConfigError(path, str(extra[0]), f"unknown key (expected only '{section}')")
    if section not in data:
        raise ConfigError(path, section, "missing required key")
    return data[section]


def section_or_file(value: Any, base: Path, file: Path, key: str, cls: type, section: str) -> Any:
    """A section given inline (mapping) or as a path to a file holding ``section:``."""
    if isinstance(value, str):
        ref = (base.parent / value) if not Path(value).is_absolute() else Path(value)
        try:
            return build(cls, only_section(read_yaml(ref), ref, section), ref, section)
        except ConfigError as exc:
            if exc.message == "file not found" and exc.file == str(ref):
                raise ConfigError(file, key, f"file not found: {ref}") from None
            raise
    return build(cls, value, file, key)


def load_model(path: str | Path) -> VehicleModel:
    """A model file: ``model: {north: {a1_per_s, a0_per_s2, b_per_s2}, east: {...}}``."""
    path = Path(path)
    return build(VehicleModel, only_section(read_yaml(path), path, "model"), path, "model")


def load_control(path: str | Path) -> ControllerSettings:
    path = Path(path)
    return build(ControllerSettings, only_section(read_yaml(path), path, "control"), path, "control")


def model_to_yaml(model: VehicleModel, header: str = "") -> str:
    body = {
        "model": {
            name: {f.name: float(getattr(getattr(model, name), f.name)) for f in dataclasses.fields(AxisModel)}
            for name in ("north", "east")
        }
    }
    lines = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    return lines + yaml.safe_dump(body, sort_keys=False)


# ---------------------------------------------------------------------------
# Addresses
# ---------------------------------------------------------------------------


def offboard_port(sysid: int, base: int = 14540) -> int:
    """PX4 SITL convention: instance i (sysid i+1) talks offboard on 14540 + i."""
    return base + sysid - 1


GCS_PORT_BASE = 14600  # gcs.url's {gcs_port}: 14600 + sysid - 1


def expand_address(template: str, sysid: int, file: str | Path, key: str) -> str:
    try:
        return template.format(offboard_port=offboard_port(sysid), gcs_port=offboard_port(sysid, GCS_PORT_BASE), sysid=sysid)
    except (KeyError, ValueError, IndexError) as exc:
        raise ConfigError(file, key, f"bad placeholder in {template!r} (use {{offboard_port}}, {{gcs_port}} or {{sysid}}): {exc}") from None


def parse_host_port(text: str, file: str | Path, key: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(file, key, f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def parse_faults_flag(text: str, flag: str) -> LinkFaults:
    """``--faults loss_pct=20,latency_ms=50,blackout=30:32`` -> LinkFaults (``none``: a clean link).

    Keys are LinkFaults' fields; ``blackout=START_S:END_S`` may repeat.  Checked by the
    same rules as a config file; a ConfigError names the flag and the key.
    """
    data: dict[str, Any] = {}
    if text.strip().lower() in ("", "none"):
        return LinkFaults()
    for item in text.split(","):
        key, eq, value = (s.strip() for s in item.partition("="))
        if not eq or not key:
            raise ConfigError(flag, "", f"expected KEY=VALUE[,KEY=VALUE...] or 'none', got {item.strip()!r}")
        if key == "blackout":
            start, colon, end = value.partition(":")
            if not colon:
                raise ConfigError(flag, "blackout", f"expected START_S:END_S, got {value!r}")
            data.setdefault("blackouts", []).append({"start_s": _flag_number(start), "end_s": _flag_number(end)})
        elif key == "blackouts":
            raise ConfigError(flag, key, "give each window as blackout=START_S:END_S")
        elif key in data:
            raise ConfigError(flag, key, "given twice")
        else:
            data[key] = _flag_number(value)
    return build(LinkFaults, data, flag)


def _flag_number(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text  # the builder rejects it, naming the key


# ---------------------------------------------------------------------------
# The daemon (companion --sysid N)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleLinkSettings:
    """How the daemon talks to its own vehicle."""

    url: str = "udpin:127.0.0.1:{offboard_port}"  # pymavlink-style; {offboard_port} = 14540 + sysid - 1
    # Which autopilot to expect; "detect" takes it from HEARTBEAT.autopilot. If set and the
    # HEARTBEAT says otherwise, the daemon refuses (a wrong mode number can mean RTL).
    autopilot: Literal["detect", "px4", "ardupilot"] = "detect"
    engage: Literal["auto", "manual"] = "auto"  # manual: wait for the pilot to select OFFBOARD/GUIDED and arm
    # What the setpoints are (docs/how-it-works.md, "Setpoint interfaces"): "position", the paper's path (a
    # position setpoint from feedback linearization through the identified model: a Qball-like
    # position loop); "trajectory", the MPC's planned reference as position + velocity +
    # acceleration, tracked by the autopilot's own cascaded loops (PX4, ArduCopter); "auto",
    # the autopilot profile's choice (trajectory for both PX4 and ArduCopter).
    interface: Literal["auto", "position", "trajectory"] = "auto"
    # After the vehicle left the control mode while we could see it (the pilot or a GCS took over):
    # hands_off: send nothing more until restarted; wait_pilot: stream harmless hold-here setpoints
    # and fly again when the pilot selects the control mode; reengage: request it again after
    # reengage_delay_s.
    after_override: Literal["hands_off", "wait_pilot", "reengage"] = "hands_off"
    reengage_delay_s: Annotated[float, Range(ge=1.0, le=3600.0)] = 10.0
    reengage_max: Annotated[int, Range(ge=1, le=100)] = 3  # after_override: reengage takes the vehicle back at most this often, then hands off
    position_rate_hz: Annotated[float, Range(ge=1.0, le=500.0)] = 50.0  # LOCAL_POSITION_NED requested with MAV_CMD_SET_MESSAGE_INTERVAL
    stream_timeout_s: Positive = 3.0  # no LOCAL_POSITION_NED nor an ACK this long (wall) after asking: ask again, warn
    # Accepted but no LOCAL_POSITION_NED yet (no EKF origin: normal after an ArduPilot boot): said
    # every stream_wait_report_s (wall), a warning only after stream_wait_warn_s.
    stream_wait_report_s: Positive = 15.0
    stream_wait_warn_s: Positive = 120.0
    telemetry_timeout_s: Annotated[float, Range(ge=0.05, le=60.0)] = 1.0  # engaged and no position this long (wall): stop commanding
    altitude_m: Annotated[float, Range(gt=0.0, le=500.0)] = 2.0  # encirclement altitude above the local origin
    setpoint_rate_hz: Annotated[float, Range(ge=2.5, le=200.0)] = 20.0  # SET_POSITION_TARGET_LOCAL_NED stream (vehicle clock)
    heartbeat_rate_hz: Annotated[float, Range(ge=0.2, le=50.0)] = 1.0
    prestream_s: Annotated[float, Range(ge=1.0, le=60.0)] = 1.5  # hold setpoints streamed before asking for OFFBOARD (PX4 needs ~1 s)
    command_retries: Annotated[int, Range(ge=1, le=1000)] = 10  # per command (mode change, arming), each confirmed from HEARTBEAT
    command_retry_interval_s: Annotated[float, Range(ge=0.05, le=60.0)] = 1.0
    climb_tolerance_m: Positive = 0.15
    climb_timeout_s: Positive = 30.0  # vehicle time
    max_setpoint_offset_m: Positive = 5.0  # a setpoint farther than this from the vehicle is clipped and counted
    max_setpoint_speed_m_s: Positive = 2.0  # in a hand-over from a hold to the controller (counted)
    # MAVLink 2 signing on the vehicle link: a 32-byte key file (mode 0600), the same key
    # as the flight controller's; null: the link is not signed.  Relative to this file.
    signing_key_file: str | None = None


@dataclass(frozen=True)
class TeamBusSettings:
    name: str = "encircle"  # the shares' DEBUG_FLOAT_ARRAY name; <= 10 ASCII characters
    broadcast_address: str = "127.255.255.255"  # one host; on a mesh: the subnet broadcast address
    port: Annotated[int, Range(ge=1, le=65535)] = 14660
    bind_address: str = "0.0.0.0"
    stale_after_s: Positive = 1.0  # a teammate unheard this long leaves N
    # The mission flown (after a live update) is shared at once, then this often, so a vehicle
    # that missed an update catches up [s] (companion.operator).
    mission_share_s: Annotated[float, Range(ge=0.05, le=60.0)] = 1.0
    # ... and stays a fixed obstacle for the separation cells where it was last heard (its daemon
    # stopped: its vehicle holds there) this much longer, or until it is heard again [s].
    lost_obstacle_s: Positive = 600.0
    # Test/bench knob: impair the bus (tx before the socket, rx before decoding).  Latency,
    # jitter and hold in wall ms (the daemon does not know an emulator's speedup); blackouts
    # on the vehicle clock (s since the vehicle booted).  See companion/link/impair.py.
    faults: TeamBusFaults = field(default_factory=TeamBusFaults)
    # MAVLink 2 signing on the team bus: a 32-byte key file (mode 0600) every teammate
    # shares (`companion keygen PATH`); null: the bus is not signed.  Relative to this file.
    signing_key_file: str | None = None


@dataclass(frozen=True)
class GcsLinkSettings:
    """A link for ground stations and scripts (``companion mission``), beside the vehicle link.

    What they may ask (``companion.operator``): the ENC_* parameters, MAV_CMD_DO_ORBIT,
    MAV_CMD_DO_FOLLOW.  The same requests also arrive through the vehicle link when the
    autopilot routes its ground station's messages to this companion (component 191).
    """

    # pymavlink-style, e.g. "udpin:0.0.0.0:{gcs_port}" ({gcs_port} = 14600 + sysid - 1); null: no GCS link.
    url: str | None = None
    # MAVLink 2 signing on this link: a 32-byte key file (mode 0600); unsigned or wrongly signed
    # requests are then dropped and counted.  null: not signed.  Relative to this file.
    signing_key_file: str | None = None


@dataclass(frozen=True)
class _CompanionFile:
    vehicle: VehicleLinkSettings = field(default_factory=VehicleLinkSettings)
    team: TeamBusSettings = field(default_factory=TeamBusSettings)
    gcs: GcsLinkSettings = field(default_factory=GcsLinkSettings)
    mission: Mission = field(default_factory=Mission)
    model: Any = None
    control: Any = None
    status_interval_s: Positive = 5.0  # a status line is logged this often [s]
    # Where the daemon keeps the last mission it flew (mission.json), so that a team whose daemons all
    # restart keeps its mission (docs/missions.md); null: not kept.  Relative to this file; the
    # daemon's --state-dir overrides it (the systemd unit gives its StateDirectory=).
    state_dir: str | None = None


@dataclass(frozen=True)
class CompanionConfig:
    vehicle: VehicleLinkSettings
    team: TeamBusSettings
    mission: Mission
    model: VehicleModel
    control: ControllerSettings
    status_interval_s: float
    source: str
    team_key: bytes | None = field(default=None, repr=False)  # from team.signing_key_file
    vehicle_key: bytes | None = field(default=None, repr=False)  # from vehicle.signing_key_file
    gcs: GcsLinkSettings = field(default_factory=GcsLinkSettings)
    gcs_key: bytes | None = field(default=None, repr=False)  # from gcs.signing_key_file
    state_dir: str | None = None  # the last mission flown is kept here (companion.mission_store); None: not kept


def load_companion(path: str | Path) -> CompanionConfig:
    path = Path(path)
    raw = build(_CompanionFile, read_yaml(path), path)
    name = raw.team.name
    if not name or len(name) > 10 or not name.isascii() or not name.isprintable():
        raise ConfigError(path, "team.name", f"expected 1-10 printable ASCII characters, got {name!r}")
    from companion.link.transport import LinkError, parse_url

    for key, url in (("vehicle.url", raw.vehicle.url), ("gcs.url", raw.gcs.url)):
        if url is None:
            continue
        try:
            parse_url(url.replace("{offboard_port}", "14540").replace("{gcs_port}", "14600").replace("{sysid}", "1"))
        except LinkError as exc:
            raise ConfigError(path, key, str(exc)) from None
    model = section_or_file(raw.model if raw.model is not None else "qball.yaml", path, path, "model", VehicleModel, "model")
    control = section_or_file(raw.control if raw.control is not None else "control.yaml", path, path, "control", ControllerSettings, "control")
    from companion.link.signing import load_key

    keys = {}
    for key, value in (("team.signing_key_file", raw.team.signing_key_file), ("vehicle.signing_key_file", raw.vehicle.signing_key_file),
                       ("gcs.signing_key_file", raw.gcs.signing_key_file)):
        if value is not None:
            if not value:
                raise ConfigError(path, key, "expected a path to a key file, or null for no signing")
            keys[key] = load_key(path.parent / value, path, key)  # an absolute value stays as it is
    if raw.state_dir is not None and not raw.state_dir:
        raise ConfigError(path, "state_dir", "expected a directory, or null to keep no mission")
    state_dir = None if raw.state_dir is None else str(path.parent / raw.state_dir)  # an absolute value stays as it is
    return CompanionConfig(raw.vehicle, raw.team, raw.mission, model, control, raw.status_interval_s, str(path),
                           team_key=keys.get("team.signing_key_file"), vehicle_key=keys.get("vehicle.signing_key_file"),
                           gcs=raw.gcs, gcs_key=keys.get("gcs.signing_key_file"), state_dir=state_dir)


def companion_yaml(
    url: str,
    team_port: int,
    *,
    model: str | dict,
    control: str | dict,
    mission: dict | None = None,
    status_interval_s: float = 5.0,
    team_faults: dict | None = None,
    team_signing_key_file: str | None = None,
    broadcast_address: str = TeamBusSettings.broadcast_address,
    gcs: dict | None = None,
    **vehicle: Any,
) -> str:
    """The text of a daemon config (the schema above), for tools that generate one per vehicle
    (``companion swarm``, the benchmarks, the tests). ``model``/``control``: a path or a mapping;
    ``team_faults``: ``team.faults`` ({tx: {...}, rx: {...}}, wall time); ``broadcast_address``: the
    team bus's (one host's by default, a subnet's across machines); ``gcs``: the ``gcs:`` section."""
    team: dict[str, Any] = {"name": TeamBusSettings.name, "broadcast_address": broadcast_address, "port": team_port}
    if team_signing_key_file is not None:
        team["signing_key_file"] = team_signing_key_file
    data: dict[str, Any] = {
        "vehicle": {"url": url, **vehicle},
        "team": team,
        "model": model,
        "control": control,
        "status_interval_s": status_interval_s,
    }
    if mission is not None:
        data["mission"] = mission
    if gcs is not None:
        data["gcs"] = gcs
    if team_faults:
        data["team"]["faults"] = team_faults
    return yaml.safe_dump(data, sort_keys=False)
