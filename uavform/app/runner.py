"""Lockstep simulation runner: N simulated vehicles, scripted roots, controlled followers.

The fleet loop (:mod:`uavform.app.fleet`) on the :class:`LockstepClock`: each control
period δT, command the scripted vehicles from their schedules; step the followers' agents
in leader-before-follower order (each controller at its own period, zero-order hold in
between; a follower sees its leader's state after the leader's command of this tick); log;
advance every vehicle by δT (exact-in-the-linear-channels integration,
:class:`uavform.models.HoldingStep`).  Deterministic.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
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
    from sim.jsbsim.workers import JsbsimWorker, RemoteJsbsimVehicle

    Vehicle = SimVehicle | JsbsimVehicle | RemoteJsbsimVehicle

#: ``run(..., workers=WORKERS_AUTO)``: as many processes as there are idle CPUs to run on
#: and JSBSim aircraft to share (sim.jsbsim.workers.idle_cpus; this one included)
WORKERS_AUTO = "auto"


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
    advancing every vehicle by δT (deterministic).  ``workers``: the worker processes
    stepping the fleet's remote JSBSim aircraft (sim.jsbsim.workers): each is sent the
    tick's commands once its aircraft all have theirs (or here, before this process
    advances its own aircraft) and heard back after."""

    def __init__(
        self,
        vehicles: dict[str, Vehicle],
        airframe: list[tuple[Any, ...]] | None = None,
        workers: Sequence[JsbsimWorker] = (),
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
        #: (a remote JSBSim aircraft is neither: its worker advances it)
        self._whole = [
            v
            for v in self._all
            if not hasattr(v, "begin_period") and not hasattr(v, "check_flying")
        ]
        self.workers = list(workers)
        #: every JSBSim aircraft, in-process or remote, in the vehicles' order: a tick with
        #: workers first checks that none has crashed (the error of the first that has, as
        #: its begin_period raises in-process)
        self._flying = [v for v in self._all if hasattr(v, "check_flying")]

    def begin(self, k: int) -> int:
        return k

    def observe(self, vid: str, reference: bool) -> VehicleState:
        veh = self.vehicles[vid]
        return veh.reference_state() if reference else veh.latest_state()

    def log_tick(self, k: int) -> None:
        """The JSBSim vehicles' airframe rows of tick ``k`` (the fleet loop calls it with
        the tick's log rows)."""
        if self.airframe is not None:
            append = self.airframe.append
            for vid, veh in self._airframes:
                append(veh.airframe_row(vid))

    def end(self, k: int, last: bool) -> None:
        if not last:
            for veh in self._whole:
                veh.advance()
            workers = self.workers
            if workers:
                for veh in self._flying:
                    veh.check_flying()
                for w in workers:
                    if not w.posted:  # (posted as soon as its aircraft were all sent)
                        w.post()
            phased = self._phased
            for veh in phased:
                veh.begin_period()
            for veh in phased:
                veh.run_period()
            for veh in phased:
                veh.end_period()
            for w in workers:
                w.collect()


def resolve_workers(workers: int | str, scenario: Scenario) -> int:
    """The processes that step the scenario's JSBSim aircraft (this one included): 1 (all in
    this process), an integer N (at most one per aircraft), or ``"auto"`` (one per CPU the
    machine has left idle, :func:`sim.jsbsim.workers.idle_cpus`, at most one per aircraft:
    lockstep processes sharing a busy CPU are slower than one); other values raise
    ``InvalidValueError``."""
    n = sum(v.model is AirframeModel.JSBSIM for v in scenario.vehicles)
    if workers == WORKERS_AUTO:
        if n < 2:
            return 1
        from sim.jsbsim.workers import fork_available, idle_cpus

        return min(idle_cpus(), n) if fork_available() else 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidValueError("workers", workers, f"an integer >= 1 or {WORKERS_AUTO!r}")
    if workers > 1 and n > 1:
        from sim.jsbsim.workers import fork_available

        if not fork_available():
            raise InvalidValueError("workers", workers, "1 (this platform cannot fork)")
    return max(1, min(workers, n))


@contextlib.contextmanager
def lockstep_vehicles(
    scenario: Scenario, processes: int = 1
) -> Iterator[tuple[dict[str, Vehicle], list[JsbsimWorker]]]:
    """The scenario's lockstep vehicles, by id, and the worker processes stepping some of
    its JSBSim aircraft: with ``processes`` > 1 the aircraft, in the leader-before-follower
    order, are shared out (sim.jsbsim.workers.partition): each worker builds and steps one
    of the first shares, this process keeps the last.  The workers are ended on leaving,
    however the block is left.  Construction errors are those of the in-process path: the
    first vehicle's (in scenario order) that cannot be built."""
    dt, substeps = scenario.dt_s, scenario.substeps
    specs = list(scenario.vehicles)
    jsb = [i for i, v in enumerate(specs) if v.model is AirframeModel.JSBSIM]
    if processes <= 1 or len(jsb) < 2:
        yield {v.id: make_vehicle(v, dt, substeps) for v in specs}, []
        return
    from sim.jsbsim.workers import (
        JsbsimWorker,
        RemoteJsbsimVehicle,
        partition,
        prepare_aircraft,
    )
    from uavform.types import HoldCommand

    # the workers take the aircraft that come first in the leader-before-follower order
    # (their commands are final first: they are stepped while the later agents run),
    # this process the last share
    rank = {vid: r for r, vid in enumerate(scenario.graph.topological_order())}
    jsb.sort(key=lambda i: rank.get(specs[i].id, len(rank)))
    shares = partition(len(jsb), processes)
    periods = round(scenario.duration_s / dt)
    remote: dict[int, RemoteJsbsimVehicle] = {}
    workers: list[JsbsimWorker] = []
    try:
        prepare_aircraft([specs[i].jsbsim for i in jsb])
        for share in shares[:-1]:
            idx = sorted(jsb[j] for j in share)
            proxies = []
            for i in idx:
                v = specs[i]
                init = HoldCommand(v.initial.speed_mps, 0.0, v.initial.alt_m)
                proxies.append(RemoteJsbsimVehicle(v.id, v.limits, v.jsbsim.aircraft, init))
            remote.update(zip(idx, proxies, strict=True))
            builders = [(i, _builder(specs[i], dt, substeps)) for i in idx]
            inherited = [fd for w in workers for fd in w.fds]
            workers.append(JsbsimWorker(builders, proxies, periods, inherited))
        vehicles: dict[str, Vehicle] = {}
        failures: list[tuple[int, BaseException]] = []
        for i, v in enumerate(specs):
            if i in remote:
                vehicles[v.id] = remote[i]
                continue
            try:
                vehicles[v.id] = make_vehicle(v, dt, substeps)
            except Exception as e:
                failures.append((i, e))
                break
        for w in workers:
            failure = w.ready()
            if failure is not None:
                failures.append(failure)
        if failures:
            raise min(failures, key=lambda f: f[0])[1]
        yield vehicles, workers
    finally:
        for w in workers:
            w.close()


def _builder(v: VehicleSpec, dt_s: float, substeps: int) -> Callable[[], JsbsimVehicle]:
    return lambda: make_vehicle(v, dt_s, substeps)  # type: ignore[return-value]


def run(
    scenario: Scenario,
    progress: Callable[[float], None] | None = None,
    rows: list[tuple[Any, ...]] | None = None,
    record: FleetRun | None = None,
    workers: int | str = 1,
) -> RunResult:
    """Run a scenario to its end; returns the log rows and per-follower summaries.  A
    caller that passes ``rows`` and ``record`` keeps what was logged if the run is cut
    short (:meth:`RunResult.from_fleet`).  ``workers``: the processes that step the JSBSim
    aircraft (:func:`resolve_workers`; 1: all in this process) — the same results to the
    bit either way."""
    processes = resolve_workers(workers, scenario)
    rows = [] if rows is None else rows
    record = record if record is not None else FleetRun()
    with lockstep_vehicles(scenario, processes) as (vehicles, pool):
        clock = LockstepClock(vehicles, record.airframe, pool)
        fleet = run_fleet(scenario, vehicles, clock, rows.append, progress, record)
    return RunResult.from_fleet(scenario, rows, fleet, "complete")


__all__ = [
    "AIRFRAME_COLUMNS",
    "LOG_COLUMNS",
    "WORKERS_AUTO",
    "LockstepClock",
    "RunResult",
    "lockstep_vehicles",
    "make_vehicle",
    "resolve_workers",
    "run",
]
