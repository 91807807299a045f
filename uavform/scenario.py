"""A scenario as validated data: vehicles, formation graph, controllers, schedules.

Pure data (no files): :mod:`uavform.app.config` builds a :class:`Scenario` from TOML and
:mod:`uavform.app.runner` runs it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from uavform.errors import ConfigError, InvalidValueError
from uavform.geometry import Edge, FormationGraph
from uavform.governor import GovernorSettings
from uavform.hold import HoldMappingSettings
from uavform.models import HoldingParams
from uavform.shaping import ShapingSettings
from uavform.supervision import SupervisorSettings
from uavform.types import FormationSetpoint, LeaderFrameOffset, VehicleKind, VehicleLimits


@dataclass(frozen=True, slots=True)
class ScheduleSegment:
    """From ``t_s`` on, a scripted vehicle is commanded (V_c, ω_c[, h_c]); ``set_heading_rad``
    re-orients it at ``t_s`` (the Ch. 6 reference perturbations)."""

    t_s: float
    speed_mps: float
    turn_rate_rad_s: float
    alt_m: float | None = None
    set_heading_rad: float | None = None


@dataclass(frozen=True, slots=True)
class InitialSpec:
    north_m: float
    east_m: float
    alt_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_rad_s: float = 0.0


#: MAVLink firmware families an external vehicle may run (bridges.mavlink.FIRMWARES)
MAVLINK_FIRMWARES = ("arduplane", "ardurover", "arducopter", "px4")
#: pymavlink connection-string prefixes accepted for an external vehicle
MAVLINK_URL_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:", "/dev/", "COM")


@dataclass(frozen=True, slots=True)
class MavlinkSpec:
    """An external MAVLink vehicle (``uavform simulate --via mavlink``): not spawned; the
    run connects to ``url`` and brings it up (pre-arm, arm, take-off, GUIDED) or finds it in
    GUIDED.  Ignored by lockstep runs."""

    url: str
    firmware: str
    sysid: int | None = None  # target system id; None: the first vehicle heard
    takeoff_alt_m: float = 50.0  # the vehicle's take-off altitude (ArduPlane TKOFF_ALT)
    signing_key_file: str | None = None

    def __post_init__(self) -> None:
        if not self.url.startswith(MAVLINK_URL_PREFIXES):
            raise InvalidValueError(
                "url",
                self.url,
                "a pymavlink connection string: "
                + ", ".join(p + "..." for p in MAVLINK_URL_PREFIXES),
            )
        if self.firmware not in MAVLINK_FIRMWARES:
            raise InvalidValueError("firmware", self.firmware, " | ".join(MAVLINK_FIRMWARES))
        if self.sysid is not None and not 1 <= self.sysid <= 255:
            raise InvalidValueError("sysid", self.sysid, "an integer in [1, 255]")
        if not (math.isfinite(self.takeoff_alt_m) and self.takeoff_alt_m > 0.0):
            raise InvalidValueError("takeoff_alt_m", self.takeoff_alt_m, "a number > 0")


#: ArduPilot SITL binaries a vehicle may be flown by (``ardupilot = { firmware = ... }``)
ARDUPILOT_FIRMWARES = ("arduplane", "ardurover")


@dataclass(frozen=True, slots=True)
class ArdupilotSpec:
    """A vehicle flown by a real ArduPilot SITL binary, spawned per vehicle by
    ``uavform simulate --via mavlink`` (uavform.app.ardupilot_sitl): ``binary`` a path, or
    empty for ``$UAVFORM_ARDUPILOT_BIN/<firmware>``; ``defaults`` a parameter file, or
    empty for ``$UAVFORM_ARDUPILOT_DEFAULTS/{plane,rover}.parm`` (ArduPilot's
    Tools/autotest/models).  It is brought up from the ground like an external vehicle."""

    firmware: str = "arduplane"
    binary: str = ""
    defaults: str = ""
    takeoff_alt_m: float = 50.0

    def __post_init__(self) -> None:
        if self.firmware not in ARDUPILOT_FIRMWARES:
            raise InvalidValueError("firmware", self.firmware, " | ".join(ARDUPILOT_FIRMWARES))
        if not (math.isfinite(self.takeoff_alt_m) and self.takeoff_alt_m > 0.0):
            raise InvalidValueError("takeoff_alt_m", self.takeoff_alt_m, "a number > 0")


class AirframeModel(Enum):
    """What flies a lockstep vehicle: the holding-mode model (4.2)-(4.3), or a JSBSim
    aircraft under uavform's own holding-mode autopilot (sim.jsbsim)."""

    HOLDING = "holding"
    JSBSIM = "jsbsim"


@dataclass(frozen=True)
class VehicleSpec:
    id: str
    kind: VehicleKind
    initial: InitialSpec
    limits: VehicleLimits
    autopilot: HoldingParams
    schedule: tuple[ScheduleSegment, ...] = ()
    mavlink: MavlinkSpec | None = None
    model: AirframeModel = AirframeModel.HOLDING
    #: the validated ``sim.jsbsim.JsbsimSettings`` of a ``model = "jsbsim"`` vehicle (the
    #: application layer builds it: the core does not import sim)
    jsbsim: Any = None
    #: a scripted vehicle's manoeuvres slewed so its followers can fly them (uavform.shaping)
    shaping: ShapingSettings = field(default_factory=ShapingSettings)
    #: flown by a real ArduPilot SITL binary over MAVLink (``--via mavlink``)
    ardupilot: ArdupilotSpec | None = None


@dataclass(frozen=True)
class ControllerSpec:
    """A follower's controller: ``type`` is a registry name (C1, C2, C3, ...), ``settings``
    the controller's validated settings object, ``period_s`` its update period (a multiple
    of the scenario's control period), ``hold`` the hold-command mapping."""

    type: str
    settings: Any
    period_s: float
    hold: HoldMappingSettings = field(default_factory=HoldMappingSettings)
    #: the reference governor on the set point (uavform.governor); off by default
    governor: GovernorSettings = field(default_factory=GovernorSettings)


@dataclass(frozen=True)
class FollowerSpec:
    leader: str
    follower: str
    setpoint: FormationSetpoint | LeaderFrameOffset
    controller: ControllerSpec
    #: (t_s, new set point) changes at run time (§7.3.1)
    setpoint_changes: tuple[tuple[float, FormationSetpoint | LeaderFrameOffset], ...] = ()
    #: the controller flown while the leader link is degraded (C3 for C2: pose only),
    #: same period and hold mapping as ``controller`` (uavform.supervision)
    fallback: ControllerSpec | None = None
    #: link supervision thresholds (None: the defaults where a link is supervised)
    supervision: SupervisorSettings | None = None
    #: when its (scripted) leader is lost, this follower flies the leader's schedule in its
    #: place: it takes over as the root of the orphaned subtree (its own followers)
    successor: bool = False


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    dt_s: float
    substeps: int
    vehicles: tuple[VehicleSpec, ...]
    followers: tuple[FollowerSpec, ...]
    #: the acquisition time: the summary's RMS / max formation errors count from here
    metrics_from_s: float = 0.0
    graph: FormationGraph = field(init=False)

    def __post_init__(self) -> None:
        def as_setpoint(sp: FormationSetpoint | LeaderFrameOffset) -> FormationSetpoint | None:
            try:
                return sp if isinstance(sp, FormationSetpoint) else sp.to_setpoint()
            except ValueError:
                return None  # an offset ahead of the leader: fine for MPC trackers

        ids = tuple(v.id for v in self.vehicles)
        edges = []
        for f in self.followers:
            sp = as_setpoint(f.setpoint) or FormationSetpoint(1.0, math.pi)
            edges.append(Edge(f.leader, f.follower, sp))
        object.__setattr__(self, "graph", FormationGraph(ids, tuple(edges)))
        if not (math.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise ConfigError("control_period_s", self.dt_s, "a finite number > 0")
        if not (math.isfinite(self.duration_s) and self.duration_s >= self.dt_s):
            raise ConfigError("duration_s", self.duration_s, f">= control_period_s ({self.dt_s})")
        if not (math.isfinite(self.metrics_from_s) and self.metrics_from_s >= 0.0):
            raise ConfigError(
                "scenario.metrics_from_s", self.metrics_from_s, ">= 0 (past the end: no metrics)"
            )
        for i, f in enumerate(self.followers):
            d = f.controller.hold.dead_time_s
            if d > 0.0 and round(d / f.controller.period_s) < 1:
                raise ConfigError(
                    f"formation.{f.follower}.controller.hold.dead_time_s",
                    d,
                    f"0 or at least half the controller period ({f.controller.period_s} s)",
                )
            ratio = f.controller.period_s / self.dt_s
            if not (ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
                raise ConfigError(
                    f"formation[{i}].controller.period_s",
                    f.controller.period_s,
                    f"a whole multiple of control_period_s ({self.dt_s})",
                )

    def vehicle(self, vid: str) -> VehicleSpec:
        for v in self.vehicles:
            if v.id == vid:
                return v
        raise KeyError(vid)

    def follower(self, vid: str) -> FollowerSpec | None:
        for f in self.followers:
            if f.follower == vid:
                return f
        return None
