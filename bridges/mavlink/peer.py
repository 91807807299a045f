"""A minimal scripted MAVLink vehicle for adapter tests and benchmarks.

Not a simulator (``sim.sitl`` is): a unicycle with first-order speed / turn-rate lags and a
rate-limited altitude, enough to see commands take effect, that enforces the *protocol
rules* of one firmware:

* ``"px4"``: OFFBOARD (main mode 6) is DENIED unless setpoints arrived at ≥ 2 Hz for the
  last second; it drops to HOLD (main 4, sub 3) after 0.5 s without a setpoint.
* ``"arduplane"``: GUIDED_CHANGE_* FAILED outside GUIDED (15), DENIED on bad parameters
  (airspeed outside limits, altitude 0 or −1, heading outside [0, 360)); the heading target is
  flown with bank clip atan(p3/g).
* ``"ardurover"``: SET_POSITION_TARGET_LOCAL_NED velocity + yaw rate (type_mask 1479).

It listens on UDP 127.0.0.1:``port`` (0: OS-assigned, see :attr:`port`) and answers the
last peer it heard.  With ``signing_key`` it signs what it sends and ignores unsigned
messages (counted in :attr:`unsigned_rejected`).
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from bridges.mavlink import units
from bridges.mavlink.geodetic import GeoPoint, LocalFrame
from bridges.mavlink.vocabulary import (
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
)
from uavform.types import wrap_pi

GUIDED_CHANGE_COMMANDS = (
    MAV_CMD_GUIDED_CHANGE_SPEED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
)

G = 9.80665


class _Sink:
    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.addr: tuple[str, int] | None = None

    def write(self, buf: bytes) -> None:
        if self.addr is not None:
            with contextlib.suppress(OSError):
                self.sock.sendto(buf, self.addr)


class ScriptedVehicle:
    def __init__(
        self,
        firmware: str,
        home: GeoPoint,
        port: int = 0,
        sysid: int = 1,
        rate_hz: float = 25.0,
        rate_cap_hz: float = 50.0,
        signing_key: bytes | None = None,
        airborne: bool = False,
        speed_mps: float = 0.0,
        alt_m: float = 0.0,
        airspeed_limits: tuple[float, float] = (12.0, 35.0),
        tau_s: float = 0.3,
    ) -> None:
        if firmware not in ("px4", "arduplane", "ardurover"):
            raise ValueError(f"firmware: got {firmware!r}; allowed: px4, arduplane, ardurover")
        self.firmware = firmware
        self.frame = LocalFrame(home)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.sink = _Sink(self.sock)
        self.mav = mavlink2.MAVLink(self.sink, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.signing_key = signing_key
        self.unsigned_rejected = 0
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.sysid = sysid
        self.rate_hz = rate_hz
        self.rate_cap_hz = rate_cap_hz
        self.airspeed_limits = airspeed_limits
        self.tau_s = tau_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0 = time.monotonic()
        # vehicle state
        self.n = self.e = 0.0
        self.alt = alt_m
        self.psi = 0.0
        self.v = speed_mps
        self.w = 0.0
        self.armed = airborne
        guided = {"px4": 6 << 16, "arduplane": 15, "ardurover": 15}[firmware]
        self.custom_mode = guided if airborne else {"px4": (4 << 16) | (3 << 24)}.get(firmware, 0)
        # targets
        self.v_c = speed_mps
        self.w_c = 0.0
        self.h_c = alt_m
        self.hdg_target: tuple[float, float] | None = None
        self.last_setpoint_s = -1e9
        self.stream_since_s = 1e18  # start of the current unbroken (gaps ≤ 0.5 s) stream
        self.commands: list[tuple[int, int]] = []  # (command, result)
        self.rx_messages = 0

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> ScriptedVehicle:
        self._thread = threading.Thread(target=self._run, name="scripted-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.sock.close()

    def __enter__(self) -> ScriptedVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def guided_mode(self) -> int:
        return {"px4": 6 << 16, "arduplane": 15, "ardurover": 15}[self.firmware]

    def boot_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000.0)

    # -- loop ------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_tx = time.monotonic()
        next_hb = next_tx
        last = time.monotonic()
        while not self._stop.is_set():
            timeout = max(0.0, min(next_tx, next_hb) - time.monotonic())
            try:
                r, _, _ = select.select([self.sock], [], [], timeout)
            except (OSError, ValueError):
                return
            if r:
                self._receive()
            now = time.monotonic()
            self._step(now - last)
            last = now
            if now >= next_hb:
                next_hb = now + 1.0
                self._send_heartbeat_and_status()
            if now >= next_tx:
                next_tx += period
                if next_tx < now:
                    next_tx = now + period
                self._send_telemetry()

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            self.sink.addr = addr
            for byte_msg in self._parse(data):
                self._handle(byte_msg)

    def _parse(self, data: bytes):
        out = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:
            return out
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                if self.signing_key is not None:
                    self.unsigned_rejected += 1
                continue
            out.append(m)
        return out

    # -- dynamics --------------------------------------------------------------------
    def _step(self, dt: float) -> None:
        with self._lock:
            now = time.monotonic()
            offboard = self.firmware == "px4" and self.custom_mode == self.guided_mode
            if offboard and now - self.last_setpoint_s > 0.5:
                self.custom_mode = (4 << 16) | (3 << 24)  # AUTO.LOITER (hold)
            if self.firmware == "arduplane" and self.hdg_target is not None and self.v > 1.0:
                target, accel = self.hdg_target
                err = wrap_pi(target - self.psi)
                w_max = accel / max(self.v, 1.0)
                self.w_c = min(max(2.0 * err, -w_max), w_max)
            if not self.armed:
                return
            a = min(dt / self.tau_s, 1.0)
            self.v += a * (self.v_c - self.v)
            self.w += a * (self.w_c - self.w)
            self.psi = wrap_pi(self.psi + self.w * dt)
            self.n += self.v * math.cos(self.psi) * dt
            self.e += self.v * math.sin(self.psi) * dt
            climb = min(max(self.h_c - self.alt, -5.0 * dt), 5.0 * dt)
            self.alt += climb

    # -- telemetry -------------------------------------------------------------------
    def _send_heartbeat_and_status(self) -> None:
        mav = self.mav
        with self._lock:
            autopilot = 12 if self.firmware == "px4" else 3
            mtype = {"px4": 2, "arduplane": 1, "ardurover": 10}[self.firmware]
            base = 1 | (128 if self.armed else 0)
            mav.heartbeat_send(mtype, autopilot, base, self.custom_mode, 4 if self.armed else 3)
            bits = 0x10000000 | 0x200000
            mav.sys_status_send(bits, bits, bits, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
            lat, lon, alt = self.frame.from_local(self.n, self.e, self.alt)
            mav.gps_raw_int_send(
                self.boot_ms() * 1000,
                3,
                units.deg_to_deg_e7(lat),
                units.deg_to_deg_e7(lon),
                units.m_to_mm(alt),
                100,
                100,
                units.mps_to_cm_s(abs(self.v)),
                units.rad_to_heading_cdeg(self.psi),
                10,
            )

    def _send_telemetry(self) -> None:
        mav = self.mav
        with self._lock:
            t = self.boot_ms()
            lat, lon, alt = self.frame.from_local(self.n, self.e, self.alt)
            vn, ve = self.v * math.cos(self.psi), self.v * math.sin(self.psi)
            mav.attitude_send(t, 0.0, 0.0, self.psi, 0.0, 0.0, self.w)
            mav.global_position_int_send(
                t,
                units.deg_to_deg_e7(lat),
                units.deg_to_deg_e7(lon),
                units.m_to_mm(alt),
                units.m_to_mm(self.alt),
                units.mps_to_cm_s(vn),
                units.mps_to_cm_s(ve),
                0,
                units.rad_to_heading_cdeg(self.psi),
            )
            mav.vfr_hud_send(
                abs(self.v), abs(self.v), int(math.degrees(self.psi)) % 360, 50, self.alt, 0.0
            )

    # -- commands --------------------------------------------------------------------
    def _ack(self, command: int, result: int) -> None:
        self.commands.append((command, result))
        self.mav.command_ack_send(command, result)

    def _handle(self, m) -> None:
        self.rx_messages += 1
        t = m.get_type()
        with self._lock:
            if t in ("COMMAND_LONG", "COMMAND_INT"):
                self._command(m)
            elif t == "SET_POSITION_TARGET_LOCAL_NED":
                now = time.monotonic()
                self._note_setpoint(now)
                if self.custom_mode == self.guided_mode and m.type_mask == 1479:
                    self.v_c = math.copysign(
                        math.hypot(m.vx, m.vy), m.vx if m.coordinate_frame == 8 else 1.0
                    )
                    self.w_c = m.yaw_rate
                    if m.vz != 0.0:
                        self.h_c = self.alt - m.vz
            elif t == "SET_ATTITUDE_TARGET":
                now = time.monotonic()
                self._note_setpoint(now)

    def _note_setpoint(self, now: float) -> None:
        if now - self.last_setpoint_s > 0.5:
            self.stream_since_s = now
        self.last_setpoint_s = now

    def _command(self, m) -> None:
        c = m.command
        p1, p2, p3 = m.param1, m.param2, m.param3
        guided = self.custom_mode == self.guided_mode
        if c == 511:  # SET_MESSAGE_INTERVAL
            hz = 1e6 / p2 if p2 > 0 else 0
            if hz > self.rate_cap_hz:
                return self._ack(c, 2)
            if hz > 0:
                self.rate_hz = hz
            return self._ack(c, 0)
        if c == 400:  # arm
            self.armed = p1 == 1.0
            return self._ack(c, 0)
        if c == 176:  # DO_SET_MODE
            if self.firmware == "px4":
                mode = (int(p2) << 16) | (int(p3) << 24)
                if mode == self.guided_mode:
                    now = time.monotonic()
                    streaming = now - self.last_setpoint_s <= 0.5
                    if not streaming or now - self.stream_since_s < 1.0:
                        return self._ack(c, 2)  # no offboard signal (≥ 2 Hz for > 1 s) yet
            else:
                mode = int(p2)
            self.custom_mode = mode
            self.hdg_target = None
            self._ack(c, 0)
            self._send_heartbeat_unlocked()
            return None
        if c in GUIDED_CHANGE_COMMANDS and self.firmware == "arduplane":
            if not guided:
                return self._ack(c, 4)
            if c == MAV_CMD_GUIDED_CHANGE_SPEED:
                lo, hi = self.airspeed_limits
                if int(p1) != 0 or not lo <= p2 <= hi:
                    return self._ack(c, 2)
                self.v_c = p2
            elif c == MAV_CMD_GUIDED_CHANGE_ALTITUDE:
                z = m.z if m.get_type() == "COMMAND_INT" else m.param7
                if z in (0.0, -1.0):
                    return self._ack(c, 2)
                self.h_c = z
            else:
                if not 0.0 <= p2 < 360.0 or int(p1) not in (0, 1):
                    return self._ack(c, 2)
                self.hdg_target = (wrap_pi(math.radians(p2)), max(p3, 0.05))
            return self._ack(c, 0)
        return self._ack(c, 3)

    def _send_heartbeat_unlocked(self) -> None:
        autopilot = 12 if self.firmware == "px4" else 3
        mtype = {"px4": 2, "arduplane": 1, "ardurover": 10}[self.firmware]
        self.mav.heartbeat_send(
            mtype, autopilot, 1 | (128 if self.armed else 0), self.custom_mode, 4
        )
