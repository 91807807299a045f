"""The fleet loop: one tick body for every way of running a formation.

Every tick k (t = k·δT): the clock brings the vehicles to the tick (:meth:`FleetClock.begin`
— lockstep: nothing to wait for; real time: pace, and skip ticks the loop is a whole period
late for; stepped SITL: advance the vehicles' clocks and wait for their telemetry), then in
leader-before-follower order each scripted vehicle is sent its schedule and each follower's
:class:`~uavform.app.agent.FollowerAgent` its hold command, through the
:class:`~uavform.autopilot.HoldingAutopilot` port — a follower sees its leader's state
after the leader's command of this tick (:meth:`FleetClock.observe`); one log row per
vehicle goes to ``sink`` — all of a tick's at once, with the clock's own tick log
(``log_tick``, if it has one: lockstep JSBSim airframes) and the tick count, interrupts
held meanwhile (:func:`~uavform.app.signals.hold_interrupts`: a run cut short by Ctrl-C
or SIGTERM has logged and counted whole ticks); then the clock ends the tick
(:meth:`FleetClock.end` — lockstep: advance the simulated vehicles by δT).

The lockstep runner (:mod:`uavform.app.runner`) and the MAVLink runner
(:mod:`uavform.app.mavlink_run`) are this loop with their clocks; the loop itself does no
I/O beyond what the vehicles and the clock do.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from uavform.app.agent import FollowerAgent
from uavform.app.agent_stats import leader_row
from uavform.app.plans import PLAN_LENGTH, PlanBoard, schedule_plan, setpoint_at
from uavform.app.signals import hold_interrupts, release_interrupts
from uavform.autopilot import HoldingAutopilot
from uavform.controllers import registry
from uavform.controllers.base import LeaderPlan
from uavform.errors import InvalidValueError, LinkError
from uavform.scenario import FollowerSpec, Scenario
from uavform.shaping import shape, shaped_plan
from uavform.supervision import LinkSample
from uavform.types import (
    FormationSetpoint,
    HoldCommand,
    Saturation,
    VehicleLimits,
    VehicleState,
)

Row = tuple[Any, ...]


class FleetClock(Protocol):
    """How ticks meet the vehicles (lockstep, real time, stepped SITL)."""

    def begin(self, k: int) -> int:
        """Bring the vehicles to tick ``k``; returns the tick actually run (>= ``k``: a real-
        time clock skips the ticks it is a whole period late for)."""
        ...

    def observe(self, vid: str, reference: bool) -> VehicleState:
        """Vehicle ``vid``'s state at the tick, stamped t = k·δT; ``reference``: as a
        scripted leader publishes it to its followers."""
        ...

    def end(self, k: int, last: bool) -> None:
        """The tick's commands are sent (lockstep: advance the vehicles unless ``last``)."""
        ...


@dataclass
class FleetRun:
    """What the loop leaves — filled in as it runs, so a caller holding it still has the
    agents (their summaries) and the count of ticks done when the run is cut short."""

    agents: dict[str, FollowerAgent] = field(default_factory=dict)
    initial_states: dict[str, VehicleState] = field(default_factory=dict)
    #: airframe samples of the vehicles that have one (JSBSim: attitude, air data,
    #: surfaces; ``AIRFRAME_COLUMNS`` of uavform.app.runner), tick by tick
    airframe: list[tuple[Any, ...]] = field(default_factory=list)
    #: ticks up to the last completed one (it was t = (ticks_done - 1)·δT; a real-time
    #: clock may have skipped some on the way, so rows may be fewer than ticks × vehicles)
    ticks_done: int = 0
    #: ticks a complete run has (duration / δT + 1)
    ticks: int = 0

    @property
    def steps(self) -> int:
        """Control periods simulated (a complete run: duration / δT)."""
        return max(0, self.ticks_done - 1)


def initial_command(scenario: Scenario, vid: str) -> HoldCommand:
    """The hold command a vehicle flies before its first tick (its initial state's, within
    its limits), also the base of a schedule segment that leaves the altitude unset."""
    v = scenario.vehicle(vid)
    i, lim = v.initial, v.limits
    speed = min(max(i.speed_mps, lim.min_speed_mps), lim.max_speed_mps)
    return HoldCommand(speed, i.turn_rate_rad_s, i.alt_m)


def _send(vid: str, veh: HoldingAutopilot, cmd: HoldCommand) -> Saturation:
    try:
        return veh.send(cmd)
    except LinkError as e:
        raise LinkError(f"vehicle {vid}: {e}") from e


def run_fleet(
    scenario: Scenario,
    vehicles: Mapping[str, HoldingAutopilot],
    clock: FleetClock,
    sink: Callable[[Row], None],
    progress: Callable[[float], None] | None = None,
    record: FleetRun | None = None,
    own: Collection[str] | None = None,
    board: PlanBoard | None = None,
) -> FleetRun:
    """Fly ``scenario`` with ``vehicles`` (one per vehicle id) on ``clock``; rows to
    ``sink`` in the order of :data:`~uavform.app.agent.LOG_COLUMNS`; returns ``record``
    (a new :class:`FleetRun` if None), kept up to date tick by tick.

    ``own``: the vehicles this loop commands and logs (default all; one agent process of
    a distributed fleet owns one — the others are only observed through the clock, their
    plans arrive on ``board``)."""
    dt = scenario.dt_s
    n_steps = round(scenario.duration_s / dt)
    follower_specs = {f.follower: f for f in scenario.followers}
    scripted = {v.id: v.schedule for v in scenario.vehicles if v.id not in follower_specs}
    limits = {v.id: v.limits for v in scenario.vehicles}
    if board is None:
        board = PlanBoard(scripted)
    fleet = record if record is not None else FleetRun()
    fleet.ticks = n_steps + 1
    agents = fleet.agents
    commands = {vid: initial_command(scenario, vid) for vid in scripted}
    #: scripted manoeuvres slewed so the followers can fly them (uavform.shaping): the
    #: vehicles whose shaping is on
    shaping = {
        v.id: v.shaping.for_followers(f.setpoint for f in scenario.followers if f.leader == v.id)
        for v in scenario.vehicles
        if v.id in scripted
    }
    shaping = {vid: sh for vid, sh in shaping.items() if sh.enabled}
    shaped = dict(commands)
    #: the shaped vehicles that publish the commands they will send: those with a follower
    #: that plans with its leader's inputs (its schedule would tell it the unshaped steps)
    publish_plan = {f.leader for f in scenario.followers if f.leader in shaping and _reads_plan(f)}
    next_segment = dict.fromkeys(scripted, 0)
    order = [v for v in scenario.graph.topological_order() if own is None or v in own]
    #: lost-leader id -> the follower configured to take its place (uavform.supervision)
    successors = {f.leader: f for f in scenario.followers if f.successor}
    report_every = max(1, n_steps // 200)
    #: a clock that sees links (Zenoh) reports each leader link's quality: supervision
    link_of: Callable[[str], LinkSample | None] | None = getattr(clock, "link", None)
    #: a clock that carries formation messages (Zenoh) may override set points (§7.3.1)
    setpoint_of: Callable[[str, float], FormationSetpoint | None] | None = getattr(
        clock, "setpoint", None
    )
    #: a clock that logs something of its own each tick (lockstep: JSBSim airframes)
    log_tick: Callable[[int], None] | None = getattr(clock, "log_tick", None)
    k = 0
    while k <= n_steps:
        k = clock.begin(k)
        t = k * dt
        tick_rows: list[Row] = []
        emit = tick_rows.append
        if not fleet.initial_states:  # the first tick: agents start from the vehicles' states
            initial = {vid: clock.observe(vid, False) for vid in order}
            for vid, f in follower_specs.items():
                if vid not in initial:
                    continue
                agents[vid] = FollowerAgent(
                    f, dt, limits[vid], initial[vid], scripted.get(f.leader, ()),
                    successors.get(f.leader), scenario.metrics_from_s,
                )  # fmt: skip
            fleet.initial_states.update(initial)
        for vid in order:
            veh = vehicles[vid]
            st = clock.observe(vid, False)
            agent = agents.get(vid)
            if agent is None:
                schedule = scripted[vid]
                j = next_segment[vid]
                while j < len(schedule) and schedule[j].t_s <= t + 1e-9:
                    seg = schedule[j]
                    if seg.set_heading_rad is not None:
                        set_heading = getattr(veh, "set_heading", None)
                        if set_heading is None:
                            raise InvalidValueError(
                                f"vehicles.{vid}.schedule.{j}.set_heading_rad",
                                seg.set_heading_rad,
                                "not set (this vehicle cannot be re-oriented instantly)",
                            )
                        set_heading(seg.set_heading_rad)
                        st = clock.observe(vid, False)
                    alt = seg.alt_m if seg.alt_m is not None else commands[vid].alt_m
                    commands[vid] = HoldCommand(seg.speed_mps, seg.turn_rate_rad_s, alt)
                    j += 1
                next_segment[vid] = j
                cmd = commands[vid]
                if vid in shaping:
                    cmd = shaped[vid] = shape(shaped[vid], cmd, shaping[vid], dt)
                    if vid in publish_plan:
                        targets = schedule_plan(schedule, t + dt, dt, PLAN_LENGTH - 1)
                        plan = shaped_plan(cmd, targets, shaping[vid], dt)
                        board.publish(vid, t, dt, _within(plan, limits[vid], cmd.alt_m))
                sat = _send(vid, veh, cmd)
                emit(leader_row(t, vid, st, limits[vid].clamp(cmd)[0], sat.any))
                continue
            lst = clock.observe(agent.leader, agent.leader in scripted)
            spec = agent.spec
            sp = setpoint_at(spec, t) if spec.setpoint_changes else spec.setpoint
            if setpoint_of is not None:
                sp = setpoint_of(vid, t) or sp
            if agent.leader != spec.leader and agent.successor_setpoint is not None:
                sp = agent.successor_setpoint  # re-attached to the lost leader's successor
            if agent.due(k):
                link = link_of(agent.leader) if link_of is not None else None
                cmd, _ = agent.update(t, st, lst, sp, board, link)
            else:
                cmd = agent.last[0]  # type: ignore[index]
            sat = _send(vid, veh, cmd)
            emit(agent.record(t, st, lst, sp, dt, sat.any))
        board.commit()
        hold_interrupts()  # the tick's rows, the clock's and the count together
        try:
            for row in tick_rows:
                sink(row)
            if log_tick is not None:
                log_tick(k)
            fleet.ticks_done = k + 1
        finally:
            release_interrupts()
        clock.end(k, k >= n_steps)
        if progress is not None and k % report_every == 0:
            progress(k / n_steps if n_steps else 1.0)
        k += 1
    if progress is not None:
        progress(1.0)
    return fleet


def _within(
    plan: tuple[tuple[float, float], ...], limits: VehicleLimits, alt_m: float
) -> tuple[tuple[float, float], ...]:
    """``plan`` as the vehicle flies it: each (V, ω) within its limits (the clamp the
    vehicle applies and the log records)."""
    out = []
    for v, w in plan:
        c = limits.clamp(HoldCommand(v, w, alt_m))[0]
        out.append((c.speed_mps, c.turn_rate_rad_s))
    return tuple(out)


def _reads_plan(f: FollowerSpec) -> bool:
    """Whether ``f``'s controller (or its fallback) takes its leader's planned inputs."""
    specs = (f.controller, f.fallback) if f.fallback is not None else (f.controller,)
    return any(registry.lookup(c.type)[0].leader_input is LeaderPlan for c in specs)


__all__ = ["FleetClock", "FleetRun", "Row", "initial_command", "run_fleet"]
