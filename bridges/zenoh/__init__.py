"""Zenoh transport of a fleet: typed payloads (:mod:`.payload`), sessions
(:mod:`.session`) and a fleet's view of a session (:mod:`.bus`).  See docs/zenoh.md."""

from bridges.zenoh.bus import FleetBus
from bridges.zenoh.payload import (
    SCHEMA_VERSION,
    ClockMsg,
    Command,
    FormationMsg,
    LogMsg,
    PayloadError,
    Plan,
    StateMsg,
)
from bridges.zenoh.session import ZenohSettings, free_tcp_port, open_session

__all__ = [
    "SCHEMA_VERSION",
    "ClockMsg",
    "Command",
    "FleetBus",
    "FormationMsg",
    "LogMsg",
    "PayloadError",
    "Plan",
    "StateMsg",
    "ZenohSettings",
    "free_tcp_port",
    "open_session",
]
