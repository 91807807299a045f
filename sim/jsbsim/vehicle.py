"""A JSBSim aircraft under our holding-mode autopilot, as a
:class:`~uavform.autopilot.HoldingAutopilot` advanced in lockstep.

Each control period the vehicle runs ``fdm_steps`` FDM steps.  The autopilot law
(:mod:`sim.jsbsim.autopilot`) runs in two rates: its outer loops (altitude, climb rate →
pitch, throttle, turn rate → bank) once per control period, its inner loops (bank slew,
bank → aileron, pitch → elevator, rudder) at every FDM step — by default inside JSBSim, as
the system ``uavform_autopilot.xml`` (``inner_loops = "jsbsim"``: no Python per FDM step),
or in Python (``inner_loops = "python"``, :meth:`HoldAutopilotLaw.inner`, the reference).

What it reports is ground referenced, like a GNSS-aided autopilot: ``speed_mps`` is the
ground speed, ``heading_rad`` the course over ground, ``turn_rate_rad_s`` the course rate
(averaged over the control period); V̇ and ω̇ are differenced over the last control period.
In still air course = heading and ground speed = true airspeed. By default the autopilot
holds *ground speed* and *course rate* (``ground_referenced``), the quantities of
(4.2)-(4.3), so a formation flies the same in a steady wind; air referenced, it holds
airspeed and heading rate (as ArduPlane does) and the controllers see the wind as a
disturbance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sim.jsbsim.aircraft import AircraftDefaults, defaults_for
from sim.jsbsim.autopilot import AirframeLimits, AutopilotGains, Demands, HoldAutopilotLaw
from sim.jsbsim.fdm import CALM, FT_M, JsbsimAircraft, Wind
from sim.vehicle import InitialState
from uavform.autopilot import AutopilotMode
from uavform.errors import InvalidValueError
from uavform.types import (
    NO_SATURATION,
    GeoPoint,
    HoldCommand,
    Saturation,
    VehicleLimits,
    VehicleState,
    all_finite,
    wrap_pi,
)

#: the home of a lockstep JSBSim run when the scenario names none (the SITL's default)
DEFAULT_HOME = GeoPoint(-35.363262, 149.165237, 584.0)
MIN_FDM_RATE_HZ = 100.0
INNER_LOOPS = ("jsbsim", "python")


@dataclass(frozen=True)
class JsbsimSettings:
    """A JSBSim vehicle: the aircraft, its FDM rate floor, autopilot gains and limits (None:
    the aircraft's defaults, :mod:`sim.jsbsim.aircraft`), the air it flies in."""

    aircraft: str = "J3Cub"
    min_fdm_rate_hz: float = MIN_FDM_RATE_HZ
    gains: AutopilotGains | None = None
    limits: AirframeLimits | None = None
    wind: Wind = field(default_factory=lambda: CALM)
    #: hold ground speed and course rate (GNSS), as the model (4.2)-(4.3) means them, so a
    #: formation is flown the same in wind; false: airspeed and heading rate (ArduPlane)
    ground_referenced: bool = True
    #: where the inner loops run at the FDM rate: "jsbsim" (the FDM's own system
    #: components, C++) or "python" (HoldAutopilotLaw.inner: the same law, slower)
    inner_loops: str = "jsbsim"

    def __post_init__(self) -> None:
        defaults_for(self.aircraft)  # an aircraft with autopilot defaults
        if self.inner_loops not in INNER_LOOPS:
            raise InvalidValueError("inner_loops", self.inner_loops, " or ".join(INNER_LOOPS))
        if not (math.isfinite(self.min_fdm_rate_hz) and 100.0 <= self.min_fdm_rate_hz <= 2000.0):
            raise InvalidValueError("min_fdm_rate_hz", self.min_fdm_rate_hz, "within [100, 2000]")

    def resolved(self) -> tuple[AircraftDefaults, AutopilotGains, AirframeLimits]:
        d = defaults_for(self.aircraft)
        return d, self.gains or d.gains, self.limits or d.limits


def fdm_steps(control_dt_s: float, min_rate_hz: float) -> int:
    """FDM steps per control period: the fewest that reach ``min_rate_hz``."""
    return max(1, math.ceil(control_dt_s * min_rate_hz - 1e-9))


def state_of(fields: tuple[float, ...]) -> VehicleState:
    """The reported state of :meth:`JsbsimVehicle.state_fields`: the FDM's numbers checked
    finite (the checks of the validating constructor, which names a bad one) without the
    frozen class's field stores."""
    if all_finite(*fields):
        return VehicleState._trusted(*fields)
    return VehicleState(*fields)


def crashed_error(aircraft: str) -> InvalidValueError:
    """What advancing an aircraft that has hit the ground raises."""
    return InvalidValueError("vehicle", aircraft, "an aircraft that has not hit the ground")


class JsbsimVehicle:
    """A trimmed JSBSim aircraft flown by :class:`HoldAutopilotLaw` (module doc).

    ``limits`` are the hold limits the command is clipped to (speed range, |ω|, climb and
    sink); the autopilot's own airframe limits (bank, stall margin, pitch) apply inside."""

    def __init__(
        self,
        initial: InitialState,
        limits: VehicleLimits,
        settings: JsbsimSettings,
        dt_s: float,
        home: GeoPoint = DEFAULT_HOME,
        t0_s: float = 0.0,
    ) -> None:
        defaults, gains, air = settings.resolved()
        if initial.speed_mps < air.min_airspeed_mps:
            raise InvalidValueError(
                "initial.speed_mps",
                initial.speed_mps,
                f">= the {settings.aircraft}'s lowest hold speed {air.min_airspeed_mps:g} m/s "
                f"(stall {defaults.stall_speed_mps:g} m/s)",
            )
        if initial.alt_m < 30.0:
            raise InvalidValueError(
                "initial.alt_m", initial.alt_m, ">= 30 m above home (air start)"
            )
        # the hold limits never exceed what the airframe's autopilot will fly
        self.limits = limits
        self.airframe_limits = air.within(limits)
        self.settings = settings
        self.dt_s = dt_s
        self.steps = fdm_steps(dt_s, settings.min_fdm_rate_hz)
        self.fdm_dt_s = dt_s / self.steps
        self.home = home
        self.air = JsbsimAircraft(
            settings.aircraft, self.fdm_dt_s, home, settings.wind,
            inner_loops=settings.inner_loops == "jsbsim",
        )  # fmt: skip
        self.trim = self.air.initialise(
            initial.north_m, initial.east_m, initial.alt_m, initial.heading_rad, initial.speed_mps
        )
        if self.air.inner_loops:
            self.air.engage(gains, self.airframe_limits.bank_slew_rad_s)
        self.law = HoldAutopilotLaw(
            gains, self.airframe_limits, self.trim.throttle, self.trim.pitch_rad,
            self.trim.elevator, settings.ground_referenced,
        )  # fmt: skip
        self.law.reset(initial.alt_m)
        self._t0_s = t0_s
        self._k = 0
        self.t_s = t0_s
        self._cmd = HoldCommand(initial.speed_mps, 0.0, initial.alt_m)
        self.last_saturation = NO_SATURATION
        self._raw = self.air.raw()
        self._reported_rate = 0.0
        self._prev = (initial.speed_mps, 0.0)  # (V, ω) at the previous control instant
        self._state: VehicleState | None = None
        self._fields: tuple[float, ...] | None = None
        self._crashed = False
        self._demands: Demands | None = None
        self._course0 = 0.0

    # -- HoldingAutopilot -----------------------------------------------------------
    @property
    def mode(self) -> AutopilotMode:
        return AutopilotMode.FAILSAFE if self._crashed else AutopilotMode.HOLD

    @property
    def link_alive(self) -> bool:
        return True

    def send(self, cmd: HoldCommand) -> Saturation:
        clipped, sat = self.limits.clamp(cmd)
        self._cmd = clipped
        self.last_saturation = sat
        return sat

    @property
    def command(self) -> HoldCommand:
        return self._cmd

    def reference_state(self) -> VehicleState:
        """A scripted JSBSim leader publishes what it flies (its channels have lag)."""
        return self.latest_state()

    def latest_state(self) -> VehicleState:
        st = self._state
        if st is None:
            st = self._state = state_of(self.state_fields())
        return st

    def state_fields(self) -> tuple[float, ...]:
        """The reported state's ten fields now (``VehicleState``'s order), unchecked: what
        :meth:`latest_state` is built from (a worker process sends them, sim.jsbsim.workers)."""
        f = self._fields
        if f is None:
            n, e, alt, vn, ve, vd = self.air.local(self._raw)
            v = math.hypot(vn, ve)
            w = self._reported_rate
            v0, w0 = self._prev
            dt = self.dt_s
            vdot, wdot = ((v - v0) / dt, (w - w0) / dt) if self._k else (0.0, 0.0)
            psi = math.atan2(ve, vn)
            f = self._fields = (self.t_s, n, e, alt, psi, v, w, -vd, vdot, wdot)
        return f

    # -- lockstep -----------------------------------------------------------------
    def advance(self) -> None:
        """Advance one control period: the outer loops once, then ``steps`` FDM steps (the
        inner loops at each, in JSBSim or in Python)."""
        self.begin_period()
        self.run_period()
        self.end_period()

    def begin_period(self) -> None:
        """:meth:`advance`'s first part: the outer loops, once per control period (ground
        referenced: on the course rate of the last period, what the vehicle reports); with
        the inner loops in JSBSim their demands are set for :meth:`run_period`.

        (A fleet of aircraft is advanced by phases — every aircraft's outer loops, then
        every aircraft's FDM steps, back to back, then every aircraft's new state — the same
        operations on each aircraft in its order, the aircraft being independent; JSBSim's
        steps then run without the Python of the periods between them, which evicts
        JSBSim's code from the caches.)"""
        if self._crashed:
            raise crashed_error(self.settings.aircraft)
        st = self.latest_state()
        self._prev = (st.speed_mps, st.turn_rate_rad_s)
        raw = self._raw
        rate = self._reported_rate if self.settings.ground_referenced else None
        s = self.air.airframe_sample(raw, self.home.alt_amsl_m, rate)
        self._demands = demands = self.law.outer(self.dt_s, s, self._cmd)
        self._course0 = math.atan2(raw[2], raw[1])
        if self.air.inner_loops:
            self.air.demand(demands)

    def check_flying(self) -> None:
        """Raises ``InvalidValueError`` once the aircraft has hit the ground (its run ends
        there: :meth:`begin_period` checks it first)."""
        if self._crashed:
            raise crashed_error(self.settings.aircraft)

    def run_period(self) -> None:
        """:meth:`advance`'s FDM steps (the inner loops at each: JSBSim's, or in Python)."""
        air = self.air
        if air.inner_loops:  # the inner loops are JSBSim's: no Python per FDM step
            run = air.fdm_run  # JSBSim's own step, no Python frame between
            for _ in range(self.steps):
                run()
            return
        law, raw, demands = self.law, self._raw, self._demands
        h, dt = self.home.alt_amsl_m, self.fdm_dt_s
        for _ in range(self.steps):
            surf = law.inner(dt, air.airframe_sample(raw, h), demands)
            air.command(surf)
            air.run()
            raw = air.raw()

    def end_period(self) -> None:
        """:meth:`advance`'s last part: the new state (reported: the course rate over the
        control period, GNSS-like)."""
        raw = self._raw = self.air.raw()
        self._reported_rate = wrap_pi(math.atan2(raw[2], raw[1]) - self._course0) / self.dt_s
        self._k += 1
        self.t_s = self._t0_s + self._k * self.dt_s
        self._state = self._fields = None
        if raw[7] <= 0.0:  # h_agl
            self._crashed = True

    def airframe_sample(self) -> tuple[float, ...]:
        """(alt_m, roll_rad, pitch_rad, airspeed_mps, throttle, aileron, elevator, rudder)
        now: what a flight log of the airframe records."""
        return self.airframe_row()[2:]

    def airframe_row(self, vid: str = "") -> tuple[float | str, ...]:
        """(t_s, ``vid``, *:meth:`airframe_sample`): the airframe log's row of now, built
        in one go (every vehicle, every tick)."""
        r = self._raw
        ail, elev, rud, thr = self.air.surfaces()
        alt = r[6] * FT_M - self.home.alt_amsl_m
        return (self.t_s, vid, alt, r[8], r[9], r[0] * FT_M, thr, ail, elev, rud)

    def attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in radians, for plots and telemetry."""
        r = self._raw
        return r[8], r[9], wrap_pi(r[10])
