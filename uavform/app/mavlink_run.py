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

The agent loop is the lockstep runner's (:mod:`uavform.app.runner`) with the same
:class:`~uavform.app.agent.FollowerAgent` per follower, paced in real time at δT / speed-up:
each tick reads every vehicle's latest state, brings them to one instant (the tick) by
dead-reckoning each state over its age (:func:`extrapolate`, constant V̇, ω along the arc of
(4.2)), sends scripted vehicles their schedule and followers their agents' hold commands.
States carry the run clock t = k·δT as ``t_s`` (each vehicle's own clock only measures
ages), so controllers that difference leader poses over time (C3) see the run's period.
A tick that is late by a whole period is skipped (counted in the summary), never bunched.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavform.app.agent import FollowerAgent, PlanBoard, leader_row, segment_at, setpoint_at
from uavform.app.runner import RunResult
from uavform.errors import InvalidValueError, LinkError, UavformError
from uavform.scenario import Scenario, VehicleSpec
from uavform.types import HoldCommand, VehicleKind, VehicleState, wrap_pi

#: smallest control period (vehicle time) carried over MAVLink: ArduPlane telemetry is
#: capped at 25 Hz (ARCHITECTURE.md), so one state per tick needs δT >= 0.04 s
MIN_CONTROL_PERIOD_S = 0.05
#: smallest real-time tick (δT / speed-up) the Python loop keeps reliably on 2 cores
MIN_REAL_PERIOD_S = 0.004
#: states older than this (vehicle seconds) are not extrapolated further
MAX_EXTRAPOLATION_S = 0.5
DEFAULT_HOME = (-35.363262, 149.165237, 584.0)  # ArduPilot SITL's CMAC
#: ideal plant: bank limit wide enough for |ω| = 0.5 rad/s at 35 m/s (60.7°) and a heading
#: lead that saturates the heading controller above it (GUIDED_P 50°/rad × 1.5 rad = 75°)
IDEAL_ROLL_LIMIT_DEG = 70.0
IDEAL_HEADING_LEAD_RAD = 1.5
#: the realistic SITL's airframe turn gain and EAS→TAS (sim.sitl.PlantParams defaults)
REALISTIC_TURN_GAIN = 0.75
MAV_CMD_REQUEST_MESSAGE = 512


# ------------------------------------------------------------------------------------------
# pure parts


def extrapolate(st: VehicleState, dt_s: float, t_s: float) -> VehicleState:
    """``st`` advanced by ``dt_s`` (>= 0) along the arc of (4.2) with constant V̇ and ω̇
    (speed and turn rate change linearly; the position integral uses their mean over the
    step, exact for constant V and ω), stamped ``t_s``."""
    if dt_s <= 0.0:
        return dataclasses.replace(st, t_s=t_s)
    v0, w0 = st.speed_mps, st.turn_rate_rad_s
    v1 = v0 + st.speed_rate_mps2 * dt_s
    w1 = w0 + st.turn_accel_rad_s2 * dt_s
    v, w = 0.5 * (v0 + v1), 0.5 * (w0 + w1)
    psi0 = st.heading_rad
    psi1 = psi0 + w * dt_s
    if abs(w * dt_s) > 1e-9:
        dn = v / w * (math.sin(psi1) - math.sin(psi0))
        de = -v / w * (math.cos(psi1) - math.cos(psi0))
    else:
        dn = v * dt_s * math.cos(psi0 + 0.5 * w * dt_s)
        de = v * dt_s * math.sin(psi0 + 0.5 * w * dt_s)
    return dataclasses.replace(
        st,
        t_s=t_s,
        north_m=st.north_m + dn,
        east_m=st.east_m + de,
        alt_m=st.alt_m + st.climb_rate_mps * dt_s,
        heading_rad=wrap_pi(psi1),
        speed_mps=v1,
        turn_rate_rad_s=w1,
    )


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
# processes


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 that is free now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SitlProcess:
    """One ``python -m sim.sitl --control-stdin`` child: it announces ``ready``, starts its
    vehicle on ``start`` and stops on ``stop`` or when its stdin closes (so it never
    outlives this process, even one that is killed)."""

    def __init__(self, vid: str, argv: list[str]) -> None:
        self.vid = vid
        self.argv = argv
        self._err = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._err,
            start_new_session=True,  # a terminal's Ctrl-C reaches us; we stop the children
        )
        self._buf = b""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stderr_tail(self, n: int = 400) -> str:
        with contextlib.suppress(OSError, ValueError):
            self._err.seek(0)
            text = self._err.read().decode("utf-8", "replace").strip()
            return text[-n:]
        return ""

    def died(self) -> str | None:
        """None while running, else why it ended."""
        rc = self.proc.poll()
        if rc is None:
            return None
        tail = self.stderr_tail()
        return f"SITL process exited with code {rc}" + (f": {tail}" if tail else "")

    def read_line(self, prefix: str, deadline: float) -> str:
        """The next stdout line starting with ``prefix`` (LinkError on timeout or exit)."""
        out = self.proc.stdout
        assert out is not None
        fd = out.fileno()
        while True:
            while b"\n" in self._buf:
                line, self._buf = self._buf.split(b"\n", 1)
                text = line.decode("utf-8", "replace").strip()
                if text.startswith(prefix):
                    return text
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise LinkError(f"vehicle {self.vid}: no '{prefix}' from its SITL in time")
            ready, _, _ = select.select([fd], [], [], min(left, 0.5))
            if ready:
                chunk = os.read(fd, 4096)
                if not chunk:
                    why = self.died() or "SITL closed its output"
                    raise LinkError(f"vehicle {self.vid}: {why}")
                self._buf += chunk
            elif (why := self.died()) is not None:
                raise LinkError(f"vehicle {self.vid}: {why}")

    def say(self, word: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdin is not None
            self.proc.stdin.write(word.encode() + b"\n")
            self.proc.stdin.flush()

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Ask it to stop (``stop``, then EOF), then SIGTERM, then SIGKILL; reap it."""
        if self.proc.poll() is None:
            self.say("stop")
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        for sig in (None, signal.SIGTERM, signal.SIGKILL):
            if sig is not None and self.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s if sig is None else 3.0)
                break
            except subprocess.TimeoutExpired:
                continue
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdout is not None
            self.proc.stdout.close()
        self._err.close()
        return self.proc.returncode


def sitl_argv(
    v: VehicleSpec,
    port: int,
    sysid: int,
    home: tuple[float, float, float],
    speedup: float,
    ideal: bool,
) -> list[str]:
    """The command line of a spawned SITL vehicle for ``v``."""
    i, lim, ap = v.initial, v.limits, v.autopilot
    plane = v.kind is VehicleKind.FIXED_WING

    def nums(*xs: float) -> str:
        return ",".join(repr(float(x)) for x in xs)

    # "--opt=value": values may start with "-" (negative coordinates)
    argv = [
        sys.executable, "-m", "sim.sitl",
        "--model=" + ("holding" if plane else "unicycle"),
        "--firmware=" + ("arduplane" if plane else "ardurover"),
        "--home=" + nums(*home),
        f"--port={port}", f"--sysid={sysid}", f"--speedup={float(speedup)!r}",
        "--airborne", "--control-stdin", "--quiet", "--prearm-s=0",
        "--initial=" + nums(
            i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, i.turn_rate_rad_s),
        "--limits=" + nums(
            lim.min_speed_mps, lim.max_speed_mps, lim.max_turn_rate_rad_s,
            lim.max_climb_rate_mps, lim.max_sink_rate_mps),
        "--time-constants=" + nums(ap.tau_speed_s, ap.tau_turn_s, ap.tau_alt_a_s, ap.tau_alt_b_s),
    ]  # fmt: skip
    if plane:
        argv.append("--hold-initial")
    if ideal:
        argv.append("--ideal")
        if plane:
            argv.append(f"--roll-limit-deg={IDEAL_ROLL_LIMIT_DEG!r}")
    return argv


# ------------------------------------------------------------------------------------------
# vehicles over MAVLink


@dataclass
class LinkedVehicle:
    """One vehicle of the run: its adapter, its latest state with the local receive time."""

    spec: VehicleSpec
    adapter: Any
    process: SitlProcess | None = None
    sysid: int | None = None
    latest: tuple[VehicleState, float] | None = None
    states: int = 0
    age_sum_s: float = 0.0
    age_max_s: float = 0.0
    samples: int = 0
    stale_since: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def on_state(self, st: VehicleState) -> None:  # reader thread
        self.latest = (st, time.monotonic())
        self.states += 1

    def sample(self, now: float, t_run: float, speedup: float) -> VehicleState | None:
        """The latest state brought to the local instant ``now`` (stamped ``t_run``)."""
        got = self.latest
        if got is None:
            return None
        st, rx = got
        age = max(0.0, (now - rx) * speedup)
        self.samples += 1
        self.age_sum_s += age
        self.age_max_s = max(self.age_max_s, age)
        return extrapolate(st, min(age, MAX_EXTRAPOLATION_S), t_run)

    def link_stats(self, duration_s: float) -> dict[str, Any]:
        link = self.adapter.link
        out = {
            "firmware": self.adapter.firmware_name,
            "url": link.config.url,
            "sysid": link.target_system,
            "spawned": self.process is not None,
            "messages_received": link.messages_received,
            "bad_packets": link.bad_packets,
            "states_received": self.states,
            "state_rate_hz": self.states / duration_s if duration_s > 0 else None,
            "mean_state_age_s": self.age_sum_s / self.samples if self.samples else None,
            "max_state_age_s": self.age_max_s,
            "granted_rates_hz": dict(self.adapter.granted_rates_hz),
            "setpoints_streamed": self.adapter.stream_count,
        }
        out.update(self.extra)
        return out


def _adapter(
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
        LinkConfig(url, target_system=sysid, signing_key_file=signing_key_file),
        home,
        limits=v.limits,
        telemetry=telemetry,
        stream_hz=stream_hz,
    )
    extra: dict[str, Any] = {}
    if firmware == "arduplane":
        extra["turn"] = (
            PlaneTurnHold(turn_gain=REALISTIC_TURN_GAIN, eas2tas=1.0)  # V is ground speed
            if realistic
            else PlaneTurnHold(lead_rad=IDEAL_HEADING_LEAD_RAD)
        )
    return connect_autopilot(firmware, cfg, **extra)


def _bring_up_spawned(lvs: list[LinkedVehicle], deadline: float) -> None:
    """Connect to the spawned vehicles (airborne in GUIDED) in parallel: they fly from the
    moment they start, so the time to the first tick is the initial-state error."""
    errors: dict[str, BaseException] = {}

    def one(lv: LinkedVehicle) -> None:
        lv.adapter.add_state_listener(lv.on_state)
        try:
            # ask for a HEARTBEAT now (MAV_CMD_REQUEST_MESSAGE) instead of waiting up to a
            # vehicle second for the scheduled one
            lv.adapter.link.start()
            lv.adapter.link.command_long(MAV_CMD_REQUEST_MESSAGE, 0.0, wait=False)
            lv.adapter.bring_up(
                _first_command(lv.spec), timeout_s=max(1.0, deadline - time.monotonic())
            )
        except BaseException as e:  # reported below, naming the vehicle
            errors[lv.spec.id] = e

    threads = [threading.Thread(target=one, args=(lv,), daemon=True) for lv in lvs]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for lv in lvs:
        e = errors.get(lv.spec.id)
        if e is not None:
            why = lv.process.died() if lv.process is not None else None
            raise LinkError(f"vehicle {lv.spec.id}: {why or e}") from e


def _first_command(v: VehicleSpec) -> HoldCommand:
    lim = v.limits
    seg = segment_at(v.schedule, 0.0)
    i = v.initial
    if seg is not None:
        alt = seg.alt_m if seg.alt_m is not None else i.alt_m
        speed, turn = seg.speed_mps, seg.turn_rate_rad_s
    else:
        alt, speed, turn = i.alt_m, i.speed_mps, i.turn_rate_rad_s
    speed = min(max(speed, lim.min_speed_mps), lim.max_speed_mps)
    return HoldCommand(speed, turn, alt)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM ends the run like Ctrl-C (clean shutdown of the children)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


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

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speedup) and 0.0 < self.speedup <= 100.0):
            raise InvalidValueError("--speedup", self.speedup, "a number in (0, 100]")
        lat, lon, alt = self.home
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise InvalidValueError("--home", self.home, "LAT,LON,ALT with valid degrees")


def run_mavlink(
    scenario: Scenario,
    options: MavlinkRunOptions,
    progress: Callable[[float], None] | None = None,
    note: Callable[[str], None] | None = None,
) -> MavlinkRunResult:
    """Run ``scenario`` over MAVLink (module docstring); every child process is stopped and
    reaped before this returns or raises."""
    from bridges.mavlink import GeoPoint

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
    home = GeoPoint(*options.home)
    vehicles: dict[str, LinkedVehicle] = {}
    sitls: list[SitlProcess] = []
    try:
        with _sigterm_as_interrupt():
            # 1. spawn the SITL children (they wait for 'start')
            sysids = iter(range(1, 256))
            taken = {v.mavlink.sysid for v in scenario.vehicles if v.mavlink and v.mavlink.sysid}
            for v in scenario.vehicles:
                if v.mavlink is not None:
                    continue
                sysid = next(s for s in sysids if s not in taken)
                port = free_udp_port()
                proc = SitlProcess(
                    v.id, sitl_argv(v, port, sysid, options.home, speedup, not options.realistic)
                )
                sitls.append(proc)
                ad = _adapter(
                    v, f"udpout:127.0.0.1:{port}", sysid, home, speedup, options.realistic,
                    "arduplane" if v.kind is VehicleKind.FIXED_WING else "ardurover",
                )  # fmt: skip
                vehicles[v.id] = LinkedVehicle(v, ad, proc, sysid)
            deadline = time.monotonic() + options.startup_timeout_s
            for p in sitls:
                p.read_line("uavform sitl: ready", deadline)
            # 2. external vehicles first: the spawned ones fly from the moment they start
            for v in scenario.vehicles:
                if v.mavlink is None:
                    continue
                m = v.mavlink
                say(f"{v.id}: bringing up {m.firmware} at {m.url}")
                ad = _adapter(
                    v, m.url, m.sysid, home, speedup, options.realistic, m.firmware,
                    m.signing_key_file,
                )  # fmt: skip
                lv = LinkedVehicle(v, ad)
                vehicles[v.id] = lv
                ad.add_state_listener(lv.on_state)
                t_up = time.monotonic()
                try:
                    ad.bring_up(
                        _first_command(v),
                        takeoff_alt_m=m.takeoff_alt_m,
                        timeout_s=options.bring_up_timeout_s,
                    )
                except UavformError as e:
                    raise LinkError(f"vehicle {v.id} ({m.url}): bring-up failed: {e}") from e
                lv.extra["bring_up_s"] = round(time.monotonic() - t_up, 3)
            # 3. start the spawned vehicles together, then connect
            for p in sitls:
                p.say("start")
            deadline = time.monotonic() + options.startup_timeout_s
            for p in sitls:
                p.read_line("uavform sitl:", deadline)
            _bring_up_spawned([vehicles[p.vid] for p in sitls], deadline)
            say(
                f"{len(sitls)} SITL vehicle(s) spawned "
                f"({'realistic ArduPlane-like' if options.realistic else 'ideal'} plant), "
                f"{len(vehicles) - len(sitls)} external; speed-up {speedup:g}, "
                f"control period {dt:g} s"
            )
            rows, agents, loop = _loop(scenario, vehicles, speedup, progress)
    finally:
        for lv in vehicles.values():
            with contextlib.suppress(Exception):
                lv.adapter.close()
        for p in sitls:
            p.stop()
    n_steps = round(scenario.duration_s / dt)
    extra = {
        "via": "mavlink",
        "speedup": speedup,
        "plant": "realistic" if options.realistic else "ideal",
        "requested_control_period_s": requested_dt,
        "control_period_note": period_note,
        "loop": loop,
        "links": {vid: lv.link_stats(scenario.duration_s) for vid, lv in vehicles.items()},
    }
    extra["initial_states"] = loop.pop("initial_states")
    return MavlinkRunResult(
        scenario, rows, {vid: a.summary() for vid, a in agents.items()}, n_steps, extra
    )


def _loop(
    scenario: Scenario,
    vehicles: dict[str, LinkedVehicle],
    speedup: float,
    progress: Callable[[float], None] | None,
) -> tuple[list[tuple[Any, ...]], dict[str, FollowerAgent], dict[str, Any]]:
    """The agent loop (the lockstep runner's, paced in real time)."""
    dt = scenario.dt_s
    real_dt = dt / speedup
    n_steps = round(scenario.duration_s / dt)
    order = scenario.graph.topological_order()
    follower_specs = {f.follower: f for f in scenario.followers}
    scripted = {v.id: v.schedule for v in scenario.vehicles if v.id not in follower_specs}
    board = PlanBoard(scripted)
    agents: dict[str, FollowerAgent] = {}
    commands: dict[str, HoldCommand] = {
        vid: _first_command(lv.spec) for vid, lv in vehicles.items() if vid in scripted
    }
    next_segment = dict.fromkeys(scripted, 0)
    rows: list[tuple[Any, ...]] = []
    report_every = max(1, n_steps // 100)
    missed = 0
    max_late = 0.0
    initial: dict[str, Any] = {}
    t0 = time.monotonic()
    k = 0
    while k <= n_steps:
        due = t0 + k * real_dt
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)  # pacing to the real-time tick (not synchronisation)
            now = time.monotonic()
        late = now - due
        max_late = max(max_late, late)
        if late >= real_dt and k > 0:  # a whole period late: skip to the current tick
            skip = min(int(late / real_dt), n_steps - k)
            if skip > 0:
                missed += skip
                k += skip
                continue
        t = k * dt
        states: dict[str, VehicleState] = {}
        for vid, lv in vehicles.items():
            st = lv.sample(now, t, speedup)
            if st is None:
                raise LinkError(f"vehicle {vid}: no state telemetry")
            states[vid] = st
            if k % 10 == 0:
                _check_alive(vid, lv, now)
        if k == 0:
            for vid, st in states.items():
                i = vehicles[vid].spec.initial
                initial[vid] = {
                    "north_m": st.north_m,
                    "east_m": st.east_m,
                    "alt_m": st.alt_m,
                    "heading_rad": st.heading_rad,
                    "speed_mps": st.speed_mps,
                    "offset_from_config_m": math.hypot(
                        st.north_m - i.north_m, st.east_m - i.east_m
                    ),
                }
            for vid, f in follower_specs.items():
                agents[vid] = FollowerAgent(f, dt, vehicles[vid].spec.limits, states[vid])
        for vid in order:
            lv = vehicles[vid]
            st = states[vid]
            agent = agents.get(vid)
            if agent is None:
                schedule = scripted.get(vid, ())
                j = next_segment[vid]
                while j < len(schedule) and schedule[j].t_s <= t + 1e-9:
                    seg = schedule[j]
                    alt = seg.alt_m if seg.alt_m is not None else commands[vid].alt_m
                    commands[vid] = HoldCommand(seg.speed_mps, seg.turn_rate_rad_s, alt)
                    j += 1
                next_segment[vid] = j
                sat = _send(vid, lv, commands[vid])
                rows.append(
                    leader_row(t, vid, st, lv.adapter.config.limits.clamp(commands[vid])[0], sat)
                )
                continue
            lst = states[agent.leader]
            spec = agent.spec
            sp = setpoint_at(spec, t) if spec.setpoint_changes else spec.setpoint
            if agent.due(k):
                cmd, _ = agent.update(t, st, lst, sp, board)
            else:
                cmd = agent.last[0]  # type: ignore[index]
            sat = _send(vid, lv, cmd)
            rows.append(agent.record(t, st, lst, sp, dt, sat))
        board.commit()
        if progress is not None and k % report_every == 0:
            progress(k / n_steps if n_steps else 1.0)
        k += 1
    if progress is not None:
        progress(1.0)
    wall = time.monotonic() - t0
    loop = {
        "ticks": n_steps + 1,
        "missed_ticks": missed,
        "max_tick_late_s": max_late,
        "wall_s": wall,
        "achieved_speedup": scenario.duration_s / wall if wall > 0 else None,
        "initial_states": initial,
    }
    return rows, agents, loop


def _send(vid: str, lv: LinkedVehicle, cmd: HoldCommand) -> bool:
    try:
        return lv.adapter.send(cmd).any
    except UavformError as e:
        raise LinkError(f"vehicle {vid}: {e}") from e


def _check_alive(vid: str, lv: LinkedVehicle, now: float) -> None:
    if lv.process is not None and (why := lv.process.died()) is not None:
        raise LinkError(f"vehicle {vid}: {why}")
    if not lv.adapter.link_alive:
        raise LinkError(f"vehicle {vid}: MAVLink heartbeat lost ({lv.adapter.link.config.url})")


# ------------------------------------------------------------------------------------------
# CLI entry


def _home(text: str | None) -> tuple[float, float, float]:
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


def simulate(args: argparse.Namespace) -> int:
    """``uavform simulate CONFIG --via mavlink``: run, write log.csv / summary.json / PNGs."""
    import json

    from uavform.app import config
    from uavform.app.cli import EXIT_OK, Progress
    from uavform.app.outputs import write_all

    scenario = config.load(config.resolve(args.config), args.set or ())
    speedup = getattr(args, "speedup", None)
    try:
        speedup_f = 1.0 if speedup is None else float(speedup)
    except ValueError:
        raise InvalidValueError("--speedup", speedup, "a number in (0, 100]") from None
    options = MavlinkRunOptions(
        speedup=speedup_f,
        realistic=not getattr(args, "ideal", False),
        home=_home(getattr(args, "home", None)),
    )
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-mavlink"
    progress = Progress(f"simulate {scenario.name} via mavlink", enabled=not args.quiet)
    t0 = time.perf_counter()
    result = run_mavlink(scenario, options, progress, progress.note)
    wall = time.perf_counter() - t0
    summary = write_all(result, out, plots=not args.no_plots, note=progress.note)
    loop = result.extra["loop"]
    progress.note(
        f"{result.steps} ticks in {wall:.1f} s wall ({loop['missed_ticks']} missed, "
        f"max late {loop['max_tick_late_s'] * 1e3:.1f} ms)"
    )
    print(json.dumps({"out": str(out), **summary}, indent=2))
    return EXIT_OK


__all__ = [
    "MIN_CONTROL_PERIOD_S",
    "MavlinkRunOptions",
    "MavlinkRunResult",
    "SitlProcess",
    "effective_scenario",
    "extrapolate",
    "run_mavlink",
    "simulate",
]
