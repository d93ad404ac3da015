"""The controller for a vehicle interface: ``position`` or ``trajectory``.

Above both controllers (``companion.control.controller`` and ``companion.control.trajectory``,
which share ``companion.control.step`` and import neither each other nor this module).  The
trajectory interface's module is imported only when that interface is asked for, so a daemon that
flies position setpoints never loads it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from companion.control.controller import EncirclementController
from companion.control.model import VehicleModel
from companion.control.settings import ControllerSettings, Mission

if TYPE_CHECKING:
    from companion.control.trajectory import TrajectoryController


def make_controller(interface: str, sysid: int, mission: Mission, model: VehicleModel,
                    settings: ControllerSettings) -> EncirclementController | TrajectoryController:
    """The controller for a vehicle interface: ``position`` (the paper's FL path) or ``trajectory``."""
    if interface == "position":
        return EncirclementController(sysid, mission, model, settings)
    if interface == "trajectory":
        from companion.control.trajectory import TrajectoryController

        return TrajectoryController(sysid, mission, settings)
    raise ValueError(f"unknown interface {interface!r} (expected 'position' or 'trajectory')")
