"""ArduPlane / ArduRover command semantics over a simulated airframe (no sockets here).

Each emulator holds one vehicle's autopilot state: boot/initialisation (GPS fix, EKF,
pre-arm), arming, flight mode, GUIDED targets, and the airframe it flies.  The server
(:mod:`sim.sitl.server`) feeds it decoded MAVLink and reads telemetry from it.  Behaviour
follows ArduPilot's source (GCS_Mavlink.cpp of Plane and Rover, Plane mode_guided /
Attitude.cpp / altitude.cpp, Rover mode_guided, AP_Arming); see sim/sitl/API.md.
"""

from __future__ import annotations

from bridges.mavlink.vocabulary import (
    ACCEPTED,
    ARM_FORCE_MAGIC,
    DENIED,
    FAILED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
)
from sim.sitl.config import Firmware, SitlConfig
from sim.sitl.firmware.base import (
    SENSORS_PRESENT,
    Command,
    Emulator,
    command_long_as_int,
)
from sim.sitl.firmware.copter import CopterEmulator
from sim.sitl.firmware.plane import PlaneEmulator
from sim.sitl.firmware.rover import RoverEmulator


def make_emulator(cfg: SitlConfig) -> Emulator:
    if cfg.firmware is Firmware.ARDUPLANE:
        return PlaneEmulator(cfg)
    if cfg.firmware is Firmware.ARDUCOPTER:
        return CopterEmulator(cfg)
    return RoverEmulator(cfg)


__all__ = [
    "ACCEPTED",
    "ARM_FORCE_MAGIC",
    "DENIED",
    "FAILED",
    "MAV_CMD_GUIDED_CHANGE_ALTITUDE",
    "MAV_CMD_GUIDED_CHANGE_HEADING",
    "MAV_CMD_GUIDED_CHANGE_SPEED",
    "SENSORS_PRESENT",
    "TEMPORARILY_REJECTED",
    "UNSUPPORTED",
    "Command",
    "CopterEmulator",
    "Emulator",
    "PlaneEmulator",
    "RoverEmulator",
    "command_long_as_int",
    "make_emulator",
]
