"""sim-vehicle configuration: YAML -> frozen dataclasses, with the companion's loader.

Same rules as ``companion.config``: validated once at load, unknown keys
rejected, errors naming file and key.  Kept here so that the daemon never
imports the emulator.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config import build, only_section, read_yaml, section_or_file
from companion.control.model import VehicleModel
from sim_vehicle.server import SimVehicleSettings


@dataclass(frozen=True)
class _SimVehicleFile(SimVehicleSettings):
    """``sim_vehicle:`` in YAML: the emulator's settings plus what only the file says."""

    model: Any = None  # a path or an inline model (default qball.yaml beside the file)
    offboard_remote: str = "127.0.0.1:{offboard_port}"
    gcs_remote: str | None = "127.0.0.1:14550"


@dataclass(frozen=True)
class SimVehicleConfig:
    model: VehicleModel
    settings: SimVehicleSettings
    offboard_remote: str  # HOST:PORT, "{offboard_port}" = 14540 + sysid - 1
    gcs_remote: str | None
    source: str


def load_sim_vehicle(path: str | Path) -> SimVehicleConfig:
    path = Path(path)
    raw = build(_SimVehicleFile, only_section(read_yaml(path), path, "sim_vehicle"), path, "sim_vehicle")
    model = section_or_file(raw.model if raw.model is not None else "qball.yaml", path, path, "sim_vehicle.model", VehicleModel, "model")
    settings = SimVehicleSettings(**{f.name: getattr(raw, f.name) for f in dataclasses.fields(SimVehicleSettings)})
    return SimVehicleConfig(model, settings, raw.offboard_remote, raw.gcs_remote, str(path))
