"""SITL vehicles that speak real MAVLink: any :mod:`sim` vehicle exposed over UDP with
ArduPlane / ArduRover / ArduCopter command semantics (see ``sim/sitl/API.md``)."""

from sim.sitl.config import (
    CopterMode,
    Firmware,
    GeoPoint,
    PlaneMode,
    PlantParams,
    RoverMode,
    SitlConfig,
)
from sim.sitl.plant import PlaneAirframe, PlaneDemand, PlaneState
from sim.sitl.server import SitlServer, SitlStats, SitlVehicleHandle
from sim.vehicle import InitialState

__all__ = [
    "CopterMode",
    "Firmware",
    "GeoPoint",
    "InitialState",
    "PlaneAirframe",
    "PlaneDemand",
    "PlaneMode",
    "PlaneState",
    "PlantParams",
    "RoverMode",
    "SitlConfig",
    "SitlServer",
    "SitlStats",
    "SitlVehicleHandle",
]
