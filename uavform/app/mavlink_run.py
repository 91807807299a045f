"""``uavform simulate CONFIG --via mavlink``: the lockstep scenario with every vehicle a SITL
process (or an external autopilot) reached over real MAVLink on loopback.

Per vehicle of the scenario:

* spawned (the default): ``python -m sim.sitl`` as a child process on a free UDP port of
  127.0.0.1, its own system id, airborne in GUIDED at the scenario's initial state
  (``--initial``, ``--hold-initial``: flying straight at the initial heading, speed and
  altitude until the run takes over), with the vehicle's limits and autopilot time constants;
  ``--ideal``: the holding model (4.3) exactly, default: the ArduPlane-like plant;
* external (``mavlink = { url = ..., firmware = ... }`` in its ``[[vehicles]]`` table): not
  spawned; brought from disarmed on the ground through pre-arm, arming, take-off and GUIDED
  (:meth:`~bridges.mavlink.adapter.MavlinkAutopilot.bring_up`) — or found in GUIDED — and
  its actual position is its initial position.

fixed_wing → :class:`~bridges.mavlink.arduplane.ArduPlaneAutopilot` (turn-rate hold on the
GUIDED heading controller), unicycle → :class:`~bridges.mavlink.ardurover.ArduRoverAutopilot`.

The fleet loop is the lockstep runner's (:mod:`uavform.app.fleet`) with the same
:class:`~uavform.app.agent.FollowerAgent` per follower, on one of the clocks of
:mod:`uavform.app.mavlink_clocks`: ``realtime`` (the default; paced at δT / speed-up, each
vehicle's newest state dead-reckoned to the tick, late ticks skipped and counted) or
``stepped`` (spawned SITLs only: the vehicles' time advances by δT per tick once the
commands are sent — results independent of the machine's load).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from uavform.app.ardupilot_sitl import (
    ArdupilotProcess,
    ardupilot_argv,
    free_instance,
    gcs_url,
    resolve_binary,
    resolve_defaults,
)
from uavform.app.bring_up import bring_up_external, bring_up_spawned
from uavform.app.fleet import FleetRun, run_fleet
from uavform.app.mavlink_clocks import (
    LinkedVehicle,
    RealTimeClock,
    SteppedSitlClock,
    extrapolate,
)
from uavform.app.runner import RunResult
from uavform.app.signals import sigterm_as_interrupt
from uavform.app.sitl_process import SitlProcess, free_udp_port, sitl_argv
from uavform.errors import InvalidValueError
from uavform.scenario import AirframeModel, Scenario, VehicleSpec
from uavform.types import VehicleKind

#: smallest control period (vehicle time) carried over MAVLink: ArduPlane telemetry is
#: capped at 25 Hz (ARCHITECTURE.md), so one state per tick needs δT >= 0.04 s
MIN_CONTROL_PERIOD_S = 0.05
#: smallest real-time tick (δT / speed-up) the Python loop keeps reliably on 2 cores
MIN_REAL_PERIOD_S = 0.004
DEFAULT_HOME = (-35.363262, 149.165237, 584.0)  # ArduPilot SITL's CMAC
#: ideal plant: a heading lead that saturates the heading controller above the bank limit
#: (sitl_process.IDEAL_ROLL_LIMIT_DEG; GUIDED_P 50°/rad × 1.5 rad = 75°)
IDEAL_HEADING_LEAD_RAD = 1.5
#: the realistic SITL's airframe turn gain and EAS→TAS (sim.sitl.PlantParams defaults)
REALISTIC_TURN_GAIN = 0.75
CLOCKS = ("realtime", "stepped")
#: a vehicle is lost after this much *vehicle* time without a HEARTBEAT (ArduPilot sends
#: 1 Hz of vehicle time: three missed) ...
HEARTBEAT_TIMEOUT_VEHICLE_S = 3.0
#: ... but never sooner than this in wall time (a loaded machine delays the reader)
MIN_HEARTBEAT_TIMEOUT_WALL_S = 1.0
SAFE_MODES = ("loiter", "rtl", "none")


def heartbeat_timeout_s(speedup: float) -> float:
    """The link's heartbeat timeout in wall seconds for a vehicle running at ``speedup``
    (was 3 s of wall time: 30 s of vehicle time at speed-up 10)."""
    return max(HEARTBEAT_TIMEOUT_VEHICLE_S / speedup, MIN_HEARTBEAT_TIMEOUT_WALL_S)


# ------------------------------------------------------------------------------------------
# pure parts


def effective_scenario(scenario: Scenario) -> tuple[Scenario, str | None]:
    """The scenario with its control period raised to :data:`MIN_CONTROL_PERIOD_S` when it
    is below (and each controller period to a whole multiple of it); returns the note."""
    dt = scenario.dt_s
    if dt >= MIN_CONTROL_PERIOD_S - 1e-12:
        return scenario, None
    new_dt = MIN_CONTROL_PERIOD_S
    followers = []
    for f in scenario.followers:
        p = max(new_dt, round(f.controller.period_s / new_dt) * new_dt)
        followers.append(
            dataclasses.replace(f, controller=dataclasses.replace(f.controller, period_s=p))
        )
    note = (
        f"control period {dt:g} s is below what MAVLink carries (telemetry <= 25 Hz): "
        f"raised to {new_dt:g} s"
    )
    return dataclasses.replace(scenario, dt_s=new_dt, followers=tuple(followers)), note


def check_mavlink_scenario(scenario: Scenario) -> None:
    """What a lockstep scenario may use but a MAVLink run cannot (InvalidValueError)."""
    for v in scenario.vehicles:
        for j, seg in enumerate(v.schedule):
            if seg.set_heading_rad is not None:
                raise InvalidValueError(
                    f"vehicles.{v.id}.schedule.{j}.set_heading_rad",
                    seg.set_heading_rad,
                    "not set (a MAVLink vehicle cannot be re-oriented instantly)",
                )


# ------------------------------------------------------------------------------------------
# vehicles over MAVLink


def make_adapter(
    v: VehicleSpec,
    url: str,
    sysid: int | None,
    home: Any,
    speedup: float,
    realistic: bool,
    firmware: str,
    signing_key_file: str | None = None,
) -> Any:
    from bridges.mavlink import (
        AdapterConfig,
        LinkConfig,
        PlaneTurnHold,
        SpeedSource,
        TelemetryConfig,
        TimeBase,
        connect_autopilot,
    )

    # states on the vehicle's own clock (its rate is the speed-up); speeds over the ground
    # (what the kinematics (4.2) integrate; the airspeed hold's EAS ≠ TAS is then a gain
    # error of the speed channel, absorbed by the dynamic extension's integrator)
    telemetry = TelemetryConfig(
        speed_source=SpeedSource.SIGNED_GROUNDSPEED, time_base=TimeBase.VEHICLE
    )
    # the 3 s GUIDED timeout runs on the vehicle clock: stream well inside it
    stream_hz = min(100.0, max(10.0, 3.0 * speedup))
    cfg = AdapterConfig(
        LinkConfig(
            url,
            target_system=sysid,
            signing_key_file=signing_key_file,
            heartbeat_timeout_s=heartbeat_timeout_s(speedup),
        ),
        home,
        limits=v.limits,
        telemetry=telemetry,
        stream_hz=stream_hz,
    )
    extra: dict[str, Any] = {}
    if firmware == "arduplane":
        if v.model is AirframeModel.JSBSIM:
            # a JSBSim aircraft turns coordinated: ω = g·tan φ / V, gain 1 (not ArduPlane's)
            extra["turn"] = PlaneTurnHold(turn_gain=1.0, eas2tas=1.0)
        elif realistic:
            extra["turn"] = PlaneTurnHold(turn_gain=REALISTIC_TURN_GAIN, eas2tas=1.0)
        else:
            extra["turn"] = PlaneTurnHold(lead_rad=IDEAL_HEADING_LEAD_RAD)
    return connect_autopilot(firmware, cfg, **extra)


# ------------------------------------------------------------------------------------------
# the run


@dataclass
class MavlinkRunResult(RunResult):
    """A :class:`RunResult` whose summary also says how the run went over MAVLink."""

    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {**super().summary(), **self.extra}


@dataclass(frozen=True)
class MavlinkRunOptions:
    speedup: float = 1.0
    realistic: bool = True
    home: tuple[float, float, float] = DEFAULT_HOME
    startup_timeout_s: float = 30.0
    bring_up_timeout_s: float = 120.0
    #: "realtime" or "stepped" (spawned SITLs only; :mod:`uavform.app.mavlink_clocks`)
    clock: str = "realtime"
    #: the mode an external vehicle is left in when the run ends early
    safe_mode: str = "loiter"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speedup) and 0.0 < self.speedup <= 100.0):
            raise InvalidValueError("--speedup", self.speedup, "a number in (0, 100]")
        if self.clock not in CLOCKS:
            raise InvalidValueError("--clock", self.clock, " or ".join(CLOCKS))
        if self.safe_mode not in SAFE_MODES:
            raise InvalidValueError("--safe-mode", self.safe_mode, " or ".join(SAFE_MODES))
        lat, lon, alt = self.home
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise InvalidValueError("--home", self.home, "LAT,LON,ALT with valid degrees")


def run_mavlink(
    scenario: Scenario,
    options: MavlinkRunOptions,
    progress: Callable[[float], None] | None = None,
    note: Callable[[str], None] | None = None,
    rows: list[tuple[Any, ...]] | None = None,
    record: FleetRun | None = None,
) -> MavlinkRunResult:
    """Run ``scenario`` over MAVLink (module docstring); every child process is stopped and
    reaped before this returns or raises.  A caller that passes ``rows`` and ``record``
    keeps what was logged up to a fault or an interrupt."""
    from bridges.mavlink import GeoPoint
    from bridges.mavlink.geodetic import LocalFrame

    say = note or (lambda _text: None)
    check_mavlink_scenario(scenario)
    requested_dt = scenario.dt_s
    scenario, period_note = effective_scenario(scenario)
    if period_note:
        say(period_note)
    dt = scenario.dt_s
    speedup = options.speedup
    real_dt = dt / speedup
    if real_dt < MIN_REAL_PERIOD_S:
        raise InvalidValueError(
            "--speedup", speedup, f"at most {dt / MIN_REAL_PERIOD_S:g} for a {dt:g} s period"
        )
    external = [v.id for v in scenario.vehicles if v.mavlink is not None or v.ardupilot is not None]
    # ArduPilot SITL binaries: resolved before anything starts (a missing one is bad input)
    ap_files = {
        v.id: (resolve_binary(v), resolve_defaults(v))
        for v in scenario.vehicles
        if v.ardupilot is not None
    }
    if options.clock == "stepped" and external:
        raise InvalidValueError(
            "--clock",
            "stepped",
            f"realtime (vehicles {', '.join(external)} are external autopilots; only spawned "
            "SITLs can be stepped)",
        )
    home = GeoPoint(*options.home)
    vehicles: dict[str, LinkedVehicle] = {}
    rows = [] if rows is None else rows
    sitls: list[SitlProcess] = []
    ardupilots: list[ArdupilotProcess] = []
    finished = False
    try:
        with sigterm_as_interrupt():
            # 1. spawn the SITL children (they wait for 'start')
            sysids = iter(range(1, 256))
            taken = {v.mavlink.sysid for v in scenario.vehicles if v.mavlink and v.mavlink.sysid}
            for v in scenario.vehicles:
                if v.mavlink is not None or v.ardupilot is not None:
                    continue
                sysid = next(s for s in sysids if s not in taken)
                port = free_udp_port()
                proc = SitlProcess(
                    v.id, sitl_argv(v, port, sysid, options.home, speedup, not options.realistic)
                )
                sitls.append(proc)
                ad = make_adapter(
                    v, f"udpout:127.0.0.1:{port}", sysid, home, speedup, options.realistic,
                    "arduplane" if v.kind is VehicleKind.FIXED_WING else "ardurover",
                )  # fmt: skip
                vehicles[v.id] = LinkedVehicle(v, ad, proc, sysid)
            deadline = time.monotonic() + options.startup_timeout_s
            for p in sitls:
                p.read_line("uavform sitl: ready", deadline)
            # 2. ArduPilot SITL binaries: one per vehicle, its home at its initial pose
            instances: set[int] = set()
            frame = LocalFrame(home)
            bring: list[tuple[LinkedVehicle, str, float]] = []
            for v in scenario.vehicles:
                if v.ardupilot is None:
                    continue
                sysid = next(s for s in sysids if s not in taken)
                inst = free_instance(instances)
                instances.add(inst)
                binary, defaults = ap_files[v.id]
                vhome = frame.from_local(v.initial.north_m, v.initial.east_m, 0.0)
                proc = ArdupilotProcess(
                    v.id, ardupilot_argv(binary, v, inst, sysid, vhome, speedup, defaults)
                )
                ardupilots.append(proc)
                url = gcs_url(inst)
                say(f"{v.id}: ArduPilot SITL {binary.name} -I {inst} at {url}")
                ad = make_adapter(v, url, sysid, home, speedup, options.realistic,
                                  v.ardupilot.firmware)  # fmt: skip
                lv = LinkedVehicle(v, ad, None, sysid)
                lv.extra["ardupilot"] = {"binary": str(binary), "instance": inst, "url": url}
                vehicles[v.id] = lv
                bring.append((lv, url, v.ardupilot.takeoff_alt_m))
            # 3. external vehicles and ArduPilot SITLs brought up together (in parallel):
            #    the run's t = 0 comes when every one is in its hold mode
            for v in scenario.vehicles:
                if v.mavlink is None:
                    continue
                m = v.mavlink
                say(f"{v.id}: bringing up {m.firmware} at {m.url}")
                ad = make_adapter(
                    v, m.url, m.sysid, home, speedup, options.realistic, m.firmware,
                    m.signing_key_file,
                )  # fmt: skip
                lv = LinkedVehicle(v, ad)
                vehicles[v.id] = lv
                bring.append((lv, m.url, m.takeoff_alt_m))
            bring_up_external(bring, options.bring_up_timeout_s, ardupilots)
            # 3. start the spawned vehicles together, then connect
            for p in sitls:
                p.say("start")
            deadline = time.monotonic() + options.startup_timeout_s
            for p in sitls:
                p.read_line("uavform sitl:", deadline)
            bring_up_spawned([vehicles[p.vid] for p in sitls], deadline)
            say(
                f"{len(sitls)} SITL vehicle(s) spawned "
                f"({'realistic ArduPlane-like' if options.realistic else 'ideal'} plant), "
                f"{len(vehicles) - len(sitls)} external; speed-up {speedup:g}, "
                f"control period {dt:g} s, {options.clock} clock"
            )
            n_steps = round(scenario.duration_s / dt)
            clock: RealTimeClock | SteppedSitlClock
            if options.clock == "stepped":
                clock = SteppedSitlClock(vehicles, dt, speedup)
                clock.hold(reset=True)  # start exactly at the scenario's initial states
            else:
                clock = RealTimeClock(vehicles, dt, speedup, n_steps)
            fleet = run_fleet(
                scenario, {vid: lv.adapter for vid, lv in vehicles.items()}, clock,
                rows.append, progress, record,
            )  # fmt: skip
            finished = True
    finally:
        if not finished and options.safe_mode != "none":
            leave_in_safe_mode(vehicles, options.safe_mode, say)
        for lv in vehicles.values():
            with contextlib.suppress(Exception):
                lv.adapter.close()
        for p in sitls:
            p.stop()
        for ap in ardupilots:
            ap.stop()
    initial = {}
    for vid, st in fleet.initial_states.items():
        i = vehicles[vid].spec.initial
        initial[vid] = {
            "north_m": st.north_m,
            "east_m": st.east_m,
            "alt_m": st.alt_m,
            "heading_rad": st.heading_rad,
            "speed_mps": st.speed_mps,
            "offset_from_config_m": math.hypot(st.north_m - i.north_m, st.east_m - i.east_m),
        }
    extra = {
        "via": "mavlink",
        "speedup": speedup,
        "plant": "realistic" if options.realistic else "ideal",
        "requested_control_period_s": requested_dt,
        "control_period_note": period_note,
        "loop": clock.stats(scenario.duration_s),
        "links": {vid: lv.link_stats(scenario.duration_s) for vid, lv in vehicles.items()},
        "initial_states": initial,
    }
    return MavlinkRunResult(
        scenario,
        rows,
        {vid: a.summary() for vid, a in fleet.agents.items()},
        fleet.steps,
        extra=extra,
    )


def leave_in_safe_mode(
    vehicles: dict[str, LinkedVehicle], mode: str, say: Callable[[str], None]
) -> None:
    """A run that ends early: every external vehicle (not a spawned SITL, which stops
    with the run) is switched to ``mode`` so it flies on by itself, not left in GUIDED
    with its last set points."""
    for vid, lv in vehicles.items():
        if lv.process is not None:
            continue
        try:
            lv.adapter.enter_safe_mode(mode, timeout_s=5.0)
            say(f"{vid}: left in {mode} mode")
        except Exception as e:  # the link may be what failed: say so, go on
            say(f"{vid}: could not be put in {mode} mode: {e}")


def parse_home(text: str | None) -> tuple[float, float, float]:
    if text is None:
        return DEFAULT_HOME
    parts = str(text).split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(x) for x in vals):
        raise InvalidValueError("--home", text, "LAT,LON,ALT (degrees, degrees, m AMSL)")
    return vals  # type: ignore[return-value]


__all__ = [
    "CLOCKS",
    "MIN_CONTROL_PERIOD_S",
    "MavlinkRunOptions",
    "MavlinkRunResult",
    "SitlProcess",
    "effective_scenario",
    "extrapolate",
    "heartbeat_timeout_s",
    "leave_in_safe_mode",
    "parse_home",
    "run_mavlink",
]
