"""Settings of a SITL vehicle: where it is, which firmware it emulates, how it responds."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from bridges.mavlink.vocabulary import CopterMode, PlaneMode, RoverMode  # noqa: F401 - re-exported
from sim.vehicle import InitialState
from uavform.errors import InvalidValueError
from uavform.models import HoldingParams
from uavform.types import GeoPoint, VehicleLimits, require_finite


class Firmware(Enum):
    """Which autopilot's MAVLink semantics a SITL vehicle emulates."""

    ARDUPLANE = "arduplane"
    ARDUROVER = "ardurover"
    ARDUCOPTER = "arducopter"


@dataclass(frozen=True, slots=True)
class PlantParams:
    """ArduPlane-like response, defaults = the values measured on ArduPlane SITL
    (docs: ARCHITECTURE.md, "What a real ArduPlane does").

    Roll: demand → ``dead_time_s`` → 2nd-order mode (damped frequency ``roll_freq_hz``,
    damping ``roll_damping``: overshoot exp(-πζ/√(1-ζ²)) ≈ 18 % at 0.48); turn rate
    ω = ``turn_gain`` · g·tan φ / V.  Airspeed: the demand (EAS) is rate-limited at
    +``speed_rate_up_mps2`` / −``speed_rate_down_mps2`` at ``speed_rate_ref_mps`` (TECS, with
    AP_TECS's airspeed dependence about it), followed by a short lag;
    true airspeed = ``eas2tas`` · EAS.
    """

    dead_time_s: float = 0.23
    roll_freq_hz: float = 0.8
    roll_damping: float = 0.48
    #: the roll rate the roll loop reaches at most (RLL2SRV_RMAX 90°/s caps its demand;
    #: measured on ArduPlane SITL: 0.85 rad/s on a 15° step, 1.16-1.45 rad/s on 28°)
    roll_rate_max_rad_s: float = 1.3
    turn_gain: float = 0.75
    #: the nose's skid off the course, β = χ − ψ (ATTITUDE's yaw is ψ): steady
    #: ``skid_per_turn_rate_s`` · ω, a yaw mode (``yaw_freq_hz``, ``yaw_damping``) driven by
    #: the roll rate (``adverse_yaw_s`` · p, the nose first swings out of the turn), and a
    #: side force turning the path by ``side_force_per_s`` · (β_ss − β) (measured on
    #: ArduPlane SITL, plane.parm, 20 m/s: β = +0.027 rad at 0.093 rad/s; after a 15° roll-in
    #: β dips to −0.017, rings to +0.043 at 0.9 s, the course rate overshoots by 40 %; this
    #: model: −0.014, +0.042, 55 %).
    #: Zero ``skid_per_turn_rate_s``, ``adverse_yaw_s``: a nose on the course.
    skid_per_turn_rate_s: float = 0.28
    adverse_yaw_s: float = 0.03
    yaw_freq_hz: float = 1.1
    yaw_damping: float = 0.4
    side_force_per_s: float = 1.6
    #: Airspeed (TECS): the demand slews at these rates (on EAS), then passes TECS's
    #: energy exchange, fitted to real ArduPlane SITL's speed steps (plane.parm, 17-23 m/s,
    #: the 6 steps of an identification run; docs/flight.md "The emulated speed channel"):
    #: EAS = (k s²/ω² + 1) / ((τ s + 1)(s²/ω² + 2ζ s/ω + 1)) · demand, τ =
    #: ``speed_lag_s``, ω = ``speed_mode_freq_rad_s``, ζ = ``speed_mode_damping``, k =
    #: ``speed_mode_zero_gain`` — a fast rise past most of the step, a dip as the pitch
    #: loop trades the energy back, a slow tail (RMS 0.25 m/s to the real traces; the rate
    #: limit and lag alone: 0.64-0.72).  ``speed_mode_freq_rad_s`` 0: no mode (the lag only).
    speed_rate_up_mps2: float = 1.28
    speed_rate_down_mps2: float = 0.77
    #: the EAS those two rates hold at; about it they follow AP_TECS's airspeed dependence
    #: (:func:`uavform.tecs.tecs_speed_rate_limits_mps2`: up ∝ 1/V; down constant to the
    #: cruise airspeed, then linear to ``tecs_sink_max_over_min`` · cruise / max times it at
    #: the maximum airspeed).  0: constant rates.
    speed_rate_ref_mps: float = 20.0
    tecs_sink_max_over_min: float = 2.5  # TECS_SINK_MAX / TECS_SINK_MIN (plane.parm: 5 / 2)
    speed_lag_s: float = 0.21
    speed_mode_freq_rad_s: float = 0.76
    speed_mode_damping: float = 0.5
    speed_mode_zero_gain: float = 2.2
    #: a lightly damped resonance ω_r²/(s² + 2ζ_r ω_r s + ω_r²) between the mode and the lag
    #: (TECS's pitch loop, seen only in a sine-dwell frequency response: on real ArduPlane
    #: SITL at ±0.2 m/s ω_r 4.68 rad/s, ζ_r 0.14, ×4.2-4.6 at 0.7 Hz; docs/flight.md).
    #: 0 (the default): none — with it the formation figures come no closer to the real
    #: firmware's, and the step identification cannot see it (``uavform sitl
    #: --speed-resonance 4.68,0.14`` turns it on).
    speed_resonance_freq_rad_s: float = 0.0
    speed_resonance_damping: float = 0.14
    eas2tas: float = 1.07
    roll_limit_rad: float = math.radians(45.0)  # LIM_ROLL_CD 4500
    heading_p: float = math.radians(50.0)  # GUIDED_P 5000 cd of bank per rad of error
    loiter_radius_m: float = 60.0  # WP_LOITER_RAD
    takeoff_alt_m: float = 50.0  # TKOFF_ALT, relative to home
    takeoff_dist_m: float = 200.0  # TKOFF_DIST: loiter point ahead of the launch point
    rtl_alt_m: float = 100.0  # ALT_HOLD_RTL
    launch_accel_mps2: float = 3.0
    #: AIRSPEED_CRUISE (plane.parm: 22), within the vehicle's limits: flown outside GUIDED,
    #: and the knee of TECS's deceleration limit (``speed_rate_ref_mps``); None: the middle
    #: of the limits
    cruise_airspeed_mps: float | None = 22.0

    def __post_init__(self) -> None:
        require_finite(self)
        for name in (
            "roll_freq_hz",
            "speed_rate_up_mps2",
            "speed_rate_down_mps2",
            "eas2tas",
            "roll_limit_rad",
            "heading_p",
            "loiter_radius_m",
            "takeoff_alt_m",
            "rtl_alt_m",
            "launch_accel_mps2",
            "turn_gain",
            "roll_rate_max_rad_s",
            "yaw_freq_hz",
        ):
            if not getattr(self, name) > 0.0:
                raise InvalidValueError(name, getattr(self, name), "> 0")
        for name in (
            "dead_time_s",
            "speed_lag_s",
            "takeoff_dist_m",
            "skid_per_turn_rate_s",
            "adverse_yaw_s",
            "side_force_per_s",
            "speed_mode_freq_rad_s",
            "speed_mode_zero_gain",
            "speed_rate_ref_mps",
            "speed_resonance_freq_rad_s",
        ):
            if getattr(self, name) < 0.0:
                raise InvalidValueError(name, getattr(self, name), ">= 0")
        if not 0.0 < self.roll_damping < 1.0:
            raise InvalidValueError("roll_damping", self.roll_damping, "within (0, 1)")
        if not 0.0 < self.speed_mode_damping < 1.0:
            raise InvalidValueError("speed_mode_damping", self.speed_mode_damping, "within (0, 1)")
        if not 0.0 < self.speed_resonance_damping < 1.0:
            raise InvalidValueError(
                "speed_resonance_damping", self.speed_resonance_damping, "within (0, 1)"
            )
        if not 0.0 < self.yaw_damping < 1.0:
            raise InvalidValueError("yaw_damping", self.yaw_damping, "within (0, 1)")
        if not self.tecs_sink_max_over_min >= 1.0:
            raise InvalidValueError(
                "tecs_sink_max_over_min",
                self.tecs_sink_max_over_min,
                ">= 1 (TECS_SINK_MAX ≥ TECS_SINK_MIN)",
            )
        if not self.roll_limit_rad < math.radians(80.0):
            raise InvalidValueError("roll_limit_rad", self.roll_limit_rad, "< 80° (1.396 rad)")

    @staticmethod
    def ideal() -> PlantParams:
        """No dead time, unit turn gain, EAS = TAS, no TECS rate limit (the holding model)."""
        return PlantParams(
            dead_time_s=0.0,
            turn_gain=1.0,
            speed_rate_up_mps2=1e6,
            speed_rate_down_mps2=1e6,
            speed_rate_ref_mps=0.0,
            speed_lag_s=0.0,
            speed_mode_freq_rad_s=0.0,
            speed_resonance_freq_rad_s=0.0,
            eas2tas=1.0,
            skid_per_turn_rate_s=0.0,
            adverse_yaw_s=0.0,
            side_force_per_s=0.0,
        )


MODELS = ("holding", "unicycle", "jsbsim")
#: the lowest ``--airborne`` start of a JSBSim plane, m above home (as in lockstep)
JSBSIM_MIN_AIR_START_ALT_M = 30.0
#: the JSBSim aircraft a ``model = "jsbsim"`` SITL plane flies when none is named
DEFAULT_JSBSIM_AIRCRAFT = "J3Cub"
#: the physics step of a JSBSim SITL plane (``uavform sitl --model jsbsim``): one FDM step
#: of 10 ms (100 Hz, as in lockstep), a whole divisor of the usual control periods
JSBSIM_PHYSICS_DT_S = 0.01


def jsbsim_aircraft_defaults(aircraft: str):
    """The catalogued defaults of a JSBSim aircraft (imported only when one is used:
    loading sim.jsbsim loads the JSBSim library)."""
    from sim.jsbsim.aircraft import defaults_for

    return defaults_for(aircraft)


@dataclass(frozen=True, slots=True)
class SitlConfig:
    """One SITL vehicle (see sim/sitl/API.md)."""

    model: str
    firmware: Firmware
    home: GeoPoint
    port: int
    sysid: int = 1
    compid: int = 1
    initial: InitialState | None = None
    limits: VehicleLimits | None = None
    params: HoldingParams | None = None
    realistic: bool = True
    speedup: float = 1.0
    signing_key: bytes | None = None
    tlog_path: str | None = None
    start_airborne_guided: bool = False
    plant: PlantParams | None = None
    prearm_s: float = 5.0
    stream_hz: float = 4.0
    telemetry_cap_hz: float = 25.0
    guided_timeout_s: float = 3.0
    physics_dt_s: float = 0.02
    #: model "jsbsim": the aircraft (an aircraft of sim.jsbsim.CATALOG)
    aircraft: str = DEFAULT_JSBSIM_AIRCRAFT

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise InvalidValueError("model", self.model, " | ".join(MODELS))
        if not isinstance(self.firmware, Firmware):
            raise InvalidValueError(
                "firmware", self.firmware, " | ".join(f.value for f in Firmware)
            )
        if self.model == "jsbsim":
            jsbsim_aircraft_defaults(self.aircraft)  # InvalidValueError naming "aircraft"
            if self.firmware is not Firmware.ARDUPLANE:
                raise InvalidValueError(
                    "firmware", self.firmware.value, "arduplane (a JSBSim aircraft is a plane)"
                )
        if not (isinstance(self.port, int) and 0 <= self.port <= 65535):
            raise InvalidValueError("port", self.port, "an integer in [0, 65535] (0 = any free)")
        for name in ("sysid", "compid"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 255):
                raise InvalidValueError(name, v, "an integer in [1, 255]")
        for name in ("speedup", "stream_hz", "telemetry_cap_hz", "guided_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise InvalidValueError(name, v, "a finite number > 0")
        if not (math.isfinite(self.prearm_s) and self.prearm_s >= 0.0):
            raise InvalidValueError("prearm_s", self.prearm_s, "a finite number >= 0")
        if not (math.isfinite(self.physics_dt_s) and 0.001 <= self.physics_dt_s <= 0.1):
            raise InvalidValueError("physics_dt_s", self.physics_dt_s, "within [0.001, 0.1] s")
        if self.stream_hz > self.telemetry_cap_hz:
            raise InvalidValueError(
                "stream_hz", self.stream_hz, f"<= telemetry_cap_hz ({self.telemetry_cap_hz})"
            )
        if self.signing_key is not None and (
            not isinstance(self.signing_key, bytes) or len(self.signing_key) != 32
        ):
            raise InvalidValueError("signing_key", "<redacted>", "exactly 32 bytes, or None")
        lim = self.effective_limits
        if self.firmware is Firmware.ARDUPLANE and self.model == "unicycle":
            raise InvalidValueError(
                "model", self.model, "holding (ArduPlane flies a holding model)"
            )
        if self.initial is not None and self.start_airborne_guided:
            v = self.initial.speed_mps
            if self.firmware is Firmware.ARDUPLANE and not (
                lim.min_speed_mps <= v <= lim.max_speed_mps
            ):
                raise InvalidValueError(
                    "initial.speed_mps",
                    v,
                    f"within the airspeed limits [{lim.min_speed_mps}, {lim.max_speed_mps}]",
                )
            if self.model == "jsbsim":
                self._check_jsbsim_start()

    def _check_jsbsim_start(self) -> None:
        """An air start the aircraft's autopilot holds (the trim is the CLI's check)."""
        init = self.initial
        assert init is not None
        d = jsbsim_aircraft_defaults(self.aircraft)
        floor = max(d.limits.min_airspeed_mps, self.effective_limits.min_speed_mps)
        if init.speed_mps < floor:
            raise InvalidValueError(
                "initial.speed_mps",
                init.speed_mps,
                f">= the {self.aircraft}'s lowest hold speed {floor:g} m/s "
                f"(true airspeed; stall {d.stall_speed_mps:g} m/s)",
            )
        if init.alt_m < JSBSIM_MIN_AIR_START_ALT_M:
            raise InvalidValueError(
                "initial.alt_m",
                init.alt_m,
                f">= {JSBSIM_MIN_AIR_START_ALT_M:g} m above home (a JSBSim air start)",
            )

    @property
    def effective_limits(self) -> VehicleLimits:
        if self.limits is not None:
            return self.limits
        if self.firmware is Firmware.ARDUCOPTER:
            # WPNAV_SPEED 10 m/s (flies backwards too), WPNAV_SPEED_UP 2.5, WPNAV_SPEED_DN 1.5,
            # yaw rate 90 °/s
            return VehicleLimits(
                min_speed_mps=-10.0,
                max_speed_mps=10.0,
                max_turn_rate_rad_s=math.radians(90.0),
                max_climb_rate_mps=2.5,
                max_sink_rate_mps=1.5,
            )
        if self.firmware is Firmware.ARDUROVER:
            return VehicleLimits(
                min_speed_mps=-2.0 if self.model == "unicycle" else 0.0,
                max_speed_mps=2.0,
                max_turn_rate_rad_s=math.radians(90.0),
            )
        if self.model == "jsbsim":
            # the aircraft's hold envelope; |ω| = its bank limit at its lowest hold speed
            air = jsbsim_aircraft_defaults(self.aircraft).limits
            return VehicleLimits(
                min_speed_mps=air.min_airspeed_mps,
                max_speed_mps=air.max_airspeed_mps,
                max_turn_rate_rad_s=air.max_turn_rate_rad_s(air.min_airspeed_mps),
                max_climb_rate_mps=air.max_climb_rate_mps,
                max_sink_rate_mps=air.max_sink_rate_mps,
            )
        return VehicleLimits()

    @property
    def effective_plant(self) -> PlantParams:
        if self.model == "jsbsim":
            # the firmware's settings (GUIDED_P, loiter, take-off, ...); LIM_ROLL = the
            # aircraft's bank limit; the response itself is JSBSim's
            from dataclasses import replace

            bank = jsbsim_aircraft_defaults(self.aircraft).limits.bank_limit_rad
            return replace(self.plant or PlantParams(), roll_limit_rad=bank)
        if self.plant is not None:
            return self.plant if self.realistic else _idealise(self.plant)
        return PlantParams() if self.realistic else PlantParams.ideal()

    @property
    def effective_params(self) -> HoldingParams:
        if self.params is not None:
            return self.params
        if self.model == "unicycle":
            return HoldingParams(0.0, 0.0, 0.0, 0.0)
        if self.firmware is Firmware.ARDUCOPTER:
            # a multicopter's velocity and yaw-rate loops: first order, 0.5 s / 0.2 s; its
            # altitude tracks the climb-rate governed reference (position controller)
            return HoldingParams(0.5, 0.2, 0.0, 0.0)
        return HoldingParams()


def _idealise(p: PlantParams) -> PlantParams:
    ideal = PlantParams.ideal()
    from dataclasses import replace

    return replace(
        p,
        dead_time_s=ideal.dead_time_s,
        turn_gain=ideal.turn_gain,
        speed_rate_up_mps2=ideal.speed_rate_up_mps2,
        speed_rate_down_mps2=ideal.speed_rate_down_mps2,
        speed_rate_ref_mps=ideal.speed_rate_ref_mps,
        speed_lag_s=ideal.speed_lag_s,
        speed_mode_freq_rad_s=ideal.speed_mode_freq_rad_s,
        speed_resonance_freq_rad_s=ideal.speed_resonance_freq_rad_s,
        eas2tas=ideal.eas2tas,
    )
