"""The holding-mode autopilot port: what the upper layer needs of any lower layer.

Implementations: the in-process simulated vehicles of :mod:`sim` and the MAVLink adapters
of :mod:`bridges`.  No I/O here: this module only fixes the contract.
"""

from __future__ import annotations

from enum import Enum
from typing import Protocol, runtime_checkable

from uavform.types import HoldCommand, Saturation, VehicleState


class AutopilotMode(Enum):
    """Where an autopilot is in the pre-arm → arm → take-off → hold sequence."""

    INITIALIZING = "initializing"  # no fix / EKF not healthy / pre-arm checks failing
    DISARMED = "disarmed"  # ready to arm
    TAKEOFF = "takeoff"
    HOLD = "hold"  # accepting hold commands (ArduPilot GUIDED, PX4 offboard, our model)
    OTHER = "other"  # any other mode (AUTO, RTL, LOITER, MANUAL, ...)
    FAILSAFE = "failsafe"  # link lost / command stream lapsed


@runtime_checkable
class HoldingAutopilot(Protocol):
    """A vehicle that accepts holding-mode commands (4.3) and reports its state."""

    def send(self, cmd: HoldCommand) -> Saturation:
        """Set the speed, turn-rate and altitude holds; returns what was clipped."""
        ...

    def latest_state(self) -> VehicleState | None:
        """The newest state, stamped with its own time (None before the first report)."""
        ...

    @property
    def mode(self) -> AutopilotMode: ...

    @property
    def link_alive(self) -> bool: ...
