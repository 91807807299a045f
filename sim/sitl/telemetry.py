"""A SITL vehicle's telemetry: the messages it streams and answers with, encoded from its
emulator's state (geodetic position about home by pymap3d), and their schedule."""

from __future__ import annotations

import math
import time
from typing import Any

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl.config import Firmware, SitlConfig
from sim.sitl.firmware import (
    SENSORS_PRESENT,
    Emulator,
)
from uavform.types import wrap_2pi

MAX_PEERS = 8
#: NAMED_VALUE_INT name of the stepped clock's end-of-step barrier (value = step sequence)
LOCKSTEP_NAME = "lockstep"
GEO_RECENTRE_M = 150.0
SIGNING_EPOCH_S = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 µs from here

# telemetry this SITL can emit, by MAVLink message id
HEARTBEAT = mav.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mav.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = mav.MAVLINK_MSG_ID_SYSTEM_TIME
GPS_RAW_INT = mav.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_NED = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VFR_HUD = mav.MAVLINK_MSG_ID_VFR_HUD
HOME_POSITION = mav.MAVLINK_MSG_ID_HOME_POSITION
AUTOPILOT_VERSION = mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
EXTENDED_SYS_STATE = mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE

STREAMABLE = (
    HEARTBEAT,
    SYS_STATUS,
    SYSTEM_TIME,
    GPS_RAW_INT,
    ATTITUDE,
    LOCAL_POSITION_NED,
    GLOBAL_POSITION_INT,
    VFR_HUD,
    HOME_POSITION,
    EXTENDED_SYS_STATE,
)
REQUESTABLE = (*STREAMABLE, AUTOPILOT_VERSION)
# REQUEST_DATA_STREAM groups (ArduPilot's STREAM_* lists, restricted to what is emulated)
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT),
    mav.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME,),
}
DEFAULT_STREAMED = (
    SYS_STATUS,
    GPS_RAW_INT,
    GLOBAL_POSITION_INT,
    LOCAL_POSITION_NED,
    ATTITUDE,
    VFR_HUD,
)

# messages with target_system / target_component fields that this SITL acts on
TARGETED = {
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_MODE",
    "SET_ATTITUDE_TARGET",
    "SET_POSITION_TARGET_LOCAL_NED",
    "REQUEST_DATA_STREAM",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "MISSION_REQUEST_LIST",
}


class TelemetryEncoder:
    """Telemetry of one vehicle (mixed into :class:`sim.sitl.endpoint.VehicleEndpoint`,
    which owns ``cfg``, ``emu``, ``interval_s``, ``next_due``, the geodesy caches and
    ``send``)."""

    cfg: SitlConfig
    emu: Emulator
    interval_s: dict[int, float]
    next_due: dict[int, float]
    geo_cache: tuple[float, tuple[float, float, float]]
    geo_ref: tuple[Any, Any, Any] | None
    texts_sent: int

    def send(self, msg: Any) -> None:
        raise NotImplementedError

    # -- geodesy -------------------------------------------------------------------------
    def geo(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) of the current state (its ``alt_m`` is height
        above home: alt_amsl_m = home AMSL + alt_m).

        WGS-84 via pymap3d, linearised about a reference point that is re-centred whenever
        the vehicle is more than ``GEO_RECENTRE_M`` from it (error ~ d²/R: a few mm), so a
        fleet does not spend its time in ``ecef2geodetic``.
        """
        emu = self.emu
        if self.geo_cache[0] == emu.t_s:
            return self.geo_cache[1]
        st = emu.vehicle_state()
        ned = (st.north_m, st.east_m, -st.alt_m)
        ref = self.geo_ref
        if (
            ref is None
            or max(abs(a - b) for a, b in zip(ned, ref[0], strict=True)) > GEO_RECENTRE_M
        ):
            ref = self.geo_ref = self._geo_reference(ned)
        r, g0, jac = ref
        dn, de, dd = ned[0] - r[0], ned[1] - r[1], ned[2] - r[2]
        val = (
            g0[0] + jac[0][0] * dn + jac[0][1] * de + jac[0][2] * dd,
            g0[1] + jac[1][0] * dn + jac[1][1] * de + jac[1][2] * dd,
            g0[2] + jac[2][0] * dn + jac[2][1] * de + jac[2][2] * dd,
        )
        self.geo_cache = (emu.t_s, val)
        return val

    def _geo_reference(self, ned: tuple[float, float, float]) -> tuple[Any, Any, Any]:
        h = self.cfg.home

        def conv(n: float, e: float, d: float) -> tuple[float, float, float]:
            # alt_m is height above home (what an autopilot's altitude hold flies, and what
            # the adapters' LocalFrame.to_local gives back): AMSL = home AMSL + alt, not the
            # tangent plane's height (they part by the curvature drop d²/2R: 2 m at 5 km)
            lat, lon, _ = pymap3d.ned2geodetic(n, e, d, h.lat_deg, h.lon_deg, h.alt_amsl_m)
            return float(lat), float(lon), h.alt_amsl_m - d

        g0 = conv(*ned)
        step = 10.0
        cols = []
        for k in range(3):
            lo = list(ned)
            hi = list(ned)
            lo[k] -= step
            hi[k] += step
            a, b = conv(*lo), conv(*hi)
            cols.append(tuple((bb - aa) / (2.0 * step) for aa, bb in zip(a, b, strict=True)))
        jac = tuple(tuple(cols[k][i] for k in range(3)) for i in range(3))
        return ned, g0, jac

    # -- telemetry -----------------------------------------------------------------------
    def build(self, mid: int) -> Any:
        emu = self.emu
        t_ms = round(emu.t_s * 1000.0) & 0xFFFFFFFF  # round: t_s accumulates float steps
        fw = self.cfg.firmware
        if mid == HEARTBEAT:
            vtype = {
                Firmware.ARDUPLANE: mav.MAV_TYPE_FIXED_WING,
                Firmware.ARDUCOPTER: mav.MAV_TYPE_QUADROTOR,
            }.get(fw, mav.MAV_TYPE_GROUND_ROVER)
            return mav.MAVLink_heartbeat_message(
                vtype,
                mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                emu.base_mode(),
                int(emu.mode),
                emu.system_status(),
                3,
            )
        if mid == SYS_STATUS:
            return mav.MAVLink_sys_status_message(
                SENSORS_PRESENT, SENSORS_PRESENT, emu.sensors_health(),
                200, 12600, 1000, 90, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        if mid == SYSTEM_TIME:
            return mav.MAVLink_system_time_message(int(time.time() * 1e6), t_ms)
        st = emu.vehicle_state()
        if mid == ATTITUDE:
            r, p, y, rr, pr, yr = emu.attitude()
            return mav.MAVLink_attitude_message(t_ms, r, p, y, rr, pr, yr)
        vn = st.speed_mps * math.cos(st.heading_rad)
        ve = st.speed_mps * math.sin(st.heading_rad)
        vd = -st.climb_rate_mps
        if mid == LOCAL_POSITION_NED:
            return mav.MAVLink_local_position_ned_message(
                t_ms, st.north_m, st.east_m, -st.alt_m, vn, ve, vd
            )
        hdg_cdeg = round(math.degrees(wrap_2pi(st.heading_rad)) * 100.0) % 36000
        if mid == VFR_HUD:
            _, _, alt = self.geo()
            return mav.MAVLink_vfr_hud_message(
                emu.airspeed_mps(), abs(st.speed_mps), hdg_cdeg // 100, emu.throttle_pct(),
                alt, st.climb_rate_mps,
            )  # fmt: skip
        if mid == GLOBAL_POSITION_INT:
            lat, lon, alt = self.geo()
            return mav.MAVLink_global_position_int_message(
                t_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
                round(st.alt_m * 1000.0), round(vn * 100.0), round(ve * 100.0),
                round(vd * 100.0), hdg_cdeg,
            )  # fmt: skip
        if mid == GPS_RAW_INT:
            fix = emu.gps_fix_type
            lat, lon, alt = self.geo() if fix >= 3 else (0.0, 0.0, 0.0)
            cog = hdg_cdeg if abs(st.speed_mps) > 0.1 else 0
            return mav.MAVLink_gps_raw_int_message(
                round(emu.t_s * 1e6), fix, round(lat * 1e7), round(lon * 1e7),
                round(alt * 1000.0), 121 if fix >= 3 else 9999, 200 if fix >= 3 else 9999,
                round(abs(st.speed_mps) * 100.0), cog, 10 if fix >= 3 else 0,
            )  # fmt: skip
        if mid == HOME_POSITION:
            h = self.cfg.home
            return mav.MAVLink_home_position_message(
                round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), round(h.alt_amsl_m * 1000),
                0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, round(emu.t_s * 1e6),
            )  # fmt: skip
        if mid == EXTENDED_SYS_STATE:
            landed = mav.MAV_LANDED_STATE_IN_AIR if emu.flying else mav.MAV_LANDED_STATE_ON_GROUND
            return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, landed)
        if mid == AUTOPILOT_VERSION:
            caps = (
                mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            )
            if fw in (Firmware.ARDUROVER, Firmware.ARDUCOPTER):
                caps |= mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            return mav.MAVLink_autopilot_version_message(
                caps, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18
            )
        raise KeyError(mid)

    def emit_due(self) -> None:
        t = self.emu.t_s
        for mid, interval in self.interval_s.items():
            due = self.next_due.get(mid, 0.0)
            if t + 1e-9 >= due:
                self.send(self.build(mid))
                nxt = due + interval
                self.next_due[mid] = nxt if nxt > t else t + interval
        texts = self.emu.texts
        while texts:
            sev, text = texts.pop(0)
            self.send(mav.MAVLink_statustext_message(sev, text.encode()[:50], 0, 0))

    def set_interval(self, mid: int, interval_s: float | None) -> None:
        if interval_s is None:
            self.interval_s.pop(mid, None)
            self.next_due.pop(mid, None)
        else:
            self.interval_s[mid] = interval_s
            self.next_due[mid] = self.emu.t_s + min(interval_s, 0.0)
