"""JSBSim aircraft under uavform's own holding-mode autopilot (the lower layer of Ch. 4)."""

from sim.jsbsim.aircraft import CATALOG, AircraftDefaults, defaults_for
from sim.jsbsim.autopilot import AirframeLimits, AutopilotGains, HoldAutopilotLaw, Surfaces
from sim.jsbsim.fdm import JsbsimAircraft, TrimError, Turbulence, Wind, available_aircraft
from sim.jsbsim.vehicle import DEFAULT_HOME, JsbsimSettings, JsbsimVehicle, fdm_steps

__all__ = [
    "CATALOG",
    "DEFAULT_HOME",
    "AircraftDefaults",
    "AirframeLimits",
    "AutopilotGains",
    "HoldAutopilotLaw",
    "JsbsimAircraft",
    "JsbsimSettings",
    "JsbsimVehicle",
    "Surfaces",
    "TrimError",
    "Turbulence",
    "Wind",
    "available_aircraft",
    "defaults_for",
    "fdm_steps",
]
