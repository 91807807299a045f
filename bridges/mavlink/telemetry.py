"""Decoding ArduPilot / PX4 telemetry into a :class:`~uavform.types.VehicleState`.

Messages used: GLOBAL_POSITION_INT (position, velocity, hdg), ATTITUDE (heading, Euler
rates), VFR_HUD (airspeed, groundspeed), LOCAL_POSITION_NED (optional position source),
HEARTBEAT (armed, mode), SYS_STATUS (pre-arm and AHRS health), GPS_RAW_INT (fix),
EKF_STATUS_REPORT (EKF flags).  Every field is checked: NaN, ±inf, UINT16_MAX headings and
lat = lon = 0 (ArduPilot's "no position yet") are treated as missing, never raised.

A state is produced on every GLOBAL_POSITION_INT / LOCAL_POSITION_NED and every ATTITUDE,
stamped with that message's ``time_boot_ms``; the position is dead-reckoned with the last
velocity to that instant (at most ``max_extrapolation_s``).

Turn rate: ATTITUDE carries body rates (p, q, r), not ψ̇.  In a banked turn r = ψ̇ cos φ cos θ
+ ..., so ψ̇ is recovered by the Euler kinematics ψ̇ = (q sin φ + r cos φ)/cos θ (with φ = 30°,
using r alone would under-read the turn rate by 13 %).  V̇ and ω̇ (what C2 needs of its
leader) are first-order filtered finite differences over vehicle time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from bridges.mavlink import units
from bridges.mavlink.clock import ClockSync, TimeBase
from bridges.mavlink.geodetic import LocalFrame
from bridges.mavlink.vocabulary import (
    EKF_REQUIRED_FLAGS,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_SYS_STATUS_AHRS,
    MAV_SYS_STATUS_PREARM_CHECK,
)
from uavform.errors import InvalidValueError
from uavform.types import VehicleState, wrap_pi

# EKF_STATUS_REPORT: attitude, horizontal velocity, absolute horizontal position


class SpeedSource(Enum):
    """What ``VehicleState.speed_mps`` is."""

    AIRSPEED = "airspeed"  # VFR_HUD.airspeed (fixed wing: what the speed hold flies)
    GROUNDSPEED = "groundspeed"  # VFR_HUD.groundspeed (or |v| of GLOBAL_POSITION_INT)
    SIGNED_GROUNDSPEED = "signed_groundspeed"  # v · heading unit vector (UGV reversing < 0)


class PositionSource(Enum):
    GLOBAL = "global"  # GLOBAL_POSITION_INT through the geodetic frame about home
    LOCAL = "local"  # LOCAL_POSITION_NED (EKF origin must equal the configured home)


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    speed_source: SpeedSource = SpeedSource.AIRSPEED
    position_source: PositionSource = PositionSource.GLOBAL
    time_base: TimeBase = TimeBase.LOCAL
    rate_filter_tau_s: float = 0.2  # V̇, ω̇ filter
    attitude_max_age_s: float = 0.5  # older ATTITUDE: fall back to GLOBAL_POSITION_INT.hdg
    max_extrapolation_s: float = 0.5
    euler_turn_rate: bool = True  # ψ̇ from (p, q, r, φ, θ); False: ψ̇ = r

    def __post_init__(self) -> None:
        for name in ("rate_filter_tau_s", "attitude_max_age_s", "max_extrapolation_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InvalidValueError(name, v, "a finite number >= 0")


@dataclass(slots=True)
class VehicleStatus:
    """What HEARTBEAT, SYS_STATUS, GPS_RAW_INT and EKF_STATUS_REPORT said last
    (``None``: never reported)."""

    mav_type: int | None = None
    autopilot: int | None = None
    base_mode: int = 0
    custom_mode: int | None = None
    system_status: int | None = None
    armed: bool = False
    gps_fix_type: int | None = None
    satellites: int | None = None
    prearm_ok: bool | None = None  # None: the firmware does not report the pre-arm bit
    ahrs_ok: bool | None = None
    ekf_ok: bool | None = None
    heartbeats: int = 0
    decode_errors: int = 0
    invalid_fields: dict[str, int] = field(default_factory=dict)

    def note_invalid(self, what: str) -> None:
        self.invalid_fields[what] = self.invalid_fields.get(what, 0) + 1


class TelemetryDecoder:
    """Turns one vehicle's messages into states (not thread-safe: call from one thread)."""

    def __init__(
        self,
        frame: LocalFrame,
        config: TelemetryConfig | None = None,
        clock: ClockSync | None = None,
    ) -> None:
        self.frame = frame
        self.config = config or TelemetryConfig()
        self.clock = clock or ClockSync()
        self.status = VehicleStatus()
        self._pos: tuple[float, float, float, float, float, float, float] | None = None
        # (t_v, north, east, alt, vn, ve, vd)
        self._hdg_gpi: float | None = None
        self._att: tuple[float, float, float, float] | None = None  # (t_v, yaw, psi_dot, roll)
        self._air: float | None = None
        self._ground: float | None = None
        self._prev: tuple[float, float, float] | None = None  # (t_v, speed, turn_rate)
        self._base: tuple[float, float, float, float, float] | None = None
        self._base_heading: float | None = None
        self._speed_rate = 0.0
        self._turn_accel = 0.0
        self._last_t_v: float | None = None
        self.state: VehicleState | None = None
        self.vehicle_time_s: float | None = None

    def restart(self) -> None:
        """Forget every sample and the filtered rates (V̇, ω̇ start again from 0): for a
        vehicle that was put back to a state by its simulator, whose next samples must not
        be differenced against the ones before."""
        self._pos = None
        self._hdg_gpi = None
        self._att = None
        self._air = None
        self._ground = None
        self._prev = None
        self._base = None
        self._base_heading = None
        self._speed_rate = 0.0
        self._turn_accel = 0.0
        self._last_t_v = None
        self.state = None

    # -- dispatch --------------------------------------------------------------------
    def update(self, msg: object, local_s: float) -> VehicleState | None:
        """Consume one message received at local monotonic time ``local_s``; return the new
        state if this message produced one."""
        handler = getattr(self, "_on_" + msg.get_type(), None)  # type: ignore[attr-defined]
        if handler is None:
            return None
        try:
            return handler(msg, local_s)
        except (ValueError, TypeError, ArithmeticError, AttributeError):
            # a malformed field must never stop the stream
            self.status.decode_errors += 1
            return None

    def _clock(self, time_boot_ms: int, local_s: float) -> float:
        t_v = time_boot_ms / 1000.0
        self.clock.add(t_v, local_s)
        self.vehicle_time_s = t_v
        return t_v

    def _on_HEARTBEAT(self, m, local_s):
        st = self.status
        if m.type == 6:  # MAV_TYPE_GCS: another ground station
            return None
        st.mav_type, st.autopilot = m.type, m.autopilot
        st.base_mode, st.custom_mode, st.system_status = m.base_mode, m.custom_mode, m.system_status
        st.armed = bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        st.heartbeats += 1
        return None

    def _on_SYS_STATUS(self, m, local_s):
        present = m.onboard_control_sensors_present
        health = m.onboard_control_sensors_health
        st = self.status
        st.prearm_ok = (
            bool(health & MAV_SYS_STATUS_PREARM_CHECK)
            if present & MAV_SYS_STATUS_PREARM_CHECK
            else None
        )
        st.ahrs_ok = bool(health & MAV_SYS_STATUS_AHRS) if present & MAV_SYS_STATUS_AHRS else None
        return None

    def _on_GPS_RAW_INT(self, m, local_s):
        self.status.gps_fix_type = int(m.fix_type)
        self.status.satellites = None if m.satellites_visible == 255 else int(m.satellites_visible)
        return None

    def _on_EKF_STATUS_REPORT(self, m, local_s):
        self.status.ekf_ok = (m.flags & EKF_REQUIRED_FLAGS) == EKF_REQUIRED_FLAGS
        return None

    def _on_VFR_HUD(self, m, local_s):
        if _finite(m.airspeed):
            self._air = float(m.airspeed)
        else:
            self.status.note_invalid("VFR_HUD.airspeed")
        if _finite(m.groundspeed):
            self._ground = float(m.groundspeed)
        else:
            self.status.note_invalid("VFR_HUD.groundspeed")
        return None

    def _on_ATTITUDE(self, m, local_s):
        if not _finite(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed):
            self.status.note_invalid("ATTITUDE")
            return None
        t_v = self._clock(m.time_boot_ms, local_s)
        phi, theta, r, q = m.roll, m.pitch, m.yawspeed, m.pitchspeed
        cos_t = math.cos(theta)
        if self.config.euler_turn_rate and cos_t > 0.1:
            psi_dot = (q * math.sin(phi) + r * math.cos(phi)) / cos_t
        else:
            psi_dot = r
        self._att = (t_v, wrap_pi(m.yaw), psi_dot, phi)
        return self._emit(t_v, local_s)

    def _on_GLOBAL_POSITION_INT(self, m, local_s):
        if m.lat == 0 and m.lon == 0:
            self.status.note_invalid("GLOBAL_POSITION_INT.latlon_zero")
            return None
        if abs(m.lat) > 900_000_000 or abs(m.lon) > 1_800_000_000:
            self.status.note_invalid("GLOBAL_POSITION_INT.latlon_range")
            return None
        t_v = self._clock(m.time_boot_ms, local_s)
        self._hdg_gpi = units.heading_cdeg_to_rad(m.hdg)
        if self._hdg_gpi is None:
            self.status.note_invalid("GLOBAL_POSITION_INT.hdg")
        vn, ve, vd = (units.cm_s_to_mps(v) for v in (m.vx, m.vy, m.vz))
        if self.config.position_source is PositionSource.GLOBAL:
            n, e, alt = self.frame.to_local(
                units.deg_e7_to_deg(m.lat), units.deg_e7_to_deg(m.lon), units.mm_to_m(m.alt)
            )
            self._pos = (t_v, n, e, alt, vn, ve, vd)
        elif self._pos is not None:  # LOCAL: keep LPN position, refresh velocity
            self._pos = (self._pos[0], *self._pos[1:4], vn, ve, vd)
        return self._emit(t_v, local_s)

    def _on_LOCAL_POSITION_NED(self, m, local_s):
        if self.config.position_source is not PositionSource.LOCAL:
            return None
        if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
            self.status.note_invalid("LOCAL_POSITION_NED")
            return None
        t_v = self._clock(m.time_boot_ms, local_s)
        self._pos = (t_v, m.x, m.y, -m.z, m.vx, m.vy, m.vz)
        return self._emit(t_v, local_s)

    # -- assembly --------------------------------------------------------------------
    def _heading_and_rate(self, t_v: float) -> tuple[float, float | None] | None:
        cfg = self.config
        if self._att is not None and abs(t_v - self._att[0]) <= cfg.attitude_max_age_s:
            return self._att[1], self._att[2]
        if self._hdg_gpi is not None:
            return wrap_pi(self._hdg_gpi), None
        if self._pos is not None and math.hypot(self._pos[4], self._pos[5]) > 1.0:
            return math.atan2(self._pos[5], self._pos[4]), None
        return None

    def _speed(self, heading: float) -> float | None:
        src = self.config.speed_source
        vel = self._pos[4:6] if self._pos is not None else None
        if src is SpeedSource.AIRSPEED and self._air is not None:
            return self._air
        if src is SpeedSource.SIGNED_GROUNDSPEED and vel is not None:
            return vel[0] * math.cos(heading) + vel[1] * math.sin(heading)
        if self._ground is not None:
            return self._ground
        if vel is not None:
            return math.hypot(*vel)
        return None

    def _emit(self, t_v: float, local_s: float) -> VehicleState | None:
        if self._pos is None:
            return None
        hr = self._heading_and_rate(t_v)
        if hr is None:
            return None
        heading, turn_rate = hr
        speed = self._speed(heading)
        if speed is None:
            return None
        # _base: the last sample strictly before the current time (its filtered rates too);
        # a second message with the same time_boot_ms refines the current sample
        cur = self._prev
        if cur is not None and t_v < cur[0] - 1.0:  # vehicle rebooted
            self._base = None
            cur = None
        elif cur is not None and t_v > cur[0]:
            self._base = (*cur, self._speed_rate, self._turn_accel)
        base = self._base
        if turn_rate is None:  # differentiate the heading
            if base is not None and self._base_heading is not None and t_v > base[0]:
                turn_rate = wrap_pi(heading - self._base_heading) / (t_v - base[0])
            else:
                turn_rate = 0.0
        if base is not None and t_v > base[0]:
            dt = t_v - base[0]
            a = dt / (self.config.rate_filter_tau_s + dt)
            self._speed_rate = base[3] + a * ((speed - base[1]) / dt - base[3])
            self._turn_accel = base[4] + a * ((turn_rate - base[2]) / dt - base[4])
        if cur is None or t_v > cur[0]:
            self._base_heading = self.state.heading_rad if self.state is not None else None
        self._prev = (t_v, speed, turn_rate)
        tp, n, e, alt, vn, ve, vd = self._pos
        dt_pos = min(max(t_v - tp, 0.0), self.config.max_extrapolation_s)
        if self.config.time_base is TimeBase.LOCAL:
            t_s = self.clock.to_local(t_v)
            t_s = local_s if t_s is None else t_s
        else:
            t_s = t_v
        state = VehicleState(
            t_s=t_s,
            north_m=n + vn * dt_pos,
            east_m=e + ve * dt_pos,
            alt_m=alt - vd * dt_pos,
            heading_rad=heading,
            speed_mps=speed,
            turn_rate_rad_s=turn_rate,
            climb_rate_mps=-vd,
            speed_rate_mps2=self._speed_rate,
            turn_accel_rad_s2=self._turn_accel,
        )
        self.state = state
        return state
