"""sim-vehicle configuration: YAML -> frozen dataclasses, with the companion's loader.

Same rules as ``companion.config``: validated once at load, unknown keys
rejected, errors naming file and key.  Kept here so that the daemon never
imports the emulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from companion.config import (
    NONNEG,
    POSITIVE,
    RANGE_RULES,
    build,
    only_section,
    read_yaml,
    section_or_file,
)
from companion.control.model import VehicleModel
from companion.link.impair import VehicleLinkFaults
from sim_vehicle.autopilot import ArduCopterRules, OffboardRules
from sim_vehicle.cascaded import CASCADED_RANGE_RULES, CascadedSettings
from sim_vehicle.dynamics import AltitudeModel, Disturbance
from companion.geo import GeoPoint
from sim_vehicle.server import SimVehicleSettings


@dataclass(frozen=True)
class _SimVehicleFile:
    model: Any = None
    offboard_remote: str = "127.0.0.1:{offboard_port}"
    gcs_remote: str | None = "127.0.0.1:14550"
    physics_rate_hz: float = 100.0
    position_rate_hz: float = 50.0
    heartbeat_rate_hz: float = 1.0
    altitude: AltitudeModel = field(default_factory=AltitudeModel)
    disturbance: Disturbance = field(default_factory=Disturbance)
    offboard: OffboardRules = field(default_factory=OffboardRules)
    autopilot: Literal["px4", "ardupilot"] = "px4"
    ardupilot: ArduCopterRules = field(default_factory=ArduCopterRules)
    origin: GeoPoint = field(default_factory=GeoPoint)
    faults: VehicleLinkFaults = field(default_factory=VehicleLinkFaults)
    plant: Literal["qball", "cascaded"] = "cascaded"
    cascaded: CascadedSettings = field(default_factory=CascadedSettings)


@dataclass(frozen=True)
class SimVehicleConfig:
    model: VehicleModel
    settings: SimVehicleSettings
    offboard_remote: str  # HOST:PORT, "{offboard_port}" = 14540 + sysid - 1
    gcs_remote: str | None
    source: str


RANGE_RULES.update(
    {
        (_SimVehicleFile, "physics_rate_hz"): (1.0, True, 10000.0, True),
        (_SimVehicleFile, "position_rate_hz"): (0.1, True, 1000.0, True),
        (_SimVehicleFile, "heartbeat_rate_hz"): (0.1, True, 100.0, True),
        (AltitudeModel, "time_constant_s"): POSITIVE,
        (AltitudeModel, "max_rate_m_s"): POSITIVE,
        (OffboardRules, "min_stream_rate_hz"): POSITIVE,
        (OffboardRules, "min_stream_duration_s"): NONNEG,
        (OffboardRules, "loss_timeout_s"): POSITIVE,
        (ArduCopterRules, "ekf_settle_s"): NONNEG,
        (ArduCopterRules, "arm_ready_s"): NONNEG,
        (ArduCopterRules, "disarm_delay_s"): POSITIVE,
        (ArduCopterRules, "takeoff_tolerance_m"): POSITIVE,
    }
)
RANGE_RULES.update(CASCADED_RANGE_RULES)


def load_sim_vehicle(path: str | Path) -> SimVehicleConfig:
    path = Path(path)
    raw = build(_SimVehicleFile, only_section(read_yaml(path), path, "sim_vehicle"), path, "sim_vehicle")
    model = section_or_file(raw.model if raw.model is not None else "qball.yaml", path, path, "sim_vehicle.model", VehicleModel, "model")
    settings = SimVehicleSettings(
        physics_rate_hz=raw.physics_rate_hz,
        position_rate_hz=raw.position_rate_hz,
        heartbeat_rate_hz=raw.heartbeat_rate_hz,
        altitude=raw.altitude,
        disturbance=raw.disturbance,
        offboard=raw.offboard,
        autopilot=raw.autopilot,
        ardupilot=raw.ardupilot,
        origin=raw.origin,
        faults=raw.faults,
        plant=raw.plant,
        cascaded=raw.cascaded,
    )
    return SimVehicleConfig(model, settings, raw.offboard_remote, raw.gcs_remote, str(path))
