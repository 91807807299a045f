"""Airframe response of a SITL plane to its autopilot's demands, as pure step functions.

The firmware emulation (:mod:`sim.sitl.firmware`) turns MAVLink targets into a bank-angle
demand φ_d, an equivalent-airspeed demand and an altitude demand, exactly where ArduPlane
forms ``nav_roll_cd``, the TECS airspeed demand and the target altitude.  This module is
what happens after that, in two flavours:

* **realistic** (ArduPlane-like, :class:`~sim.sitl.config.PlantParams` defaults measured
  on ArduPlane SITL): φ_d passes a dead time, then a lightly damped 2nd-order roll mode φ̈
  = ω_n²(φ_d(t-T) - φ) - 2ζω_n φ̇; the turn rate is ω = K·g·tan φ / V_tas; the airspeed
  demand is rate-limited (+1.28 / −0.77 m/s² at 20 m/s, TECS, with AP_TECS's airspeed
  dependence: :mod:`uavform.tecs`), then followed through TECS's energy
  exchange (a short lag and a lightly damped ~0.12 Hz mode with a pair of zeros: a fast
  rise, a dip, a slow tail; fitted to real ArduPlane SITL), and V_tas = EAS2TAS · EAS. As
  on ArduPlane SITL the roll rate is capped (``roll_rate_max_rad_s``) and the airframe
  does not turn coordinated: the nose skids off the course by β (steady ∝ ω; a ~1 Hz yaw
  mode the roll rate excites), and β's transient turns the path too — ``heading_rad`` is
  the course, the nose ψ = heading − β is what ATTITUDE reports (sim/sitl/config.py
  PlantParams).
* **ideal** (``realistic=False``): the holding-mode model (4.3): ω̇ = (g·tan φ_d / V − ω)/τ_ω,
  V̇ = (V_c − V)/τ_v, with the bank angle reported as atan(V·ω/g).

Both use the altitude channel of (4.3) (second order, τ_ha, τ_hb) behind a climb/sink-rate
governor on the altitude reference, and the kinematics (4.2).  Everything is exact over a
step except the position integral (midpoint in heading).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from sim.sitl.config import PlantParams
from uavform.errors import InvalidValueError
from uavform.models import HoldingParams, altitude_transition
from uavform.tecs import tecs_speed_rate_limits_mps2
from uavform.types import VehicleLimits, VehicleState, require_finite, wrap_pi

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class PlaneState:
    """Airframe state.  ``eas_mps`` is equivalent airspeed; ground speed = eas2tas·EAS (no
    wind).  ``eas_demand_mps`` is the rate-limited (TECS) demand; ``roll_delay`` holds the
    bank demands still inside the dead time, oldest first."""

    north_m: float
    east_m: float
    alt_m: float
    heading_rad: float
    eas_mps: float
    eas_demand_mps: float
    roll_rad: float
    roll_rate_rad_s: float
    turn_rate_rad_s: float
    climb_rate_mps: float
    alt_ref_m: float
    roll_delay: tuple[float, ...] = ()
    speed_rate_mps2: float = 0.0
    turn_accel_rad_s2: float = 0.0
    skid_rad: float = 0.0  # β = χ − ψ: the nose (ATTITUDE's yaw) is heading_rad − β
    skid_rate_rad_s: float = 0.0
    #: the state of TECS's energy mode, driven by the demand's rate (0, 0 in trim)
    speed_mode: tuple[float, float] = (0.0, 0.0)
    #: the speed resonance's output, its rate and its last input (PlantParams.speed_resonance_*;
    #: () none)
    speed_res: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        require_finite(self)


@dataclass(frozen=True, slots=True)
class PlaneDemand:
    """What the autopilot's navigation layer asks of the airframe for one step."""

    roll_rad: float
    eas_mps: float
    alt_m: float

    def __post_init__(self) -> None:
        require_finite(self)


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ẋ = A x + B u over dt."""
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a
    m[:n, n] = b
    e = scipy.linalg.expm(m * dt)
    return e[:n, :n], e[:n, n]


def speed_mode_transition(
    plant: PlantParams, dt_s: float
) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float]] | None:
    """TECS's energy mode over one step (None: none).  The airspeed follows the
    rate-limited demand d through (k s²/ω² + 1)/((τ s + 1)(s²/ω² + 2ζ s/ω + 1)): the lag
    1/(τ s + 1) of d + h, where h = H(s)·d, H = ((k − 1) s² − 2ζω s)/(s² + 2ζω s + ω²)
    vanishes in trim.  H(s)/s driven by ḋ (constant over a step: d is linear in between),
    ẋ = [[0, 1], [−ω², −2ζω]] x + [0, 1] ḋ, h = −2ζω x₀ + (k − 1) x₁, exact over the step
    (zero-order hold on ḋ).  Returns (row 0 and row 1 of [Φ | Γ], the output row)."""
    w, z, k = plant.speed_mode_freq_rad_s, plant.speed_mode_damping, plant.speed_mode_zero_gain
    if w == 0.0:
        return None
    a = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
    phi, gam = _zoh(a, np.array([0.0, 1.0]), dt_s)
    return (
        (float(phi[0, 0]), float(phi[0, 1]), float(gam[0])),
        (float(phi[1, 0]), float(phi[1, 1]), float(gam[1])),
        (-2.0 * z * w, k - 1.0),
    )


def cruise_airspeed_mps(plant: PlantParams, limits: VehicleLimits) -> float:
    """AIRSPEED_CRUISE (``plant.cruise_airspeed_mps``) within the limits; None: their middle."""
    cruise = plant.cruise_airspeed_mps
    if cruise is None:
        return 0.5 * (limits.min_speed_mps + limits.max_speed_mps)
    return min(max(cruise, limits.min_speed_mps), limits.max_speed_mps)


class PlaneAirframe:
    """Pure step of the plane's response; holds only settings (see module doc)."""

    __slots__ = (
        "_alt",
        "_cruise_eas",
        "_delay_n",
        "_eas2tas",
        "_roll_g",
        "_roll_phi",
        "_speed_mode",
        "_speed_q",
        "_speed_res",
        "_turn_q",
        "_yaw_g",
        "_yaw_phi",
        "dt_s",
        "limits",
        "params",
        "plant",
        "realistic",
    )

    def __init__(
        self,
        plant: PlantParams,
        params: HoldingParams,
        limits: VehicleLimits,
        dt_s: float,
        realistic: bool,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise InvalidValueError("dt_s", dt_s, "a finite number > 0")
        self.plant = plant
        self.params = params
        self.limits = limits
        self.dt_s = dt_s
        self.realistic = realistic
        self._eas2tas = plant.eas2tas if realistic else 1.0
        self._delay_n = round(plant.dead_time_s / dt_s) if realistic else 0
        zeta = plant.roll_damping
        wn = 2.0 * math.pi * plant.roll_freq_hz / math.sqrt(1.0 - zeta * zeta)
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
        phi, gam = _zoh(a, np.array([0.0, wn * wn]), dt_s)
        self._roll_phi = tuple(map(tuple, phi.tolist()))
        self._roll_g = tuple(gam.tolist())
        zy = plant.yaw_damping
        wy = 2.0 * math.pi * plant.yaw_freq_hz / math.sqrt(1.0 - zy * zy)
        ay = np.array([[0.0, 1.0], [-wy * wy, -2.0 * zy * wy]])
        phi_y, gam_y = _zoh(ay, np.array([0.0, wy * wy]), dt_s)
        self._yaw_phi = tuple(map(tuple, phi_y.tolist()))
        self._yaw_g = tuple(gam_y.tolist())
        lag = plant.speed_lag_s if realistic else params.tau_speed_s
        self._speed_q = math.exp(-dt_s / lag) if lag > 0.0 else 0.0
        self._speed_mode = speed_mode_transition(plant, dt_s) if realistic else None
        wr, zr = plant.speed_resonance_freq_rad_s, plant.speed_resonance_damping
        self._speed_res = None
        if realistic and wr > 0.0:  # exact over a step for the input held at its mean
            ar = np.array([[0.0, 1.0], [-wr * wr, -2.0 * zr * wr]])
            phi_r, gam_r = _zoh(ar, np.array([0.0, wr * wr]), dt_s)
            self._speed_res = (tuple(map(tuple, phi_r.tolist())), tuple(gam_r.tolist()))
        self._turn_q = math.exp(-dt_s / params.tau_turn_s) if params.tau_turn_s > 0.0 else 0.0
        self._alt = altitude_transition(params, dt_s)  # (4.3), the one implementation
        self._cruise_eas = cruise_airspeed_mps(plant, limits)

    @property
    def eas2tas(self) -> float:
        return self._eas2tas

    @property
    def delay_steps(self) -> int:
        return self._delay_n

    def initial(
        self, north_m: float, east_m: float, alt_m: float, heading_rad: float, eas_mps: float
    ) -> PlaneState:
        """Trimmed, wings-level flight at ``eas_mps``."""
        return PlaneState(
            north_m,
            east_m,
            alt_m,
            wrap_pi(heading_rad),
            eas_mps,
            eas_mps,
            0.0,
            0.0,
            0.0,
            0.0,
            alt_m,
            (0.0,) * self._delay_n,
            speed_res=() if self._speed_res is None else (eas_mps, 0.0, eas_mps),
        )

    def step(self, s: PlaneState, d: PlaneDemand) -> PlaneState:
        """Advance ``s`` by ``dt_s`` under demand ``d``."""
        dt = self.dt_s
        p = self.plant
        lim = self.limits
        roll_cmd = min(max(d.roll_rad, -p.roll_limit_rad), p.roll_limit_rad)
        # airspeed: TECS rate limit on the demand (at the airspeed flown), then a lag
        target = min(max(d.eas_mps, lim.min_speed_mps), lim.max_speed_mps)
        dem = s.eas_demand_mps
        if self.realistic:
            up, down = tecs_speed_rate_limits_mps2(
                s.eas_mps,
                p.speed_rate_up_mps2,
                p.speed_rate_down_mps2,
                p.speed_rate_ref_mps,
                self._cruise_eas,
                lim.max_speed_mps,
                p.tecs_sink_max_over_min,
            )
            dem += min(max(target - dem, -down * dt), up * dt)
        else:
            dem = target
        mode, dem_mode = s.speed_mode, dem
        if self._speed_mode is not None:  # TECS's energy exchange on the demand's rate
            (m00, m01, m02), (m10, m11, m12), (c0, c1) = self._speed_mode
            r = (dem - s.eas_demand_mps) / dt
            x0, x1 = mode
            mode = (m00 * x0 + m01 * x1 + m02 * r, m10 * x0 + m11 * x1 + m12 * r)
            dem_mode = dem + c0 * mode[0] + c1 * mode[1]
        res = s.speed_res
        if self._speed_res is not None:  # TECS's pitch-loop resonance
            (r00, r01), (r10, r11) = self._speed_res[0]
            g0, g1 = self._speed_res[1]
            y, yd, u0 = res
            u = 0.5 * (u0 + dem_mode)  # the step's mean input (its input is continuous)
            res = (r00 * y + r01 * yd + g0 * u, r10 * y + r11 * yd + g1 * u, dem_mode)
            dem_mode = res[0]
        q = self._speed_q
        eas = dem_mode + (s.eas_mps - dem_mode) * q
        v_tas = max(self._eas2tas * eas, 1.0)
        # roll / turn
        if self.realistic:
            if self._delay_n:
                applied = s.roll_delay[0]
                delay = (*s.roll_delay[1:], roll_cmd)
            else:
                applied, delay = roll_cmd, ()
            (p00, p01), (p10, p11) = self._roll_phi
            g0, g1 = self._roll_g
            roll = p00 * s.roll_rad + p01 * s.roll_rate_rad_s + g0 * applied
            roll_rate = p10 * s.roll_rad + p11 * s.roll_rate_rad_s + g1 * applied
            cap = p.roll_rate_max_rad_s
            if abs(roll_rate) > cap:  # the roll loop's rate limit
                roll_rate = math.copysign(cap, roll_rate)
                roll = s.roll_rad + 0.5 * (s.roll_rate_rad_s + roll_rate) * dt
            w_bank = p.turn_gain * GRAVITY_MPS2 * math.tan(roll) / v_tas
            # the nose's skid: a yaw mode driven toward κω − a·p; its transient side force
            # turns the path
            skid_ss = p.skid_per_turn_rate_s * w_bank
            (y00, y01), (y10, y11) = self._yaw_phi
            h0, h1 = self._yaw_g
            u = skid_ss - p.adverse_yaw_s * roll_rate
            skid = y00 * s.skid_rad + y01 * s.skid_rate_rad_s + h0 * u
            skid_rate = y10 * s.skid_rad + y11 * s.skid_rate_rad_s + h1 * u
            w = w_bank + p.side_force_per_s * (skid_ss - skid)
        else:
            delay = ()
            skid = skid_rate = 0.0
            w_cmd = GRAVITY_MPS2 * math.tan(roll_cmd) / v_tas
            w = w_cmd + (s.turn_rate_rad_s - w_cmd) * self._turn_q
            roll = math.atan(v_tas * w / GRAVITY_MPS2)
            roll_rate = (roll - s.roll_rad) / dt
        w_mid = 0.5 * (w + s.turn_rate_rad_s)
        v_mid = 0.5 * (v_tas + max(self._eas2tas * s.eas_mps, 0.0))
        psi_mid = s.heading_rad + 0.5 * w_mid * dt
        north = s.north_m + v_mid * math.cos(psi_mid) * dt
        east = s.east_m + v_mid * math.sin(psi_mid) * dt
        heading = wrap_pi(s.heading_rad + w_mid * dt)
        # altitude: climb/sink-rate governor on the reference, then (4.3)
        want = (d.alt_m - s.alt_ref_m) / dt
        rate = min(max(want, -lim.max_sink_rate_mps), lim.max_climb_rate_mps)
        if self._alt is not None:
            (a00, a01, a02, a03), (a10, a11, a12, a13) = self._alt
            h = a00 * s.alt_m + a01 * s.climb_rate_mps + a02 * s.alt_ref_m + a03 * rate
            hd = a10 * s.alt_m + a11 * s.climb_rate_mps + a12 * s.alt_ref_m + a13 * rate
        else:
            h = s.alt_ref_m + rate * dt
            hd = rate
        return PlaneState(
            north,
            east,
            h,
            heading,
            eas,
            dem,
            roll,
            roll_rate,
            w,
            hd,
            s.alt_ref_m + rate * dt,
            delay,
            (eas - s.eas_mps) * self._eas2tas / dt,
            (w - s.turn_rate_rad_s) / dt,
            skid,
            skid_rate,
            mode,
            res,
        )

    def ground_speed_mps(self, s: PlaneState) -> float:
        return self._eas2tas * s.eas_mps

    def vehicle_state(self, s: PlaneState, t_s: float) -> VehicleState:
        """The state in the project's terms (speed = ground speed along the path)."""
        return VehicleState(
            t_s,
            s.north_m,
            s.east_m,
            s.alt_m,
            s.heading_rad,
            self._eas2tas * s.eas_mps,
            s.turn_rate_rad_s,
            s.climb_rate_mps,
            s.speed_rate_mps2,
            s.turn_accel_rad_s2,
        )


def overshoot_for_damping(zeta: float) -> float:
    """Peak overshoot of a 2nd-order step response: exp(-πζ/√(1-ζ²))."""
    return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))
