"""A JSBSim aircraft as the airframe of a SITL plane (``--model jsbsim[:AIRCRAFT]``).

:class:`JsbsimAirframe` has the interface :class:`~sim.sitl.firmware.plane.PlaneEmulator`
uses of :class:`~sim.sitl.plant.PlaneAirframe` (``initial``, ``step``, ``vehicle_state``,
``ground_speed_mps``, ``eas2tas``, ``delay_steps``, ``dt_s``, ``limits``), but what answers
the emulator's demands is a 6-DOF JSBSim FDM (:class:`~sim.jsbsim.fdm.JsbsimAircraft`)
flown by the JSBSim holding autopilot's inner loops (:class:`~sim.jsbsim.bank_hold.
BankHoldLaw`): the demand's bank angle → aileron (bank PID) and rudder (coordination), its
equivalent airspeed → throttle, its altitude → pitch → elevator.

* **Rates.**  Each physics step of the SITL (``physics_dt_s``, 0.02 s by default) runs the
  fewest FDM steps that reach ``min_fdm_rate_hz`` (≥ 100 Hz: 2 steps of 10 ms), the
  autopilot at every FDM step with the step's demand — as the lockstep
  :class:`~sim.jsbsim.vehicle.JsbsimVehicle` does with its control period.
* **Speed.**  The demand is EAS (ArduPlane's airspeed, what VFR_HUD reports); the speed
  hold runs in *true* airspeed, as in lockstep: TAS_c = EAS_c · EAS2TAS, EAS2TAS = vt / ve
  of the FDM's atmosphere where the aircraft is (≈ 1.08 at 1600 m AMSL), clipped to the
  aircraft's hold range.  ``--initial SPEED`` is the true airspeed the aircraft is trimmed
  at (= ground speed in still air), as a lockstep JSBSim vehicle's initial speed is.
* **State.**  What is returned is the FDM's: position in the local frame (tangent-plane
  NED about home, altitude above home), heading = course over ground, roll, roll rate p,
  turn rate = course rate over the last FDM step, climb rate, EAS; the ground speed (and
  the reported speed) is the FDM's over the ground.
* **Starts.**  ``initial`` only records where to start; the FDM is air-started and trimmed
  (JSBSim's full trim, wings level) at the first ``step`` from a state this airframe did not
  return — the initial state, the end of the emulator's kinematic take-off roll (at no less
  than :data:`AIR_START_MIN_ALT_M` above home: JSBSim cannot trim with its gear on the
  ground), a reset.  :meth:`check_start` trims once up front (the CLI refuses an
  untrimmable ``--initial`` before it listens).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING

from sim.jsbsim.aircraft import defaults_for
from sim.jsbsim.autopilot import AirframeLimits, AutopilotGains
from sim.jsbsim.bank_hold import BankHoldLaw
from sim.jsbsim.fdm import CALM, FT_M, JsbsimAircraft, Wind
from sim.jsbsim.vehicle import MIN_FDM_RATE_HZ, fdm_steps
from sim.sitl.plant import PlaneDemand, PlaneState
from uavform.errors import InvalidValueError
from uavform.types import GeoPoint, VehicleLimits, VehicleState, wrap_pi

if TYPE_CHECKING:
    from sim.sitl.config import SitlConfig

#: the lowest air start (m above home): JSBSim's trim fails with the gear on the ground
AIR_START_MIN_ALT_M = 5.0
DEFAULT_AIRCRAFT = "J3Cub"


def isa_eas2tas(alt_amsl_m: float) -> float:
    """√(ρ₀/ρ) of the ISA troposphere (before the FDM has an atmosphere to ask)."""
    sigma = (1.0 - 2.25577e-5 * min(max(alt_amsl_m, -500.0), 11000.0)) ** 4.25588
    return 1.0 / math.sqrt(sigma)


class JsbsimAirframe:
    """The SITL plane's airframe: a JSBSim aircraft under :class:`BankHoldLaw` (module
    doc).  Not pure like :class:`~sim.sitl.plant.PlaneAirframe`: the FDM is the state; a
    :class:`PlaneState` is its sample, and one that is not the last sample restarts it."""

    delay_steps = 0  # no modelled dead time: the FDM and the autopilot are the response

    def __init__(
        self,
        aircraft: str,
        limits: VehicleLimits,
        dt_s: float,
        home: GeoPoint,
        *,
        wind: Wind = CALM,
        gains: AutopilotGains | None = None,
        airframe_limits: AirframeLimits | None = None,
        min_fdm_rate_hz: float = MIN_FDM_RATE_HZ,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise InvalidValueError("dt_s", dt_s, "a finite number > 0")
        d = defaults_for(aircraft)
        air = airframe_limits or d.limits
        self.aircraft = aircraft
        self.stall_speed_mps = d.stall_speed_mps
        self.gains = gains or d.gains
        self.limits = limits
        # the hold limits never exceed what the aircraft's autopilot flies (as in lockstep)
        self.airframe_limits = air.within(limits)
        self.dt_s = dt_s
        self.steps = fdm_steps(dt_s, min_fdm_rate_hz)
        self.fdm_dt_s = dt_s / self.steps
        self.home = home
        self.wind = wind
        self.air = self._load()
        self.law: BankHoldLaw | None = None
        self._raw: tuple[float, ...] = ()
        self._eas2tas = isa_eas2tas(home.alt_amsl_m)
        #: the state last returned (its FDM is current) and its ground speed
        self._last: PlaneState | None = None
        self._last_gs = 0.0
        #: the state ``initial`` made and the true airspeed to trim it at
        self._pending: tuple[PlaneState, float] | None = None
        self.crashed = False
        self.starts = 0  # FDM (re)initialisations: air starts and trims

    # -- the PlaneAirframe interface ----------------------------------------------------
    @property
    def eas2tas(self) -> float:
        """TAS / EAS where the aircraft is (the ISA value before the first start)."""
        return self._eas2tas

    @property
    def hold_floor_mps(self) -> float:
        """The lowest true airspeed the speed hold flies."""
        return self.airframe_limits.min_airspeed_mps

    def initial(
        self, north_m: float, east_m: float, alt_m: float, heading_rad: float, speed_mps: float
    ) -> PlaneState:
        """Trimmed, wings-level flight at true airspeed ``speed_mps`` there (module doc:
        the FDM is started at the first step from this state)."""
        r = isa_eas2tas(self.home.alt_amsl_m + alt_m)
        eas = speed_mps / r
        s = PlaneState(north_m, east_m, alt_m, wrap_pi(heading_rad), eas, eas,
                       0.0, 0.0, 0.0, 0.0, alt_m)  # fmt: skip
        self._pending = (s, speed_mps)
        return s

    def check_start(
        self, north_m: float, east_m: float, alt_m: float, heading_rad: float, speed_mps: float
    ) -> None:
        """Trim there now (:class:`~sim.jsbsim.fdm.TrimError`, an InvalidValueError naming
        ``initial.*``, if the aircraft cannot fly it); the next step restarts anyway."""
        if speed_mps < self.hold_floor_mps:
            raise InvalidValueError(
                "initial.speed_mps",
                speed_mps,
                f">= the {self.aircraft}'s lowest hold speed {self.hold_floor_mps:g} m/s "
                f"(true airspeed; stall {self.stall_speed_mps:g} m/s)",
            )
        self._start(north_m, east_m, alt_m, heading_rad, speed_mps)
        self._last = None

    def ground_speed_mps(self, s: PlaneState) -> float:
        if s is self._last:
            return self._last_gs
        if self._pending is not None and s is self._pending[0]:
            return self._pending[1]
        return self._eas2tas * s.eas_mps

    def vehicle_state(self, s: PlaneState, t_s: float) -> VehicleState:
        """The state in the project's terms (speed = ground speed, heading = course)."""
        return VehicleState(
            t_s, s.north_m, s.east_m, s.alt_m, s.heading_rad, self.ground_speed_mps(s),
            s.turn_rate_rad_s, s.climb_rate_mps, s.speed_rate_mps2, s.turn_accel_rad_s2,
        )  # fmt: skip

    def attitude(self, s: PlaneState) -> tuple[float, float, float, float, float, float] | None:
        """(roll, pitch, yaw, p, q, r) of the FDM — what an AHRS reports — for the state
        last returned (None for any other: the emulator then derives it from the state)."""
        if s is not self._last or not self._raw:
            return None
        r = self._raw
        return r[8], r[9], wrap_pi(r[10]), r[11], r[12], r[13]

    def step(self, s: PlaneState, d: PlaneDemand) -> PlaneState:
        """Advance by ``dt_s`` under demand ``d`` (a state not returned here restarts the
        FDM there first)."""
        if s is not self._last or self.law is None:
            self._start(s.north_m, s.east_m, s.alt_m, s.heading_rad, self.ground_speed_mps(s))
            self._pending = None
        air, law = self.air, self.law
        assert law is not None
        eas_c = min(max(d.eas_mps, self.limits.min_speed_mps), self.limits.max_speed_mps)
        tas_c = eas_c * self._eas2tas
        h_home = self.home.alt_amsl_m
        dt = self.fdm_dt_s
        raw = prev = self._raw
        for _ in range(self.steps):
            surf = law.step(dt, air.airframe_sample(raw, h_home), d.roll_rad, tas_c, d.alt_m)
            air.command(surf)
            air.run()
            prev, raw = raw, air.raw()
        self._raw = raw
        ve = self._ve() * FT_M
        if ve > 1.0:
            self._eas2tas = raw[0] * FT_M / ve
        n, e, alt, vn, v_e, vd = air.local(raw)
        gs = math.hypot(vn, v_e)
        course_rate = wrap_pi(math.atan2(raw[2], raw[1]) - math.atan2(prev[2], prev[1])) / dt
        if raw[7] <= 0.0:  # h_agl: on the ground
            self.crashed = True
        st = PlaneState(
            n, e, alt, math.atan2(v_e, vn), ve, eas_c,
            raw[8], raw[11], course_rate, -vd,
            law.alt_ref_m if law.alt_ref_m is not None else alt, (),
            (gs - self._last_gs) / self.dt_s, (course_rate - s.turn_rate_rad_s) / self.dt_s,
        )  # fmt: skip
        self._last, self._last_gs = st, gs
        return st

    # -- starts ---------------------------------------------------------------------------
    def _load(self) -> JsbsimAircraft:
        air = JsbsimAircraft(self.aircraft, self.fdm_dt_s, self.home, self.wind)
        pm = air.fdm.get_property_manager()
        self._ve = pm.get_node("velocities/ve-fps", False).get_double_value
        return air

    def _start(
        self, north_m: float, east_m: float, alt_m: float, heading_rad: float, tas_mps: float
    ) -> None:
        """Air-start and trim the FDM there, the autopilot at the trim.  A fresh FDM each
        time (≈ 6 ms): JSBSim's trim starts from the engine and integrator states it finds,
        so a re-used one would trim (slightly) differently after different histories, and a
        reset would not be the same start."""
        if self.starts:
            self.air = self._load()
        alt = max(alt_m, AIR_START_MIN_ALT_M)
        tas = max(tas_mps, self.hold_floor_mps)
        trim = self.air.initialise(north_m, east_m, alt, heading_rad, tas)
        law = BankHoldLaw(
            self.gains, self.airframe_limits, trim.throttle, trim.pitch_rad, trim.elevator
        )
        law.reset(alt)
        self.law = law
        self._raw = self.air.raw()
        ve = self._ve() * FT_M
        if ve > 1.0:
            self._eas2tas = self._raw[0] * FT_M / ve
        self._last_gs = math.hypot(self._raw[1], self._raw[2]) * FT_M
        self.crashed = False
        self.starts += 1


@contextlib.contextmanager
def _native_output_silenced() -> Iterator[None]:
    """JSBSim's C++ banner (once a process, on stderr) and trim chatter (stdout) muted:
    the CLI's one-line errors stay one line.  Only before any other thread writes."""
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = (os.dup(1), os.dup(2))
    except OSError:  # no file descriptors 1, 2 (an embedded interpreter)
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    try:
        yield
    finally:
        for fd, old in zip((1, 2), saved, strict=True):
            os.dup2(old, fd)
            os.close(old)
        os.close(null)


def check_start(cfg: SitlConfig) -> None:
    """Load the aircraft of ``cfg`` and trim it at ``cfg.initial`` (an InvalidValueError
    naming ``initial.*`` if it cannot fly it there), JSBSim's own output muted."""
    init = cfg.initial
    if init is None:
        return
    with _native_output_silenced():
        air = JsbsimAirframe(cfg.aircraft, cfg.effective_limits, cfg.physics_dt_s, cfg.home)
        air.check_start(init.north_m, init.east_m, init.alt_m, init.heading_rad, init.speed_mps)


__all__ = [
    "AIR_START_MIN_ALT_M",
    "DEFAULT_AIRCRAFT",
    "JsbsimAirframe",
    "check_start",
    "isa_eas2tas",
]
