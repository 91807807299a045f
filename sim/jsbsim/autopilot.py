"""Our holding-mode autopilot on an airframe's control surfaces (the lower layer of Ch. 4).

It turns a :class:`~uavform.types.HoldCommand` — airspeed, turn rate, altitude — into
aileron, elevator, rudder and throttle, the way a small-UAV autopilot does:

* **turn-rate hold** as a coordinated turn: bank φ_c = atan(ω_c·V/g) plus a PI trim on the
  turn-rate error, clipped to the bank limit; ailerons close a PID on bank (roll-rate
  damping), the rudder drives the sideslip to zero (turn coordination);
* **altitude hold**: the altitude reference slews toward h_c within the climb/sink limits
  (the same governor as the first-order model of (4.3)); altitude error → climb-rate
  demand → flight-path angle → pitch (PI, turn lift compensation) → elevator (PID on pitch);
* **speed hold**: throttle PI on the total-energy rate error — the airspeed error plus the
  climb-rate deficit weighted g/V — with a climb feed-forward (the pitch coupling: a climb
  costs power, a sinking aircraft needs power even at its speed target); the speed floor
  rises with the bank (√n, the turn's load factor), and below the floor the climb demand
  is cut so the energy goes to speed first (stall protection).

Every integrator stops while its output is saturated in the direction of the error
(conditional integration: anti-wind-up).  Pure computation: :meth:`HoldAutopilotLaw.step`
takes a sample and returns surfaces; the law's own memory (integrators, altitude
reference) is its only state, cleared by :meth:`reset`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

from uavform.errors import InvalidValueError
from uavform.types import HoldCommand, VehicleLimits, require_finite

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class AutopilotGains:
    """Loop gains of the holding-mode autopilot (SI, radians).  The defaults are tuned on
    JSBSim's J3Cub at 20-35 m/s (bank loop ≈ 1 s, speed steps settle in 4-16 s, altitude
    steps of 15 m in 7-9 s); :mod:`sim.jsbsim.aircraft` holds per-airframe values."""

    # turn-rate → bank
    turn_p_rad_per_rad_s: float = 0.3
    turn_i_rad_per_rad: float = 0.3
    # bank → aileron
    bank_p_per_rad: float = 4.0
    bank_i_per_rad_s: float = 0.5
    roll_rate_d_per_rad_s: float = 0.1
    # sideslip → rudder (coordination) and yaw-rate damping
    sideslip_p_per_rad: float = 2.0
    sideslip_i_per_rad_s: float = 0.0
    yaw_damper_per_rad_s: float = 1.5
    # altitude → climb rate
    alt_p_per_s: float = 0.5
    # climb rate → pitch
    climb_p_rad_per_mps: float = 0.08
    climb_i_rad_per_m: float = 0.03
    # pitch → elevator
    pitch_p_per_rad: float = 3.0
    pitch_rate_d_per_rad_s: float = 0.6
    pitch_i_per_rad_s: float = 1.0
    # airspeed → throttle
    speed_p_per_mps: float = 0.4
    speed_i_per_m: float = 0.05
    climb_throttle_ff_per_mps: float = 0.03
    # extra pitch per unit of (1/cos φ − 1): the lift a banked turn needs
    turn_pitch_ff_rad: float = 0.1
    #: below the lowest hold speed the climb demand is at most −this × the shortfall, and
    #: the pitch at most the trimmed pitch − the other × the shortfall (air referenced: a
    #: downdraught the aircraft cannot outclimb does not hold its nose up)
    stall_descent_per_s: float = 0.5
    stall_pitch_rad_per_mps: float = 0.05
    #: speed priority: while the throttle is saturated (full with the speed short of its
    #: target, idle with it over) and the speed error exceeds the deadband, the climb demand
    #: moves by this much per m/s of the excess — the pitch trades height for speed (gusts,
    #: updraughts and downdraughts the throttle cannot answer; 0: height first)
    speed_priority_per_s: float = 4.0
    speed_priority_deadband_mps: float = 3.0

    def __post_init__(self) -> None:
        require_finite(self)
        for name in self.__slots__:
            if getattr(self, name) < 0.0:
                raise InvalidValueError(name, getattr(self, name), ">= 0")


@dataclass(frozen=True, slots=True)
class AirframeLimits:
    """What the autopilot never asks of the airframe."""

    bank_limit_rad: float = math.radians(30.0)
    min_airspeed_mps: float = 20.0  # the lowest speed hold (≥ 1.2 × stall)
    max_airspeed_mps: float = 35.0
    max_climb_rate_mps: float = 3.0
    max_sink_rate_mps: float = 3.0
    max_pitch_rad: float = math.radians(15.0)
    #: the bank command slews at most this fast (no overshoot past the limit on reversals)
    bank_slew_rad_s: float = math.radians(25.0)
    min_pitch_rad: float = math.radians(-15.0)
    min_throttle: float = 0.0
    max_throttle: float = 1.0

    def __post_init__(self) -> None:
        require_finite(self)
        if not 0.0 < self.bank_limit_rad < math.radians(70.0):
            raise InvalidValueError("bank_limit_rad", self.bank_limit_rad, "within (0, 70°)")
        if not 0.0 < self.min_airspeed_mps < self.max_airspeed_mps:
            raise InvalidValueError(
                "max_airspeed_mps", self.max_airspeed_mps, "> min_airspeed_mps > 0"
            )
        for name in ("max_climb_rate_mps", "max_sink_rate_mps", "max_pitch_rad", "bank_slew_rad_s"):
            if not getattr(self, name) > 0.0:
                raise InvalidValueError(name, getattr(self, name), "> 0")
        if not self.min_pitch_rad < 0.0:
            raise InvalidValueError("min_pitch_rad", self.min_pitch_rad, "< 0")
        if not 0.0 <= self.min_throttle < self.max_throttle <= 1.0:
            raise InvalidValueError("max_throttle", self.max_throttle, "in (min_throttle, 1]")

    def within(self, hold: VehicleLimits) -> AirframeLimits:
        """These limits narrowed to a vehicle's hold limits (speed range, climb, sink): the
        hold limits never exceed what the airframe's autopilot will fly."""
        return replace(
            self,
            min_airspeed_mps=max(self.min_airspeed_mps, hold.min_speed_mps),
            max_airspeed_mps=min(self.max_airspeed_mps, hold.max_speed_mps),
            max_climb_rate_mps=min(self.max_climb_rate_mps, hold.max_climb_rate_mps),
            max_sink_rate_mps=min(self.max_sink_rate_mps, hold.max_sink_rate_mps),
        )

    def max_turn_rate_rad_s(self, airspeed_mps: float) -> float:
        """The bank-limited turn rate g·tan φ_max / V."""
        return GRAVITY_MPS2 * math.tan(self.bank_limit_rad) / max(airspeed_mps, 1.0)


class AirframeSample(NamedTuple):
    """What the autopilot's sensors give it (body rates p, q, r; Euler angles; air data).
    A named tuple: one is built at every FDM step (immutable, and cheap to build)."""

    airspeed_mps: float
    alt_m: float
    climb_rate_mps: float
    roll_rad: float
    pitch_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    heading_rate_rad_s: float  # ψ̇ = (q sin φ + r cos φ) / cos θ
    sideslip_rad: float
    #: GNSS: horizontal ground speed and course rate (None: air-referenced holds only)
    ground_speed_mps: float | None = None
    course_rate_rad_s: float | None = None


class Surfaces(NamedTuple):
    """Normalised surface and throttle commands (JSBSim's fcs/*-cmd-norm conventions:
    aileron +1 rolls right, elevator −1 pitches up, rudder +1 yaws left).  A named tuple:
    one is built at every FDM step."""

    aileron: float
    elevator: float
    rudder: float
    throttle: float
    #: diagnostics: the demands the surfaces serve
    bank_cmd_rad: float = 0.0
    pitch_cmd_rad: float = 0.0
    climb_cmd_mps: float = 0.0


class Demands(NamedTuple):
    """What the outer loops ask of the inner ones (one control or FDM period)."""

    bank_rad: float  # clipped to the bank limit, not yet slewed
    pitch_rad: float
    throttle: float
    turn_rate_rad_s: float  # the clipped turn-rate command (the rudder's yaw-rate reference)
    climb_mps: float


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class HoldAutopilotLaw:
    """Speed, turn-rate and altitude hold on surfaces (module doc).  ``trim`` is the
    trimmed throttle, pitch and elevator the integrators start from (bumpless)."""

    __slots__ = (
        "_alt_ref",
        "_bank",
        "_i_bank",
        "_i_climb",
        "_i_pitch",
        "_i_slip",
        "_i_speed",
        "_i_turn",
        "_thr_at",
        "_trim",
        "gains",
        "ground_referenced",
        "limits",
    )

    def __init__(
        self,
        gains: AutopilotGains,
        limits: AirframeLimits,
        trim_throttle: float,
        trim_pitch_rad: float,
        trim_elevator: float,
        ground_referenced: bool = False,
    ) -> None:
        self.gains = gains
        self.limits = limits
        self.ground_referenced = ground_referenced
        self._trim = (trim_throttle, trim_pitch_rad, trim_elevator)
        self.reset(None)

    def reset(self, alt_m: float | None) -> None:
        """Clear the memory: integrators at trim, altitude reference at ``alt_m``."""
        thr, pitch, _ = self._trim
        self._i_turn = 0.0
        self._i_bank = 0.0
        self._i_slip = 0.0
        self._i_pitch = 0.0
        self._i_climb = pitch  # the pitch of level flight at trim
        self._i_speed = thr
        self._alt_ref = alt_m
        self._thr_at = 0  # +1 / −1: the throttle was at full / idle at the last update
        self._bank: float | None = None

    @property
    def alt_ref_m(self) -> float | None:
        return self._alt_ref

    def step(self, dt_s: float, s: AirframeSample, cmd: HoldCommand) -> Surfaces:
        """One autopilot update over ``dt_s`` (the FDM period): :meth:`outer`, then
        :meth:`inner`, both at this rate."""
        return self.inner(dt_s, s, self.outer(dt_s, s, cmd))

    def outer(self, dt_s: float, s: AirframeSample, cmd: HoldCommand) -> Demands:
        """The outer loops over ``dt_s`` (the FDM period, or the control period when the
        inner loops run faster): altitude governor → climb rate → pitch demand, throttle on
        the energy-rate error, turn rate → bank demand (before the slew)."""
        # (the limits, gains and sample fields read once into locals and the clips written
        # out: this runs every control period of every aircraft — the same arithmetic)
        g, lim = self.gains, self.limits
        v_min, v_max = lim.min_airspeed_mps, lim.max_airspeed_mps
        sink, climb = lim.max_sink_rate_mps, lim.max_climb_rate_mps
        roll = s.roll_rad
        v = max(s.airspeed_mps, 1.0)
        gs = s.ground_speed_mps
        ground = self.ground_referenced and gs is not None
        # ground referenced: the speed command is a ground speed, flown as the airspeed
        # that gives it with the wind of now (V_air − V_ground along the track)
        v_g = max(gs, 1.0) if ground else v  # type: ignore[arg-type]
        want = cmd.speed_mps + (v - v_g) if ground else cmd.speed_mps
        # --- speed target: never below the stall margin, which a bank raises by √n
        # (n = 1/cos φ: the load factor of a level turn)
        cos_phi = max(math.cos(roll), 0.5)
        floor = v_min / math.sqrt(cos_phi)
        lo = min(floor, v_max)
        v_c = lo if want < lo else v_max if want > v_max else want
        # --- altitude governor → climb-rate demand
        alt_ref = self._alt_ref
        if alt_ref is None:
            alt_ref = s.alt_m
        d_alt, lo, hi = cmd.alt_m - alt_ref, -sink * dt_s, climb * dt_s
        step = lo if d_alt < lo else hi if d_alt > hi else d_alt
        self._alt_ref = alt_ref = alt_ref + step
        ref_rate = step / dt_s
        climb_c = g.alt_p_per_s * (alt_ref - s.alt_m) + ref_rate
        climb_c = -sink if climb_c < -sink else climb if climb_c > climb else climb_c
        # speed priority while the throttle cannot close the speed error
        excess = abs(v_c - v) - g.speed_priority_deadband_mps
        thr_at = self._thr_at
        if thr_at and (v_c - v) * thr_at > 0.0 and excess > 0.0:
            climb_c = climb_c - g.speed_priority_per_s * excess * thr_at
            climb_c = -sink if climb_c < -sink else climb if climb_c > climb else climb_c
        # stall protection: below the (unbanked) speed floor, trade height for speed, past
        # the sink limit if need be (a downdraught the aircraft cannot outclimb)
        if v < v_min:
            climb_c = min(climb_c, -g.stall_descent_per_s * (v_min - v))
        # --- climb rate → pitch (PI), lift compensation in a bank
        e_climb = climb_c - s.climb_rate_mps
        r = climb_c / v
        gamma_c = math.asin(-0.5 if r < -0.5 else 0.5 if r > 0.5 else r)
        lift_ff = g.turn_pitch_ff_rad * (1.0 / cos_phi - 1.0)
        i_climb = self._i_climb
        pitch_c = gamma_c + i_climb + g.climb_p_rad_per_mps * e_climb + lift_ff
        pitch_lo, pitch_hi = lim.min_pitch_rad, lim.max_pitch_rad
        if v < v_min:
            shortfall = v_min - v
            pitch_hi = min(pitch_hi, self._trim[1] - g.stall_pitch_rad_per_mps * shortfall)
        pitch_sat = pitch_lo if pitch_c < pitch_lo else pitch_hi if pitch_c > pitch_hi else pitch_c
        if pitch_sat == pitch_c or (pitch_c > pitch_sat) != (e_climb > 0.0):
            i_climb = i_climb + g.climb_i_rad_per_m * e_climb * dt_s
            lo, hi = lim.min_pitch_rad, lim.max_pitch_rad
            self._i_climb = lo if i_climb < lo else hi if i_climb > hi else i_climb
        # --- throttle on the specific total-energy rate error (TECS-like): the speed error
        # plus the climb-rate deficit weighted g/V, so a sinking aircraft adds power even
        # when it is at or above its speed target (PI + climb feed-forward)
        e_v = (v_c - v) + (GRAVITY_MPS2 / v) * e_climb
        thr = self._i_speed + g.speed_p_per_mps * e_v + g.climb_throttle_ff_per_mps * climb_c
        lo, hi = lim.min_throttle, lim.max_throttle
        thr_sat = lo if thr < lo else hi if thr > hi else thr
        if thr_sat == thr or (thr > thr_sat) != (e_v > 0.0):
            self._i_speed += g.speed_i_per_m * e_v * dt_s
        self._thr_at = 1 if thr > hi else -1 if thr < lo else 0
        # --- turn rate → bank (coordinated-turn feed-forward + PI)
        # (ground referenced: the course rate, whose coordinated-turn bank is atan(χ̇·V_g/g))
        bank_lim = lim.bank_limit_rad
        w_max = GRAVITY_MPS2 * math.tan(bank_lim) / v_g
        w_c = cmd.turn_rate_rad_s
        w_c = -w_max if w_c < -w_max else w_max if w_c > w_max else w_c
        # P on the heading rate (smooth), I on the course rate when ground referenced (it
        # trims out what the wind does to the turn, slowly: GNSS rates are noisy)
        e_w = w_c - s.heading_rate_rad_s
        e_i = w_c - s.course_rate_rad_s if ground else e_w  # type: ignore[operator]
        i_turn = self._i_turn
        bank = math.atan(w_c * v_g / GRAVITY_MPS2) + g.turn_p_rad_per_rad_s * e_w + i_turn
        bank_sat = -bank_lim if bank < -bank_lim else bank_lim if bank > bank_lim else bank
        if bank_sat == bank or (bank > bank_sat) != (e_i > 0.0):
            i_turn = i_turn + g.turn_i_rad_per_rad * e_i * dt_s
            self._i_turn = -0.2 if i_turn < -0.2 else 0.2 if i_turn > 0.2 else i_turn
        return Demands(bank_sat, pitch_sat, thr_sat, w_c, climb_c)

    def inner(self, dt_s: float, s: AirframeSample, d: Demands) -> Surfaces:
        """The inner loops over ``dt_s`` (the FDM period): the bank demand slewed, bank →
        aileron (PID), pitch → elevator (PID), sideslip and yaw rate → rudder.  The JSBSim
        system ``uavform_autopilot.xml`` is the same law evaluated inside the FDM."""
        g, lim = self.gains, self.limits
        # --- pitch → elevator (PID; elevator −1 = nose up)
        e_pitch = d.pitch_rad - s.pitch_rad
        elev = self._trim[2] - (
            g.pitch_p_per_rad * e_pitch
            - g.pitch_rate_d_per_rad_s * s.pitch_rate_rad_s
            + self._i_pitch
        )
        elevator = _clip(elev, -1.0, 1.0)
        if elevator == elev:
            self._i_pitch = _clip(self._i_pitch + g.pitch_i_per_rad_s * e_pitch * dt_s, -0.5, 0.5)
        # --- the bank demand slews at most bank_slew_rad_s
        slew = lim.bank_slew_rad_s * dt_s
        prev = s.roll_rad if self._bank is None else self._bank
        bank = _clip(d.bank_rad, prev - slew, prev + slew)
        self._bank = bank
        # --- bank → aileron (PID, roll-rate damping)
        e_phi = bank - s.roll_rad
        ail = g.bank_p_per_rad * e_phi + self._i_bank - g.roll_rate_d_per_rad_s * s.roll_rate_rad_s
        aileron = _clip(ail, -1.0, 1.0)
        # the bank integrator trims small errors only (not the transient of a reversal)
        if abs(e_phi) < 0.1 and (aileron == ail or (ail > aileron) != (e_phi > 0.0)):
            self._i_bank = _clip(self._i_bank + g.bank_i_per_rad_s * e_phi * dt_s, -0.3, 0.3)
        # --- sideslip → rudder (β > 0: nose left of the airflow, rudder −: yaw right)
        r_ref = d.turn_rate_rad_s * math.cos(s.roll_rad)
        rud = g.yaw_damper_per_rad_s * (s.yaw_rate_rad_s - r_ref) - (
            g.sideslip_p_per_rad * s.sideslip_rad + self._i_slip
        )
        rudder = _clip(rud, -1.0, 1.0)
        if rudder == rud:
            self._i_slip = _clip(self._i_slip + g.sideslip_i_per_rad_s * s.sideslip_rad * dt_s,
                                 -0.5, 0.5)  # fmt: skip
        return Surfaces(aileron, elevator, rudder, d.throttle, bank, d.pitch_rad, d.climb_mps)
