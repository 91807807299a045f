"""``uavform agent CONFIG --vehicle ID``: one vehicle of a distributed fleet.

One process, one vehicle — what runs on each aircraft's companion computer.  The agent

* reaches its autopilot over MAVLink: a spawned ``uavform sitl`` child (the default), or the
  external autopilot of the vehicle's ``mavlink`` table / ``--mavlink URL``;
* joins the fleet's Zenoh network (:mod:`bridges.zenoh`), declares its liveliness token
  ``uavform/<fleet>/<vehicle>/alive`` and waits for the fleet clock
  (``uavform/<fleet>/clock``, published by ``uavform fly``'s monitor — or ``--epoch``);
* runs the fleet loop (:func:`uavform.app.fleet.run_fleet`) for its vehicle only, on a
  :class:`ZenohAgentClock`: each tick it publishes its vehicle's state on
  ``uavform/<fleet>/<vehicle>/state`` (a follower is its own followers' leader: chains and
  trees) and reads its leader's newest state, dead-reckoned to the tick; a scripted vehicle
  flies its schedule, a follower its controller; each tick's log row goes to its own log
  and to ``uavform/<fleet>/<vehicle>/log`` (for a monitor).

Clocks: ``realtime`` — ticks paced at δT / speed-up from the fleet's epoch (every agent of
the fleet ticks on the same time base); ``stepped`` — a monitor releases each tick once every
vehicle has logged the previous one, and the agent steps its spawned SITL by δT (results
independent of machine load; the distributed twin of ``simulate --via mavlink --clock
stepped``).

A follower's leader link is supervised (:mod:`uavform.supervision`): C2 while it is good, the
configured fallback (C3) when it degrades, the failsafe when the leader is lost, back with
hysteresis.  A run that ends early (Ctrl-C, SIGTERM, the monitor's stop, a dead link to its
own autopilot) leaves an external vehicle in its safe mode (``--safe-mode loiter|rtl``) and
writes what was logged.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

from bridges.zenoh import FleetBus, LogMsg, open_session
from bridges.zenoh.payload import SCHEMA_VERSION
from uavform.app.agent import PlanBoard
from uavform.app.bring_up import bring_up_command, bring_up_spawned
from uavform.app.fleet import FleetRun, run_fleet
from uavform.app.mavlink_clocks import (
    LinkedVehicle,
    RealTimeClock,
    SteppedSitlClock,
)
from uavform.app.mavlink_run import (
    MIN_REAL_PERIOD_S,
    SAFE_MODES,
    MavlinkRunResult,
    check_mavlink_scenario,
    effective_scenario,
    leave_in_safe_mode,
    make_adapter,
)
from uavform.app.signals import sigterm_as_interrupt
from uavform.app.sitl_process import SitlProcess, free_udp_port, sitl_argv
from uavform.app.zenoh_clock import AgentOptions, FleetStopped, ZenohAgentClock
from uavform.errors import InvalidValueError, LinkError, UavformError
from uavform.scenario import Scenario
from uavform.types import VehicleKind

#: tries at spawning the agent's SITL (a free port can be taken by a concurrent spawn)
SPAWN_ATTEMPTS = 3


def check_agent_run(scenario: Scenario, speedup: float) -> tuple[Scenario, str | None]:
    """The scenario as an agent runs it (control period raised for MAVLink, with the note),
    or InvalidValueError for what an agent cannot run."""
    check_mavlink_scenario(scenario)
    scenario, period_note = effective_scenario(scenario)
    dt = scenario.dt_s
    if not (math.isfinite(speedup) and 0.0 < speedup <= 100.0):
        raise InvalidValueError("--speedup", speedup, "a number in (0, 100]")
    if dt / speedup < MIN_REAL_PERIOD_S:
        raise InvalidValueError(
            "--speedup", speedup, f"at most {dt / MIN_REAL_PERIOD_S:g} for a {dt:g} s period"
        )
    return scenario, period_note


def wire_row(row: tuple[Any, ...]) -> tuple[float | int | str, ...]:
    """A log row as plain Python scalars (numpy floats are not msgpack types)."""
    return tuple(x if isinstance(x, str | int) else float(x) for x in row)


def _connect_vehicle(
    scenario: Scenario, options: AgentOptions, say: Callable[[str], None]
) -> LinkedVehicle:
    """The agent's vehicle: spawned SITL (airborne in GUIDED) or an external autopilot."""
    from bridges.mavlink import GeoPoint

    v = scenario.vehicle(options.vehicle)
    home = GeoPoint(*options.home)
    url = options.mavlink_url or (v.mavlink.url if v.mavlink else None)
    if url is not None:
        m = v.mavlink
        firmware = m.firmware if m else (
            "arduplane" if v.kind is VehicleKind.FIXED_WING else "ardurover")  # fmt: skip
        ad = make_adapter(
            v, url, m.sysid if m else None, home, options.speedup, options.realistic,
            firmware, m.signing_key_file if m else None,
        )  # fmt: skip
        lv = LinkedVehicle(v, ad)
        ad.add_state_listener(lv.on_state)
        say(f"{v.id}: bringing up {firmware} at {url}")
        try:
            ad.bring_up(bring_up_command(v), takeoff_alt_m=m.takeoff_alt_m if m else 50.0)
        except UavformError as e:
            ad.close()
            raise LinkError(f"vehicle {v.id} ({url}): bring-up failed: {e}") from e
        return lv
    firmware = "arduplane" if v.kind is VehicleKind.FIXED_WING else "ardurover"
    deadline = time.monotonic() + options.startup_timeout_s
    for attempt in range(SPAWN_ATTEMPTS):
        # another agent starting at the same moment may take the free port first: the SITL
        # then exits at 'start' (it binds then) — try again on another port
        port = free_udp_port()
        proc = SitlProcess(v.id, sitl_argv(v, port, 1, options.home, options.speedup,
                                           not options.realistic))  # fmt: skip
        try:
            proc.read_line("uavform sitl: ready", deadline)
            proc.say("start")
            proc.read_line("uavform sitl:", deadline)
        except LinkError:
            proc.stop()
            if attempt + 1 < SPAWN_ATTEMPTS and time.monotonic() < deadline:
                continue
            raise
        break
    try:
        ad = make_adapter(v, f"udpout:127.0.0.1:{port}", 1, home, options.speedup,
                          options.realistic, firmware)  # fmt: skip
        lv = LinkedVehicle(v, ad, proc, 1)
        bring_up_spawned([lv], deadline)
    except BaseException:
        proc.stop()
        raise
    return lv


def run_agent(
    scenario: Scenario,
    options: AgentOptions,
    progress: Callable[[float], None] | None = None,
    note: Callable[[str], None] | None = None,
    rows: list[tuple[Any, ...]] | None = None,
    record: FleetRun | None = None,
) -> MavlinkRunResult:
    """Run one agent to the end of the scenario (module docstring); its SITL child is
    stopped, its Zenoh session closed before this returns or raises.  A caller that passes
    ``rows`` and ``record`` keeps what was logged if the run is cut short."""
    say = note or (lambda _text: None)
    vid = options.vehicle
    ids = [v.id for v in scenario.vehicles]
    if vid not in ids:
        raise InvalidValueError("--vehicle", vid, "one of " + ", ".join(ids))
    scenario, period_note = check_agent_run(scenario, options.speedup)
    if period_note:
        say(period_note)
    dt = scenario.dt_s
    spec = next((f for f in scenario.followers if f.follower == vid), None)
    leader = spec.leader if spec is not None else None
    successor = next(
        (f.follower for f in scenario.followers
         if f.successor and f.leader == leader and f.follower != vid and spec is not None
         and not spec.successor),
        None,
    )  # fmt: skip
    rows = [] if rows is None else rows
    lv: LinkedVehicle | None = None
    session = bus = None
    finished = False
    cpu_loop = 0.0
    try:
        with sigterm_as_interrupt():
            session = open_session(options.zenoh)
            bus = FleetBus(session, options.fleet, ids)
            bus.subscribe_clock()
            if leader is not None:
                bus.subscribe_states([leader, successor] if successor else [leader])
                bus.subscribe_presence()
                bus.subscribe_formation()
                if options.link_fault is not None:
                    bus.inject(leader, options.link_fault)
            lv = _connect_vehicle(scenario, options, say)
            linked = {vid: lv}
            inner: RealTimeClock | SteppedSitlClock
            if options.clock == "stepped":
                inner = SteppedSitlClock(linked, dt, options.speedup)
                inner.hold(reset=True)  # exactly at the scenario's initial state
            else:
                inner = RealTimeClock(linked, dt, options.speedup, round(scenario.duration_s / dt))
            scripted = {v.id: v.schedule for v in scenario.vehicles
                        if v.id not in {f.follower for f in scenario.followers}}  # fmt: skip
            board = PlanBoard(scripted)
            clock = ZenohAgentClock(
                vid, inner, bus, lv.adapter.frame, leader, board, dt, options, successor
            )
            bus.declare_alive(vid)
            say(f"{vid}: alive on fleet {options.fleet!r}, waiting for the fleet clock")
            clock.start()
            seq = iter(range(1 << 62))

            def sink(row: tuple[Any, ...]) -> None:
                rows.append(row)
                tick = round(row[0] / dt)
                bus.publish_log(LogMsg(SCHEMA_VERSION, options.fleet, vid, next(seq), tick,
                                       wire_row(row)))  # fmt: skip

            cpu0 = time.process_time()
            fleet = run_fleet(
                scenario, {vid: lv.adapter}, clock, sink, progress, record, own={vid}, board=board
            )
            cpu_loop = time.process_time() - cpu0
            finished = True
    finally:
        if lv is not None:
            if not finished and options.safe_mode != "none":
                leave_in_safe_mode({vid: lv}, options.safe_mode, say)
            with contextlib.suppress(Exception):
                lv.adapter.close()
            if lv.process is not None:
                lv.process.stop()
        if bus is not None:
            bus.close()
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
    extra = {
        "via": "zenoh",
        "agent": vid,
        "fleet": options.fleet,
        "leader": leader,
        "speedup": options.speedup,
        "plant": "realistic" if options.realistic else "ideal",
        "control_period_note": period_note,
        "loop": clock.stats(scenario.duration_s),
        #: this process's CPU seconds, all and in the fleet loop (its SITL not included)
        "cpu_s": round(time.process_time(), 3),
        "cpu_loop_s": round(cpu_loop, 3),
        "zenoh": bus.stats() if bus is not None else {},
        "links": {vid: lv.link_stats(scenario.duration_s)},
        "supervision": {
            v: [{"t_s": t, "from": a, "to": b, "reason": why} for t, a, b, why in ag.switches]
            for v, ag in fleet.agents.items()
        },
    }
    return MavlinkRunResult(
        scenario, rows, {v: a.summary() for v, a in fleet.agents.items()}, fleet.steps, extra=extra
    )


__all__ = [
    "SAFE_MODES",
    "AgentOptions",
    "FleetStopped",
    "ZenohAgentClock",
    "check_agent_run",
    "run_agent",
    "wire_row",
]
