"""Per-airframe defaults for the JSBSim aircraft uavform flies: envelope and autopilot.

J3Cub is the default: of the aircraft the ``jsbsim`` wheel bundles it is the slowest (it
trims down to 18 m/s and stalls about 17 m/s; the next, the Cessna 172s, need ≥ 25 m/s),
so the thesis' 17.5-20 m/s scenarios need the least scaling; and it is the cheapest to step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.jsbsim.autopilot import AirframeLimits, AutopilotGains
from uavform.errors import InvalidValueError


@dataclass(frozen=True, slots=True)
class AircraftDefaults:
    name: str
    stall_speed_mps: float
    limits: AirframeLimits
    gains: AutopilotGains


CATALOG: dict[str, AircraftDefaults] = {
    "J3Cub": AircraftDefaults(
        "J3Cub",
        17.0,
        AirframeLimits(
            bank_limit_rad=math.radians(30.0),
            min_airspeed_mps=20.0,
            max_airspeed_mps=35.0,
            max_climb_rate_mps=2.5,
            max_sink_rate_mps=3.0,
        ),
        AutopilotGains(),
    ),
}


def defaults_for(aircraft: str) -> AircraftDefaults:
    try:
        return CATALOG[aircraft]
    except KeyError:
        raise InvalidValueError(
            "aircraft", aircraft, "an aircraft with autopilot defaults: " + ", ".join(CATALOG)
        ) from None
