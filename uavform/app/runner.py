"""Lockstep simulation runner: N simulated vehicles, scripted roots, controlled followers.

The fleet loop (:mod:`uavform.app.fleet`) on the :class:`LockstepClock`: each control
period δT, command the scripted vehicles from their schedules; step the followers' agents
in leader-before-follower order (each controller at its own period, zero-order hold in
between; a follower sees its leader's state after the leader's command of this tick); log;
advance every vehicle by δT (exact-in-the-linear-channels integration,
:class:`uavform.models.HoldingStep`).  Deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sim.vehicle import InitialState, SimVehicle
from uavform.app.agent import LOG_COLUMNS, FollowerSummary
from uavform.app.fleet import FleetRun, run_fleet
from uavform.errors import InvalidValueError
from uavform.scenario import AirframeModel, Scenario, VehicleSpec
from uavform.types import VehicleState

if TYPE_CHECKING:
    from sim.jsbsim import JsbsimVehicle


#: columns of airframe.csv (JSBSim vehicles): the airframe under the holding-mode autopilot
AIRFRAME_COLUMNS = (
    "t_s", "vehicle", "alt_m", "roll_rad", "pitch_rad", "airspeed_mps", "throttle",
    "aileron", "elevator", "rudder",
)  # fmt: skip


@dataclass
class RunResult:
    scenario: Scenario
    rows: list[tuple[Any, ...]]
    followers: dict[str, FollowerSummary]
    steps: int
    #: "complete", or why the run ended early ("interrupted", "terminated", "failed: ...")
    status: str = "complete"
    #: airframe samples (AIRFRAME_COLUMNS) of the JSBSim vehicles, empty without any
    airframe: list[tuple[Any, ...]] = field(default_factory=list)

    @classmethod
    def from_fleet(
        cls, scenario: Scenario, rows: list[tuple[Any, ...]], fleet: FleetRun, status: str
    ) -> RunResult:
        """What a run left (complete or cut short): its rows and its agents' summaries."""
        return cls(
            scenario, rows, {v: a.summary() for v, a in fleet.agents.items()}, fleet.steps,
            status, fleet.airframe,
        )  # fmt: skip

    def summary(self) -> dict[str, Any]:
        controllers = sorted({f.controller for f in self.followers.values()})
        return {
            "scenario": self.scenario.name,
            "status": self.status,
            "steps": self.steps,
            "controller": controllers[0] if len(controllers) == 1 else controllers,
            "duration_s": self.scenario.duration_s,
            "control_period_s": self.scenario.dt_s,
            "formation_levels": dict(self.scenario.graph.levels()),
            "followers": {k: v.as_dict() for k, v in self.followers.items()},
        }


def make_vehicle(v: VehicleSpec, dt_s: float, substeps: int) -> SimVehicle | JsbsimVehicle:
    """The lockstep vehicle of a spec: the holding-mode model, or a trimmed JSBSim aircraft
    under our autopilot (raises ``InvalidValueError`` if it cannot be trimmed)."""
    i = v.initial
    initial = InitialState(
        i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, i.turn_rate_rad_s
    )
    if v.model is AirframeModel.JSBSIM:
        from sim.jsbsim import JsbsimVehicle

        try:
            return JsbsimVehicle(initial, v.limits, v.jsbsim, dt_s)
        except InvalidValueError as e:
            raise e.at(f"vehicles.{v.id}") from None
    return SimVehicle(v.kind, initial, v.limits, v.autopilot, dt_s, substeps)


class LockstepClock:
    """The fleet loop's clock for in-process vehicles: every tick is run, and ends by
    advancing every vehicle by δT (deterministic)."""

    def __init__(
        self,
        vehicles: dict[str, SimVehicle | JsbsimVehicle],
        airframe: list[tuple[Any, ...]] | None = None,
    ) -> None:
        self.vehicles = vehicles
        self._all = list(vehicles.values())
        #: JSBSim vehicles log their airframe (attitude, air data, surfaces) every tick
        self._airframes = [(vid, v) for vid, v in vehicles.items() if hasattr(v, "airframe_row")]
        self.airframe = airframe
        #: vehicles advanced by phases (JSBSim: every aircraft's outer loops, then every
        #: aircraft's FDM steps back to back, then their states; the same operations on each
        #: in its order, JsbsimVehicle.begin_period); the others by ``advance``
        self._phased = [v for v in self._all if hasattr(v, "begin_period")]
        self._whole = [v for v in self._all if not hasattr(v, "begin_period")]

    def begin(self, k: int) -> int:
        return k

    def observe(self, vid: str, reference: bool) -> VehicleState:
        veh = self.vehicles[vid]
        return veh.reference_state() if reference else veh.latest_state()

    def end(self, k: int, last: bool) -> None:
        if self.airframe is not None:
            append = self.airframe.append
            for vid, veh in self._airframes:
                append(veh.airframe_row(vid))
        if not last:
            for veh in self._whole:
                veh.advance()
            phased = self._phased
            for veh in phased:
                veh.begin_period()
            for veh in phased:
                veh.run_period()
            for veh in phased:
                veh.end_period()


def run(
    scenario: Scenario,
    progress: Callable[[float], None] | None = None,
    rows: list[tuple[Any, ...]] | None = None,
    record: FleetRun | None = None,
) -> RunResult:
    """Run a scenario to its end; returns the log rows and per-follower summaries.  A
    caller that passes ``rows`` and ``record`` keeps what was logged if the run is cut
    short (:meth:`RunResult.from_fleet`)."""
    dt = scenario.dt_s
    vehicles = {v.id: make_vehicle(v, dt, scenario.substeps) for v in scenario.vehicles}
    rows = [] if rows is None else rows
    record = record if record is not None else FleetRun()
    clock = LockstepClock(vehicles, record.airframe)
    fleet = run_fleet(scenario, vehicles, clock, rows.append, progress, record)
    return RunResult.from_fleet(scenario, rows, fleet, "complete")


__all__ = ["AIRFRAME_COLUMNS", "LOG_COLUMNS", "LockstepClock", "RunResult", "make_vehicle", "run"]
