"""One SITL vehicle's MAVLink endpoint: its UDP socket and peers, the parsing of what it
receives (robust: every bad datagram counted), the command handlers in front of its
firmware emulator, and its telemetry (:mod:`sim.sitl.telemetry`)."""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mav

from bridges.mavlink.vocabulary import (
    TYPEMASK_POSITION_IGNORE,
    TYPEMASK_VELOCITY_IGNORE,
    TYPEMASK_YAW_IGNORE,
    TYPEMASK_YAW_RATE_IGNORE,
)
from sim.sitl.config import Firmware, SitlConfig
from sim.sitl.firmware import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    Command,
    Emulator,
    command_long_as_int,
    make_emulator,
)
from sim.sitl.telemetry import (
    AUTOPILOT_VERSION,
    DEFAULT_STREAMED,
    HEARTBEAT,
    MAX_PEERS,
    REQUESTABLE,
    SIGNING_EPOCH_S,
    STREAM_GROUPS,
    STREAMABLE,
    TARGETED,
    TelemetryEncoder,
)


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


class VehicleEndpoint(TelemetryEncoder):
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
        if tm & TYPEMASK_POSITION_IGNORE != TYPEMASK_POSITION_IGNORE:
            used += [m.x, m.y, m.z]
        if tm & TYPEMASK_VELOCITY_IGNORE != TYPEMASK_VELOCITY_IGNORE:
            used += [m.vx, m.vy, m.vz]
        if not tm & TYPEMASK_YAW_IGNORE:
            used.append(m.yaw)
        if not tm & TYPEMASK_YAW_RATE_IGNORE:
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


_HANDLERS: dict[str, Callable[[VehicleEndpoint, Any], None]] = {
    "COMMAND_LONG": VehicleEndpoint.on_command_long,
    "COMMAND_INT": VehicleEndpoint.on_command_int,
    "SET_MODE": VehicleEndpoint.on_set_mode,
    "REQUEST_DATA_STREAM": VehicleEndpoint.on_request_data_stream,
    "SET_ATTITUDE_TARGET": VehicleEndpoint.on_set_attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": VehicleEndpoint.on_set_position_target_local_ned,
    "PARAM_REQUEST_LIST": VehicleEndpoint.on_param_request_list,
    "PARAM_REQUEST_READ": VehicleEndpoint.on_param_request_read,
    "PARAM_SET": VehicleEndpoint.on_param_set,
    "MISSION_REQUEST_LIST": VehicleEndpoint.on_mission_request_list,
}
