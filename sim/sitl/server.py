"""The SITL MAVLink server: real UDP sockets on loopback, one ``selectors`` loop thread for
any number of vehicles, each paced against a monotonic clock with its speed-up factor —
or, once :meth:`SitlServer.step` is first called, *stepped*: vehicle time then advances
only by the steps asked for (lockstep with a client that cannot keep real time on a loaded
machine), and every step ends with the barrier message :data:`LOCKSTEP_NAME` (a
NAMED_VALUE_INT whose value is the step's sequence number) sent after the step's telemetry.

Each vehicle listens on its own port (like pymavlink ``udpin``) and sends its telemetry to
every peer it has heard from.  Incoming bytes are parsed per peer with pymavlink in robust
mode: garbage, CRC errors, unknown ids, wrong targets, NaN fields and (with signing on)
unsigned or badly signed packets are counted in ``stats`` and otherwise ignored.
"""

from __future__ import annotations

import contextlib
import math
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any, BinaryIO

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl.config import Firmware, GeoPoint, SitlConfig
from sim.sitl.firmware import (
    ACCEPTED,
    DENIED,
    FAILED,
    SENSORS_PRESENT,
    UNSUPPORTED,
    Command,
    Emulator,
    command_long_as_int,
    make_emulator,
)
from uavform.errors import InvalidValueError
from uavform.types import VehicleState, wrap_2pi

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


@dataclass(frozen=True, slots=True)
class SitlStats:
    """Counters of one vehicle's link (snapshot)."""

    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad_data: int = 0
    rx_bad_crc: int = 0
    rx_unknown_msgid: int = 0
    rx_unhandled: int = 0
    rx_wrong_target: int = 0
    rx_nan: int = 0
    rx_handler_errors: int = 0  # a message whose handling raised (counted, loop goes on)
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    tx_messages: int = 0
    tx_errors: int = 0
    commands_accepted: int = 0
    commands_denied: int = 0
    commands_failed: int = 0
    commands_unsupported: int = 0


_STAT_NAMES = tuple(f.name for f in fields(SitlStats))


class _Peer:
    __slots__ = ("addr", "last_rx", "parser")

    def __init__(self, addr: tuple[str, int], key: bytes | None) -> None:
        self.addr = addr
        self.parser = mav.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        if key is not None:
            self.parser.signing.secret_key = key
            self.parser.signing.allow_unsigned_callback = None
        self.last_rx = 0.0


class _Vehicle:
    """Runtime of one vehicle inside the loop thread."""

    def __init__(self, cfg: SitlConfig) -> None:
        self.cfg = cfg
        self.emu: Emulator = make_emulator(cfg)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind(("127.0.0.1", cfg.port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.peers: dict[tuple[str, int], _Peer] = {}
        self.out = mav.MAVLink(None, cfg.sysid, cfg.compid)
        if cfg.signing_key is not None:
            self.out.signing.secret_key = cfg.signing_key
            self.out.signing.sign_outgoing = True
            self.out.signing.link_id = 0
            self.out.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
        self.stats = dict.fromkeys(_STAT_NAMES, 0)
        self.tlog: BinaryIO | None = open(cfg.tlog_path, "wb") if cfg.tlog_path else None  # noqa: SIM115
        hz = cfg.stream_hz
        self.interval_s: dict[int, float] = {HEARTBEAT: 1.0}
        for mid in DEFAULT_STREAMED:
            self.interval_s[mid] = 1.0 / hz
        self.next_due: dict[int, float] = dict.fromkeys(self.interval_s, 0.0)
        self.geo_cache: tuple[float, tuple[float, float, float]] = (-1.0, (0.0, 0.0, 0.0))
        self.geo_ref: tuple[Any, Any, Any] | None = None
        self.texts_sent = 0

    # -- output ------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        buf = msg.pack(self.out)
        self.out.seq = (self.out.seq + 1) % 256
        self.stats["tx_messages"] += 1
        for peer in self.peers.values():
            try:
                self.sock.sendto(buf, peer.addr)
            except OSError:
                self.stats["tx_errors"] += 1
        if self.tlog is not None:
            self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def close(self) -> None:
        self.sock.close()
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None

    # -- geodesy -------------------------------------------------------------------------
    def geo(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of the current state.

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
            lat, lon, alt = pymap3d.ned2geodetic(n, e, d, h.lat_deg, h.lon_deg, h.alt_amsl_m)
            return float(lat), float(lon), float(alt)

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
        t_ms = int(emu.t_s * 1000.0) & 0xFFFFFFFF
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
                int(emu.t_s * 1e6), fix, round(lat * 1e7), round(lon * 1e7),
                round(alt * 1000.0), 121 if fix >= 3 else 9999, 200 if fix >= 3 else 9999,
                round(abs(st.speed_mps) * 100.0), cog, 10 if fix >= 3 else 0,
            )  # fmt: skip
        if mid == HOME_POSITION:
            h = self.cfg.home
            return mav.MAVLink_home_position_message(
                round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), round(h.alt_amsl_m * 1000),
                0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(emu.t_s * 1e6),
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

    # -- input ---------------------------------------------------------------------------
    def receive(self, data: bytes, addr: tuple[str, int], now: float) -> None:
        st = self.stats
        st["rx_datagrams"] += 1
        peer = self.peers.get(addr)
        if peer is None:
            if len(self.peers) >= MAX_PEERS:
                oldest = min(self.peers.values(), key=lambda p: p.last_rx)
                del self.peers[oldest.addr]
            peer = self.peers[addr] = _Peer(addr, self.cfg.signing_key)
        peer.last_rx = now
        try:
            msgs = peer.parser.parse_buffer(data) or []
        except Exception:  # pymavlink may still raise on pathological input
            st["rx_bad_data"] += 1
            peer.parser = _Peer(addr, self.cfg.signing_key).parser
            return
        for m in msgs:
            try:
                self._on_message(m)
            except Exception:  # no field value may stop the loop (and every vehicle of it)
                st["rx_handler_errors"] += 1

    def _on_message(self, m: Any) -> None:
        st = self.stats
        if isinstance(m, mav.MAVLink_bad_data):
            reason = str(getattr(m, "reason", ""))
            if "CRC" in reason:
                st["rx_bad_crc"] += 1
            elif "signature" in reason:
                raw = bytes(m.data)
                signed = len(raw) > 2 and raw[0] == 253 and raw[2] & mav.MAVLINK_IFLAG_SIGNED
                st["rx_bad_signature" if signed else "rx_unsigned_rejected"] += 1
            else:
                st["rx_bad_data"] += 1
            return
        if isinstance(m, mav.MAVLink_unknown):
            st["rx_unknown_msgid"] += 1
            return
        st["rx_messages"] += 1
        if self.tlog is not None:
            self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(m.get_msgbuf()))
        name = m.get_type()
        if name in TARGETED:
            ts = getattr(m, "target_system", 0)
            tc = getattr(m, "target_component", 0)
            if ts not in (0, self.cfg.sysid) or tc not in (0, self.cfg.compid):
                st["rx_wrong_target"] += 1
                return
        handler = _HANDLERS.get(name)
        if handler is None:
            if name not in ("HEARTBEAT", "RADIO_STATUS", "SYSTEM_TIME", "TIMESYNC"):
                st["rx_unhandled"] += 1
            return
        handler(self, m)

    def ack(self, command: int, result: int, m: Any) -> None:
        key = {
            ACCEPTED: "commands_accepted",
            DENIED: "commands_denied",
            FAILED: "commands_failed",
        }.get(result, "commands_unsupported")
        self.stats[key] += 1
        src = m.get_srcSystem(), m.get_srcComponent()
        self.send(mav.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1]))

    # -- handlers ------------------------------------------------------------------------
    def on_command_long(self, m: Any) -> None:
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(command_long_as_int(m.command, p), m, p)

    def on_command_int(self, m: Any) -> None:
        c = Command(
            m.command, m.frame, m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z
        )
        self._command(c, m, (m.param1, m.param2, m.param3, m.param4, m.z))

    def _command(self, c: Command, m: Any, raw: tuple[float, ...]) -> None:
        if not all(math.isfinite(v) for v in raw):
            self.stats["rx_nan"] += 1
        cmd = c.command
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(c)
        elif cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._get_message_interval(c)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(c, send_after=True)
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = ACCEPTED
            self.ack(cmd, result, m)
            self.send(self.build(AUTOPILOT_VERSION))
            return
        else:
            result = self.emu.handle_command(c)
        self.ack(cmd, result, m)
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE and result == ACCEPTED:
            self.send(self.build(int(c.param1)))

    def _set_message_interval(self, c: Command) -> int:
        if not (math.isfinite(c.param1) and math.isfinite(c.param2)):
            return DENIED
        mid, us = int(c.param1), c.param2
        if mid not in STREAMABLE:
            return FAILED
        if us == -1.0:
            self.set_interval(mid, None)
            return ACCEPTED
        if us == 0.0:
            default = (
                1.0
                if mid == HEARTBEAT
                else (1.0 / self.cfg.stream_hz if mid in DEFAULT_STREAMED else None)
            )
            self.set_interval(mid, default)
            return ACCEPTED
        if us < 0.0:
            return FAILED
        if 1e6 / us > self.cfg.telemetry_cap_hz * (1.0 + 1e-6):
            return DENIED
        self.set_interval(mid, us * 1e-6)
        return ACCEPTED

    def _get_message_interval(self, c: Command) -> int:
        if not math.isfinite(c.param1) or int(c.param1) not in STREAMABLE:
            return FAILED
        mid = int(c.param1)
        iv = self.interval_s.get(mid)
        us = -1 if iv is None else round(iv * 1e6)
        self.send(mav.MAVLink_message_interval_message(mid, us))
        return ACCEPTED

    def _request_message(self, c: Command, send_after: bool) -> int:
        if not math.isfinite(c.param1) or int(c.param1) not in REQUESTABLE:
            return FAILED
        return ACCEPTED

    def on_set_mode(self, m: Any) -> None:
        if m.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = ACCEPTED if self.emu.set_mode(m.custom_mode) else FAILED
        else:
            result = UNSUPPORTED
        self.ack(mav.MAVLINK_MSG_ID_SET_MODE, result, m)

    def on_request_data_stream(self, m: Any) -> None:
        if m.req_stream_id == mav.MAV_DATA_STREAM_ALL:
            mids = tuple(x for g in STREAM_GROUPS.values() for x in g)
        else:
            mids = STREAM_GROUPS.get(m.req_stream_id, ())
        if m.start_stop == 0:
            rate = 0
        elif m.req_message_rate != 0:
            rate = min(float(m.req_message_rate), self.cfg.telemetry_cap_hz)
        else:
            return
        for mid in mids:
            self.set_interval(mid, 1.0 / rate if rate > 0 else None)

    def on_set_attitude_target(self, m: Any) -> None:
        tm = m.type_mask
        used: list[float] = []
        if not tm & mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            used += list(m.q)
        if not tm & mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE:
            used.append(m.body_roll_rate)
        if not tm & mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE:
            used.append(m.body_pitch_rate)
        if not tm & mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE:
            used.append(m.body_yaw_rate)
        if not tm & mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            used.append(m.thrust)
        if not all(math.isfinite(v) for v in used):
            self.stats["rx_nan"] += 1
            return
        if not tm & mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE and not any(m.q):
            self.stats["rx_nan"] += 1  # a zero quaternion is no attitude
            return
        self.emu.handle_set_attitude_target(m)

    def on_set_position_target_local_ned(self, m: Any) -> None:
        tm = m.type_mask
        used: list[float] = []
        if tm & 0b111 != 0b111:
            used += [m.x, m.y, m.z]
        if tm & 0b111000 != 0b111000:
            used += [m.vx, m.vy, m.vz]
        if not tm & 1024:
            used.append(m.yaw)
        if not tm & 2048:
            used.append(m.yaw_rate)
        if not all(math.isfinite(v) for v in used):
            self.stats["rx_nan"] += 1
            return
        self.emu.handle_set_position_target_local_ned(m)

    def _params(self) -> list[tuple[str, float]]:
        lim = self.emu.limits
        ps = [("SYSID_THISMAV", float(self.cfg.sysid))]
        if self.cfg.firmware is Firmware.ARDUPLANE:
            plant = self.cfg.effective_plant
            ps += [
                ("AIRSPEED_MIN", lim.min_speed_mps),
                ("AIRSPEED_MAX", lim.max_speed_mps),
                ("AIRSPEED_CRUISE", getattr(self.emu, "cruise_mps", 0.0)),
                ("TKOFF_ALT", plant.takeoff_alt_m),
                ("WP_LOITER_RAD", plant.loiter_radius_m),
                ("ROLL_LIMIT_DEG", math.degrees(plant.roll_limit_rad)),
            ]
        elif self.cfg.firmware is Firmware.ARDUCOPTER:
            ps += [
                ("WPNAV_SPEED", 100.0 * lim.max_speed_mps),
                ("WPNAV_SPEED_UP", 100.0 * lim.max_climb_rate_mps),
                ("WPNAV_SPEED_DN", 100.0 * lim.max_sink_rate_mps),
                ("GUID_TIMEOUT", self.cfg.guided_timeout_s),
            ]
        else:
            ps += [("WP_SPEED", lim.max_speed_mps)]
        return ps

    def _send_param(self, i: int, ps: list[tuple[str, float]]) -> None:
        name, val = ps[i]
        self.send(
            mav.MAVLink_param_value_message(
                name.encode(), val, mav.MAV_PARAM_TYPE_REAL32, len(ps), i
            )
        )

    def on_param_request_list(self, m: Any) -> None:
        ps = self._params()
        for i in range(len(ps)):
            self._send_param(i, ps)

    def on_param_request_read(self, m: Any) -> None:
        ps = self._params()
        pid = m.param_id.decode() if isinstance(m.param_id, bytes) else str(m.param_id)
        if 0 <= m.param_index < len(ps):
            self._send_param(m.param_index, ps)
            return
        for i, (name, _) in enumerate(ps):
            if name == pid:
                self._send_param(i, ps)
                return

    def on_param_set(self, m: Any) -> None:  # read-only: answer with the value in force
        self.on_param_request_read(type("R", (), {"param_id": m.param_id, "param_index": -1})())

    def on_mission_request_list(self, m: Any) -> None:
        self.send(
            mav.MAVLink_mission_count_message(
                m.get_srcSystem(), m.get_srcComponent(), 0, getattr(m, "mission_type", 0)
            )
        )


_HANDLERS: dict[str, Callable[[_Vehicle, Any], None]] = {
    "COMMAND_LONG": _Vehicle.on_command_long,
    "COMMAND_INT": _Vehicle.on_command_int,
    "SET_MODE": _Vehicle.on_set_mode,
    "REQUEST_DATA_STREAM": _Vehicle.on_request_data_stream,
    "SET_ATTITUDE_TARGET": _Vehicle.on_set_attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": _Vehicle.on_set_position_target_local_ned,
    "PARAM_REQUEST_LIST": _Vehicle.on_param_request_list,
    "PARAM_REQUEST_READ": _Vehicle.on_param_request_read,
    "PARAM_SET": _Vehicle.on_param_set,
    "MISSION_REQUEST_LIST": _Vehicle.on_mission_request_list,
}


class SitlVehicleHandle:
    """Thread-safe, read-only view of one SITL vehicle (see API.md)."""

    def __init__(self, server: SitlServer, v: _Vehicle) -> None:
        self._server = server
        self._v = v
        self.config = v.cfg
        self.sysid = v.cfg.sysid
        self.port = v.port

    def state(self) -> VehicleState:
        with self._server._lock:
            return self._v.emu.vehicle_state()

    def geo(self) -> GeoPoint:
        with self._server._lock:
            return GeoPoint(*self._v.geo())

    @property
    def mode(self) -> IntEnum:
        with self._server._lock:
            return self._v.emu.mode

    @property
    def armed(self) -> bool:
        with self._server._lock:
            return self._v.emu.armed

    @property
    def flying(self) -> bool:
        with self._server._lock:
            return self._v.emu.flying

    @property
    def prearm_ok(self) -> bool:
        with self._server._lock:
            return self._v.emu.prearm_ok

    @property
    def time_boot_ms(self) -> int:
        with self._server._lock:
            return int(self._v.emu.t_s * 1000.0)

    @property
    def stats(self) -> SitlStats:
        with self._server._lock:
            return SitlStats(**self._v.stats)

    @property
    def peers(self) -> tuple[tuple[str, int], ...]:
        with self._server._lock:
            return tuple(self._v.peers)


class SitlServer:
    """Several SITL vehicles in one process, one loop thread (``selectors``)."""

    def __init__(self, configs: Sequence[SitlConfig]) -> None:
        if not configs:
            raise InvalidValueError("configs", configs, "at least one SitlConfig")
        sysids = [c.sysid for c in configs]
        if len(set(sysids)) != len(sysids):
            raise InvalidValueError("configs.sysid", sysids, "distinct system ids")
        ports = [c.port for c in configs if c.port != 0]
        if len(set(ports)) != len(ports):
            raise InvalidValueError("configs.port", ports, "distinct ports (or 0 = any free)")
        self._configs = tuple(configs)
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._vehicles: list[_Vehicle] = []
        self._handles: dict[int, SitlVehicleHandle] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self.loop_passes = 0
        self.late_s = 0.0  # worst lag of the simulation behind real time (× speedup)
        self.stepped = False  # True from the first step(): vehicle time moves by steps only
        self._step_req: tuple[int, int, threading.Event] | None = None
        self.error: BaseException | None = None

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        try:
            for cfg in self._configs:
                self._vehicles.append(_Vehicle(cfg))
        except BaseException:
            for v in self._vehicles:
                v.close()
            self._vehicles.clear()
            raise
        for v in self._vehicles:
            self._handles[v.cfg.sysid] = SitlVehicleHandle(self, v)
        ready = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(ready,), name="sitl-loop", daemon=True
        )
        self._thread.start()
        ready.wait(10.0)

    def stop(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        self._thread.join(10.0)
        self._thread = None
        for v in self._vehicles:
            v.close()
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> SitlServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- access -------------------------------------------------------------------------
    def vehicle(self, sysid: int) -> SitlVehicleHandle:
        try:
            return self._handles[sysid]
        except KeyError:
            raise InvalidValueError("sysid", sysid, f"one of {sorted(self._handles)}") from None

    @property
    def vehicles(self) -> tuple[SitlVehicleHandle, ...]:
        return tuple(self._handles.values())

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``predicate()`` holds (re-checked after every loop pass)."""
        with self._cond:
            return self._cond.wait_for(predicate, timeout_s)

    def step(self, dt_s: float, seq: int, timeout_s: float = 10.0) -> bool:
        """Switch to (or stay in) the stepped clock and advance every vehicle by ``dt_s``
        (rounded to whole physics steps; 0 only re-sends the state): first every datagram
        already received is handled (commands sent before the step act on it), then the
        physics is stepped with the telemetry that falls due, then the barrier with
        ``seq`` goes to every peer.  Blocks until done; False if the loop did not finish it
        within ``timeout_s`` (stopped or failed)."""
        if not (math.isfinite(dt_s) and 0.0 <= dt_s <= 60.0):
            raise InvalidValueError("step.dt_s", dt_s, "a number of seconds in [0, 60]")
        if self._thread is None:
            raise RuntimeError("SitlServer.step before start()")
        done = threading.Event()
        with self._lock:
            self.stepped = True
            n = [round(dt_s / v.cfg.physics_dt_s) for v in self._vehicles]
            self._step_req = (max(n, default=0), seq, done)
        with contextlib.suppress(OSError):
            self._wake_w.send(b"s")
        return done.wait(timeout_s)

    def reset_vehicles(self) -> None:
        """Every vehicle back to its configured initial state (kept: mode, arming, targets,
        clock), every telemetry stream due at once: on the stepped clock, the next step
        — a zero step too — sends the reset state.  A stepped run calls this after its
        bring-up, so it starts exactly where the scenario says."""
        with self._lock:
            for v in self._vehicles:
                v.emu.reset_to_initial()
                # one physics step of clock (not of motion): the reset state gets a new
                # time_boot_ms, so a client does not take it for the sample it already has
                v.emu.t_s += v.cfg.physics_dt_s
                v.next_due = dict.fromkeys(v.interval_s, v.emu.t_s)

    # -- loop ---------------------------------------------------------------------------
    def _run(self, ready: threading.Event) -> None:
        sel = selectors.DefaultSelector()
        for v in self._vehicles:
            sel.register(v.sock, selectors.EVENT_READ, v)
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        t0 = time.monotonic()
        ready.set()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                wake = math.inf
                if self.stepped:
                    self._serve_step()
                    timeout = None
                    for key, _ in sel.select(timeout):
                        self._on_ready(key)
                    continue
                with self._lock:
                    for v in self._vehicles:
                        cfg = v.cfg
                        dt = cfg.physics_dt_s
                        target = (now - t0) * cfg.speedup
                        emu = v.emu
                        self.late_s = max(self.late_s, target - emu.t_s - dt)
                        n = 0
                        while emu.t_s + dt <= target + 1e-9:
                            emu.step(dt)
                            n += 1
                            v.emit_due()
                        if n == 0:
                            v.emit_due()
                        wake = min(wake, t0 + (emu.t_s + dt) / cfg.speedup)
                    self.loop_passes += 1
                    self._cond.notify_all()
                timeout = max(0.0, wake - time.monotonic())
                for key, _ in sel.select(timeout):
                    self._on_ready(key)
        except BaseException as exc:  # keep the reason; tests and the CLI report it
            self.error = exc
            raise
        finally:
            sel.close()
            with self._lock:
                self._cond.notify_all()

    def _on_ready(self, key: selectors.SelectorKey) -> None:
        v = key.data
        if v is None:
            with contextlib.suppress(OSError):
                self._wake_r.recv(64)
            return
        self._drain(v)

    def _serve_step(self) -> None:
        """Stepped clock: carry out the pending :meth:`step` request, if any."""
        with self._lock:
            req, self._step_req = self._step_req, None
        if req is None:
            return
        n, seq, done = req
        for v in self._vehicles:  # what was sent before the step acts on it
            self._drain(v)
        with self._lock:
            for v in self._vehicles:
                dt = v.cfg.physics_dt_s
                for _ in range(n):
                    v.emu.step(dt)
                    v.emit_due()
                if n == 0:
                    v.emit_due()
                t_ms = int(v.emu.t_s * 1000.0) & 0xFFFFFFFF  # as build() stamps
                v.send(mav.MAVLink_named_value_int_message(t_ms, LOCKSTEP_NAME.encode(), seq))
            self.loop_passes += 1
            self._cond.notify_all()
        done.set()

    def _drain(self, v: _Vehicle) -> None:
        for _ in range(256):
            try:
                data, addr = v.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable from a peer that went away
                continue
            with self._lock:
                v.receive(data, addr, time.monotonic())
