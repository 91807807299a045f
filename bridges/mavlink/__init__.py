"""MAVLink autopilot adapters: ArduPlane / ArduRover / ArduCopter GUIDED and PX4 offboard
behind :class:`uavform.autopilot.HoldingAutopilot`, telemetry decoding, geodetic frames.

Quick start::

    from bridges.mavlink import AdapterConfig, LinkConfig, GeoPoint, connect_autopilot
    ap = connect_autopilot("arduplane", AdapterConfig(LinkConfig("udpout:127.0.0.1:14550"),
                                                      GeoPoint(-35.36, 149.16, 584.0)))
    ap.bring_up(HoldCommand(20.0, 0.0, 100.0)); ap.send(HoldCommand(22.0, 0.1, 100.0))
"""

from __future__ import annotations

from bridges.mavlink.adapter import AdapterConfig, MavlinkAutopilot
from bridges.mavlink.arduplane import ArduPlaneAutopilot, PlaneTurnHold
from bridges.mavlink.ardurover import ArduCopterAutopilot, ArduRoverAutopilot, VelocitySetpoint
from bridges.mavlink.clock import ClockSync, TimeBase
from bridges.mavlink.geodetic import GeoPoint, LocalFrame
from bridges.mavlink.link import LinkConfig, MavlinkLink
from bridges.mavlink.px4 import Px4Autopilot, Px4Frame
from bridges.mavlink.telemetry import SpeedSource, TelemetryConfig, TelemetryDecoder
from uavform.errors import InvalidValueError

FIRMWARES = ("arduplane", "ardurover", "arducopter", "px4")


def connect_autopilot(firmware: str, config: AdapterConfig, **extra) -> MavlinkAutopilot:
    """Build the adapter for ``firmware`` (one of FIRMWARES); ``extra`` goes to its class
    (``turn=PlaneTurnHold(...)``, ``setpoint=...``, ``frame=Px4Frame...``)."""
    classes = {
        "arduplane": ArduPlaneAutopilot,
        "ardurover": ArduRoverAutopilot,
        "arducopter": ArduCopterAutopilot,
        "px4": Px4Autopilot,
    }
    if firmware not in classes:
        raise InvalidValueError("firmware", firmware, f"one of {FIRMWARES}")
    return classes[firmware](config, **extra)


__all__ = [
    "FIRMWARES",
    "AdapterConfig",
    "ArduCopterAutopilot",
    "ArduPlaneAutopilot",
    "ArduRoverAutopilot",
    "ClockSync",
    "GeoPoint",
    "LinkConfig",
    "LocalFrame",
    "MavlinkAutopilot",
    "MavlinkLink",
    "PlaneTurnHold",
    "Px4Autopilot",
    "Px4Frame",
    "SpeedSource",
    "TelemetryConfig",
    "TelemetryDecoder",
    "TimeBase",
    "VelocitySetpoint",
    "connect_autopilot",
]
