"""The step test of :mod:`uavform.app.identify` over MAVLink: our spawned SITL or an
external autopilot already flying in its hold mode (GUIDED).

* :class:`MavlinkVehicle` — the adapter of :mod:`bridges.mavlink` as the test's vehicle,
  supervised at every control instant (:meth:`MavlinkVehicle.check`): its SITL process
  alive, a HEARTBEAT within :data:`~uavform.app.mavlink_run.HEARTBEAT_TIMEOUT_VEHICLE_S` of
  *vehicle* time, still armed in GUIDED — else a one-line :class:`LinkError`.
* :class:`SteppedIdentifyClock` — our spawned SITL on the stepped clock
  (:class:`~uavform.app.mavlink_clocks.SteppedSitlClock`): put back at its initial state,
  then advanced by one control period per tick once the command is sent (results
  independent of the machine's load; the pace is at most the speed-up).
* :class:`VehicleTimeClock` — real time (an external autopilot, or a SITL on
  ``--clock realtime``): a tick returns when the vehicle's telemetry reaches the next
  control instant on its own clock (the states' ``t_s``); instants the loop was a whole
  period late for are skipped and counted, never bunched.  The adapter re-sends the
  set points at its stream rate in between.
* :class:`MavlinkSession` — spawns (:func:`~uavform.app.sitl_process.sitl_argv`, as
  ``simulate --via mavlink`` spawns the vehicle) or connects, brings up, builds the clock;
  closing it leaves an external vehicle that stopped early in its safe mode (not one that
  left GUIDED by itself: someone else has it), closes the link and stops the SITL.

The trim command is restored by :func:`~uavform.app.identify.identify_vehicle` itself at
the end and on any error, Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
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
from uavform.app.mavlink_clocks import LinkedVehicle, SteppedSitlClock
from uavform.app.mavlink_run import (
    HEARTBEAT_TIMEOUT_VEHICLE_S,
    MIN_REAL_PERIOD_S,
    MavlinkRunOptions,
    heartbeat_timeout_s,
    leave_in_safe_mode,
    make_adapter,
)
from uavform.app.sitl_process import SitlProcess, free_udp_port, sitl_argv
from uavform.autopilot import AutopilotMode
from uavform.errors import InvalidValueError, LinkError
from uavform.scenario import AirframeModel, MavlinkSpec, VehicleSpec
from uavform.types import HoldCommand, Saturation, VehicleKind, VehicleState

#: the system id of the spawned SITL
SITL_SYSID = 1
#: an external vehicle's link is kept until the trim command was streamed this many times
#: more (or LINGER_TIMEOUT_S wall seconds passed)
LINGER_STREAMS = 3
LINGER_TIMEOUT_S = 2.0
#: vehicle-time tolerance of a control instant (time_boot_ms is whole milliseconds)
_INSTANT_EPS_S = 1e-6


def identify_spec(spec: VehicleSpec) -> VehicleSpec:
    """``spec`` as the step test flies it: no schedule, initially straight (the bring-up
    command is then the trim command, :func:`~uavform.app.bring_up.first_command`)."""
    initial = dataclasses.replace(spec.initial, turn_rate_rad_s=0.0)
    return dataclasses.replace(spec, schedule=(), initial=initial)


def _mode_name(adapter: Any, custom_mode: int | None) -> str:
    try:
        return type(adapter.hold_mode)(custom_mode).name
    except (TypeError, ValueError):
        return f"custom mode {custom_mode}"


class MavlinkVehicle:
    """A :class:`~uavform.autopilot.HoldingAutopilot` over one MAVLink adapter, supervised
    on vehicle time (module docstring); ``sent``: the last command sent."""

    def __init__(self, lv: LinkedVehicle, stepped: bool) -> None:
        self.lv = lv
        self.adapter = lv.adapter
        self.vid = lv.spec.id
        self.stepped = stepped
        self.sent: HoldCommand | None = None
        self.left_hold = False
        self.hold_name = _mode_name(self.adapter, self.adapter.hold_mode)
        self._heartbeat_vehicle_s: float | None = None
        self.adapter.link.add_listener(self._on_message)

    def _on_message(self, msg: Any, _local_s: float) -> None:  # reader thread
        if msg.get_type() == "HEARTBEAT":
            t = self.adapter.decoder.vehicle_time_s
            if t is not None:
                self._heartbeat_vehicle_s = t

    # -- HoldingAutopilot ----------------------------------------------------------------
    def send(self, cmd: HoldCommand) -> Saturation:
        self.sent = cmd
        try:
            return self.adapter.send(cmd)
        except OSError as e:  # a connection-oriented link (tcp:, serial) that broke
            raise LinkError(f"vehicle {self.vid}: {e}") from e

    def latest_state(self) -> VehicleState | None:
        return self.adapter.latest_state()

    @property
    def mode(self) -> AutopilotMode:
        return self.adapter.mode

    @property
    def link_alive(self) -> bool:
        return self.adapter.link_alive

    # -- supervision -------------------------------------------------------------------------
    def check(self) -> VehicleState:
        """The newest state, or LinkError (one line, naming the vehicle) if the SITL died,
        the link is lost (wall-clock HEARTBEAT timeout of a real-time link, or no HEARTBEAT
        for HEARTBEAT_TIMEOUT_VEHICLE_S of vehicle time) or it is no longer armed in its
        hold mode."""
        vid, ad = self.vid, self.adapter
        self.lv.check_alive(vid, heartbeat=not self.stepped)
        st = ad.latest_state()
        if st is None:
            raise LinkError(f"vehicle {vid}: no state telemetry")
        hb = self._heartbeat_vehicle_s
        if hb is None:
            self._heartbeat_vehicle_s = hb = st.t_s  # supervised from the first state on
        if st.t_s - hb > HEARTBEAT_TIMEOUT_VEHICLE_S:
            raise LinkError(
                f"vehicle {vid}: no HEARTBEAT for {st.t_s - hb:.1f} s of vehicle time "
                f"(timeout {HEARTBEAT_TIMEOUT_VEHICLE_S:g} s)"
            )
        status = ad.status
        if not (status.armed and status.custom_mode == ad.hold_mode):
            self.left_hold = True
            now = _mode_name(ad, status.custom_mode) if status.armed else "disarmed"
            raise LinkError(f"vehicle {vid} left {self.hold_name} (now {now})")
        return st


class _SteppedClock(SteppedSitlClock):
    """The stepped clock, noticing a dead SITL while it waits for its barrier (at once,
    not after the step timeout)."""

    def _reached(self, vid: str, seq: int) -> bool:
        if super()._reached(vid, seq):
            return True
        proc = self.vehicles[vid].process
        if proc is not None and (why := proc.died()) is not None:
            raise LinkError(f"vehicle {vid}: {why}")
        return False


class SteppedIdentifyClock:
    """Our spawned SITL advanced by ``dt_s`` of vehicle time per tick (module docstring)."""

    name = "stepped"

    def __init__(self, vehicle: MavlinkVehicle, dt_s: float, speedup: float) -> None:
        self.vehicle = vehicle
        self.dt_s = dt_s
        self._clock = _SteppedClock({vehicle.vid: vehicle.lv}, dt_s, speedup)
        self.k = 0
        self.missed = 0

    def start(self) -> VehicleState:
        """Back at the initial state, on the stepped clock; returns that state."""
        self._clock.hold(reset=True)
        self._clock.begin(0)
        return self.vehicle.check()

    def tick(self) -> None:
        self.k += 1
        self._clock.begin(self.k)
        self.vehicle.check()

    def stats(self) -> dict[str, Any]:
        return {"clock": self.name, "ticks": self.k, "missed_ticks": 0}


class VehicleTimeClock:
    """Control instants t₀ + k·δT on the vehicle's own clock (module docstring); a tick
    waits at most ``timeout_s`` (wall) for the telemetry to reach the next one."""

    name = "realtime"

    def __init__(self, vehicle: MavlinkVehicle, dt_s: float, timeout_s: float) -> None:
        self.vehicle = vehicle
        self.dt_s = dt_s
        self.timeout_s = timeout_s
        self.t0_s: float | None = None
        self.k = 0
        self.ticks = 0
        self.missed = 0

    def start(self) -> VehicleState:
        st = self.vehicle.check()
        self.t0_s = st.t_s
        return st

    def _due(self, t_s: float) -> bool:
        v = self.vehicle
        st = v.adapter.latest_state()
        if st is not None and st.t_s >= t_s:
            return True
        proc = v.lv.process
        return v.adapter.link.link_lost.is_set() or (proc is not None and proc.died() is not None)

    def tick(self) -> None:
        if self.t0_s is None:
            self.start()
        assert self.t0_s is not None
        self.k += 1
        self.ticks += 1
        due = self.t0_s + self.k * self.dt_s - _INSTANT_EPS_S
        reached = self.vehicle.adapter.link.wait_until(lambda: self._due(due), self.timeout_s)
        st = self.vehicle.check()
        if not reached:
            raise LinkError(
                f"vehicle {self.vehicle.vid}: no state telemetry for {self.timeout_s:g} s"
            )
        k_now = math.floor((st.t_s - self.t0_s) / self.dt_s + _INSTANT_EPS_S)
        if k_now > self.k:  # a whole period late: on to the current instant
            self.missed += k_now - self.k
            self.k = k_now

    def stats(self) -> dict[str, Any]:
        return {"clock": self.name, "ticks": self.ticks, "missed_ticks": self.missed}


class MavlinkSession:
    """One vehicle over MAVLink for the step test: ``external`` None spawns our SITL of
    ``spec`` (the vehicle ``simulate --via mavlink`` would spawn, :func:`identify_spec`),
    else connects to the autopilot at ``external.url``, which must be armed in GUIDED.
    Use as a context manager; :meth:`open`, then :meth:`engage`."""

    def __init__(
        self,
        spec: VehicleSpec,
        dt_s: float,
        options: MavlinkRunOptions,
        external: MavlinkSpec | None = None,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.spec = identify_spec(spec)
        self.dt_s = dt_s
        self.options = options
        self.external = external
        self.say = say or (lambda _text: None)
        self.process: SitlProcess | None = None
        self.ardupilot: ArdupilotProcess | None = None
        self.lv: LinkedVehicle | None = None
        self.vehicle: MavlinkVehicle | None = None
        self.clock: SteppedIdentifyClock | VehicleTimeClock | None = None
        self.engaged = False  # the test has commanded the vehicle
        stepped = options.clock == "stepped"
        if stepped and external is not None:
            raise InvalidValueError(
                "--clock", "stepped", "realtime (an external autopilot cannot be stepped)"
            )
        if not stepped and dt_s / options.speedup < MIN_REAL_PERIOD_S:
            raise InvalidValueError(
                "--speedup",
                options.speedup,
                f"at most {dt_s / MIN_REAL_PERIOD_S:g} for a {dt_s:g} s period on the "
                "realtime clock",
            )

    @property
    def source(self) -> str:
        """What was identified, for the profile's ``source``."""
        if self.external is not None:
            return f"mavlink:{self.external.firmware} {self.external.url}"
        if self.spec.ardupilot is not None:
            return f"ardupilot-sitl:{self.spec.ardupilot.firmware}"
        if self.spec.model is AirframeModel.JSBSIM:
            return f"sitl:jsbsim:{self.spec.jsbsim.aircraft}"
        return f"sitl:holding-{'realistic' if self.options.realistic else 'ideal'}"

    # -- life cycle --------------------------------------------------------------------------
    def __enter__(self) -> MavlinkSession:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close(aborted=exc_type is not None)

    def open(self) -> VehicleState:
        """Spawn and bring up our SITL (flying the trim command), or connect to the
        external vehicle and check it is armed in GUIDED; returns its current state."""
        if self.external is None:
            self._spawn()
        else:
            self._connect()
        assert self.lv is not None
        st = self.lv.adapter.latest_state()
        if st is None:
            raise LinkError(f"vehicle {self.spec.id}: no state telemetry")
        return st

    def _spawn(self) -> None:
        from bridges.mavlink import GeoPoint

        o, v = self.options, self.spec
        if v.ardupilot is not None:
            self._spawn_ardupilot()
            return
        port = free_udp_port()
        self.process = proc = SitlProcess(
            v.id, sitl_argv(v, port, SITL_SYSID, o.home, o.speedup, not o.realistic)
        )
        adapter = make_adapter(
            v, f"udpout:127.0.0.1:{port}", SITL_SYSID, GeoPoint(*o.home), o.speedup,
            o.realistic, "arduplane" if v.kind is VehicleKind.FIXED_WING else "ardurover",
        )  # fmt: skip
        self.lv = lv = LinkedVehicle(v, adapter, proc, SITL_SYSID)
        deadline = time.monotonic() + o.startup_timeout_s
        proc.read_line("uavform sitl: ready", deadline)
        proc.say("start")
        deadline = time.monotonic() + o.startup_timeout_s
        proc.read_line("uavform sitl:", deadline)
        bring_up_spawned([lv], deadline)  # airborne in GUIDED on the trim command
        self.vehicle = MavlinkVehicle(lv, stepped=o.clock == "stepped")

    def _spawn_ardupilot(self) -> None:
        """A real ArduPilot SITL binary (the vehicle's ``ardupilot`` table), spawned and
        brought up from the ground to GUIDED on the trim command (real-time clock)."""
        from bridges.mavlink import GeoPoint
        from bridges.mavlink.geodetic import LocalFrame

        o, v = self.options, self.spec
        assert v.ardupilot is not None
        binary, defaults = resolve_binary(v), resolve_defaults(v)
        inst = free_instance(set())
        home = GeoPoint(*o.home)
        vhome = LocalFrame(home).from_local(v.initial.north_m, v.initial.east_m, 0.0)
        self.ardupilot = ArdupilotProcess(
            v.id, ardupilot_argv(binary, v, inst, SITL_SYSID, vhome, o.speedup, defaults)
        )
        url = gcs_url(inst)
        self.say(f"{v.id}: ArduPilot SITL {binary.name} -I {inst} at {url}")
        adapter = make_adapter(v, url, SITL_SYSID, home, o.speedup, True, v.ardupilot.firmware)
        self.lv = lv = LinkedVehicle(v, adapter, None, SITL_SYSID)
        bring_up_external([(lv, url, v.ardupilot.takeoff_alt_m)], o.bring_up_timeout_s,
                          [self.ardupilot])  # fmt: skip
        self.vehicle = MavlinkVehicle(lv, stepped=False)

    def _connect(self) -> None:
        from bridges.mavlink import GeoPoint

        o, v, m = self.options, self.spec, self.external
        assert m is not None
        adapter = make_adapter(
            v, m.url, m.sysid, GeoPoint(*o.home), o.speedup, True, m.firmware, m.signing_key_file
        )
        self.lv = lv = LinkedVehicle(v, adapter)
        adapter.add_state_listener(lv.on_state)
        self.say(f"{v.id}: connecting to {m.firmware} at {m.url}")
        adapter.connect(timeout_s=min(o.bring_up_timeout_s, 10.0))
        adapter.wait_state(min(o.bring_up_timeout_s, 10.0))
        self.vehicle = MavlinkVehicle(lv, stepped=False)
        try:
            self.vehicle.check()
        except LinkError as e:  # not flying in GUIDED: it is not ours to take
            self.vehicle.left_hold = True
            raise LinkError(
                f"{e} — identify flies a vehicle already armed in {self.vehicle.hold_name} "
                "(switch it to GUIDED first)"
            ) from None

    def engage(self, trim: HoldCommand) -> SteppedIdentifyClock | VehicleTimeClock:
        """Fly ``trim`` and return the test's clock, started (a stepped SITL is put back at
        its initial state; an external vehicle gets the trim command now)."""
        v, o = self.vehicle, self.options
        assert v is not None
        if o.clock == "stepped":
            self.clock = SteppedIdentifyClock(v, self.dt_s, o.speedup)
        else:
            self.clock = VehicleTimeClock(v, self.dt_s, heartbeat_timeout_s(o.speedup))
        v.check()
        self.engaged = True
        v.send(trim)
        self.clock.start()
        return self.clock

    @staticmethod
    def _linger(lv: LinkedVehicle) -> None:
        """Keep the link up until the adapter's stream has re-sent the last (trim) command
        :data:`LINGER_STREAMS` times (a streamed command goes out without an ACK wait)."""
        ad = lv.adapter
        n = ad.stream_count
        ad.link.wait_until(lambda: ad.stream_count >= n + LINGER_STREAMS, LINGER_TIMEOUT_S)

    def close(self, aborted: bool) -> None:
        """Safe mode for an external vehicle whose test stopped early (unless it was never
        commanded, left GUIDED by itself, or ``safe_mode`` is none), then the link and the
        SITL."""
        lv, v = self.lv, self.vehicle
        if lv is None:
            if self.process is not None:
                self.process.stop()
            if self.ardupilot is not None:
                self.ardupilot.stop()
            return
        mode = self.options.safe_mode
        left = v is not None and v.left_hold
        if self.engaged and self.external is not None and not left:
            self._linger(lv)
        if aborted and self.engaged and self.external is not None and mode != "none":
            if left:
                self.say(f"{lv.spec.id}: not in GUIDED: its mode is left as it is")
            else:
                leave_in_safe_mode({lv.spec.id: lv}, mode, self.say)
        with contextlib.suppress(Exception):
            lv.adapter.close()
        if self.process is not None:
            self.process.stop()
        if self.ardupilot is not None:
            self.ardupilot.stop()


__all__ = [
    "SITL_SYSID",
    "MavlinkSession",
    "MavlinkVehicle",
    "SteppedIdentifyClock",
    "VehicleTimeClock",
    "identify_spec",
]
