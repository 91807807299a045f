"""One MAVLink connection to one vehicle: a background reader thread, command/ACK
matching, heartbeat-based link supervision, GCS heartbeats, .tlog recording and optional
MAVLink 2 signing.

Threading design: a single daemon thread owns the receive side.  It drains the socket
(``select`` with a 20 ms timeout), decodes, records, dispatches each message to the
listeners, resolves pending commands from COMMAND_ACK, runs the periodic jobs (GCS
heartbeat, the adapters' setpoint streams) and notices a heartbeat timeout.  Any thread may
send (a lock serialises writes and the MAVLink sequence/signing state).  Waiting is on a
condition variable notified after every processed message — never on sleeps.

Every URL pymavlink's ``mavlink_connection`` accepts works: ``udpout:127.0.0.1:14550``
(we speak first; what a SITL that "replies to peers it heard" needs), ``udpin:0.0.0.0:14550``,
``tcp:host:port``, ``/dev/ttyUSB0`` (with ``baud``).
"""

from __future__ import annotations

import contextlib
import os
import select
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from bridges.mavlink.signing import load_signing_key
from bridges.mavlink.vocabulary import (
    MAV_AUTOPILOT_INVALID,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    MAV_TYPE_GCS,
    result_name,
)
from uavform.errors import CommandRejectedError, InvalidValueError, LinkError

MAX_PENDING_PER_COMMAND = 32


def command_name(command: int) -> str:
    """MAV_CMD_* name of a command id (the number if unknown)."""
    enum = mavlink2.enums.get("MAV_CMD", {})
    entry = enum.get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


@dataclass(frozen=True, slots=True)
class LinkConfig:
    url: str
    baud: int = 57600
    source_system: int = 255
    source_component: int = 190  # MAV_COMP_ID_MISSIONPLANNER
    target_system: int | None = None  # None: the first vehicle heard
    target_component: int = 1
    heartbeat_timeout_s: float = 3.0
    gcs_heartbeat_hz: float = 1.0
    tlog_path: str | None = None
    signing_key_file: str | None = None
    signing_link_id: int = 0

    def __post_init__(self) -> None:
        if not self.url:
            raise InvalidValueError("url", self.url, "a pymavlink connection string")
        for name in ("source_system", "source_component", "target_component"):
            v = getattr(self, name)
            if not 1 <= v <= 255:
                raise InvalidValueError(name, v, "an integer in [1, 255]")
        if self.target_system is not None and not 1 <= self.target_system <= 255:
            raise InvalidValueError("target_system", self.target_system, "None or [1, 255]")
        if not self.heartbeat_timeout_s > 0.0:
            raise InvalidValueError("heartbeat_timeout_s", self.heartbeat_timeout_s, "> 0")
        if not self.gcs_heartbeat_hz > 0.0:
            raise InvalidValueError("gcs_heartbeat_hz", self.gcs_heartbeat_hz, "> 0")


class TlogWriter:
    """MAVProxy's .tlog: per message an 8-byte big-endian µs UNIX timestamp then the raw
    packet; both directions are recorded.  ``mavlogdump.py`` reads it."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._f = open(path, "wb")  # noqa: SIM115 - closed by close()
        self._lock = threading.Lock()
        self.count = 0

    def write(self, packet: bytes) -> None:
        usec = int(time.time() * 1.0e6) & ~3
        with self._lock:
            if self._f.closed:
                return
            self._f.write(struct.pack(">Q", usec) + bytes(packet))
            self.count += 1

    def close(self) -> None:
        with self._lock:
            self._f.close()


class PendingCommand:
    """A COMMAND_LONG / COMMAND_INT waiting for its COMMAND_ACK."""

    __slots__ = (
        "acked_local_s",
        "command",
        "done",
        "result",
        "result_param2",
        "sent_local_s",
        "waited",
    )

    def __init__(self, command: int, sent_local_s: float, waited: bool = True) -> None:
        self.command = command
        self.waited = waited
        self.done = threading.Event()
        self.result: int | None = None
        self.result_param2 = 0
        self.sent_local_s = sent_local_s
        self.acked_local_s: float | None = None

    @property
    def name(self) -> str:
        return command_name(self.command)


MessageListener = Callable[[object, float], None]


class MavlinkLink:
    """A connection to one vehicle (see the module docstring for the threading design)."""

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self.target_system = config.target_system
        self.target_component = config.target_component
        self._conn = mavutil.mavlink_connection(
            config.url,
            baud=config.baud,
            source_system=config.source_system,
            source_component=config.source_component,
        )
        # Always speak MAVLink 2 (needed for signing and for COMMAND_INT extensions),
        # whatever pymavlink's process-global MAVLINK20 setting is.
        mav = mavlink2.MAVLink(
            self._conn, srcSystem=config.source_system, srcComponent=config.source_component
        )
        mav.robust_parsing = True
        self._conn.mav = mav
        self._conn.WIRE_PROTOCOL_VERSION = "2.0"
        self._conn.first_byte = False
        self.mav = mav
        self.signing_key: bytes | None = None
        if config.signing_key_file is not None:
            self.signing_key = load_signing_key(config.signing_key_file)
            self._conn.setup_signing(
                self.signing_key, sign_outgoing=True, link_id=config.signing_link_id
            )
        self.tlog = TlogWriter(config.tlog_path) if config.tlog_path else None
        if self.tlog is not None:
            mav.send_callback = self._log_sent
            mav.send_callback_args = ()
            mav.send_callback_kwargs = {}
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._pending: dict[int, deque[PendingCommand]] = {}
        self._listeners: list[MessageListener] = []
        self._periodic: list[list] = []  # [period_s, next_due_s, fn]
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.last_heartbeat_local_s: float | None = None
        #: liveness judged by the caller (a stepped SITL: its barrier and its process), not
        #: by wall time since the last HEARTBEAT — between steps the vehicle's clock stands
        #: still for as long as the caller takes
        self.externally_paced = False
        self.link_lost = threading.Event()
        self.messages_received = 0
        self.bad_packets = 0
        self.rx_counts: dict[str, int] = {}
        self.error: BaseException | None = None
        #: called (reader thread) with a PendingCommand sent with ``wait=False`` whose ACK
        #: was not ACCEPTED — how streamed commands surface their rejections
        self.on_async_rejection: Callable[[PendingCommand], None] | None = None
        self.add_periodic(1.0 / config.gcs_heartbeat_hz, self._send_gcs_heartbeat)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(
            target=self._run, name=f"mavlink-{self.config.url}", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            self._conn.close()
        if self.tlog is not None:
            self.tlog.close()
        with self._cond:
            for q in self._pending.values():
                for p in q:
                    p.done.set()
            self._cond.notify_all()

    def __enter__(self) -> MavlinkLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- subscription ----------------------------------------------------------------
    def add_listener(self, fn: MessageListener) -> None:
        """``fn(msg, local_rx_s)`` is called in the reader thread for every message from
        the target vehicle."""
        self._listeners.append(fn)

    def add_periodic(self, period_s: float, fn: Callable[[float], None]) -> None:
        """Run ``fn(now_s)`` in the reader thread every ``period_s`` seconds."""
        self._periodic.append([period_s, 0.0, fn])

    # -- state -----------------------------------------------------------------------
    @property
    def link_alive(self) -> bool:
        t = self.last_heartbeat_local_s
        if t is None:
            return False
        return self.externally_paced or time.monotonic() - t < self.config.heartbeat_timeout_s

    def note_alive(self) -> None:
        """Count the vehicle as heard from now (a stepped SITL's end-of-step barrier is its
        liveness signal: between steps its clock, and so its HEARTBEAT, stands still)."""
        self.last_heartbeat_local_s = time.monotonic()

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (on received messages) until ``predicate()`` is true; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._stop.is_set():
                    return predicate()
                self._cond.wait(min(remaining, 0.1))
        return True

    def wait_heartbeat(self, timeout_s: float) -> None:
        if not self.wait_until(lambda: self.last_heartbeat_local_s is not None, timeout_s):
            hint = ""
            if self.signing_key is None:
                hint = " (if the vehicle requires MAVLink 2 signing, give signing_key_file)"
            raise LinkError(f"{self.config.url}: no vehicle HEARTBEAT within {timeout_s} s{hint}")

    # -- sending ---------------------------------------------------------------------
    def send(self, msg: object) -> None:
        with self._send_lock:
            self.mav.send(msg)  # type: ignore[arg-type]

    def _log_sent(self, msg: object) -> None:
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())  # type: ignore[attr-defined]

    def _send_gcs_heartbeat(self, now_s: float) -> None:
        self.send(self.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4))

    def _register(self, command: int, waited: bool) -> PendingCommand:
        p = PendingCommand(command, time.monotonic(), waited)
        with self._cond:
            q = self._pending.setdefault(command, deque())
            q.append(p)
            while len(q) > MAX_PENDING_PER_COMMAND:  # ACKs lost: forget the oldest
                q.popleft().done.set()
        return p

    def command_long(
        self,
        command: int,
        *params: float,
        confirmation: int = 0,
        wait: bool = True,
        timeout_s: float = 1.0,
        retries: int = 2,
    ) -> PendingCommand:
        """Send COMMAND_LONG (params p1..p7) and, with ``wait``, return once ACKed
        (raises :class:`CommandRejectedError` if not ACCEPTED, :class:`LinkError` if no ACK
        after ``retries`` re-sends)."""
        p7 = [float(x) for x in params] + [0.0] * (7 - len(params))

        def build(conf: int) -> object:
            return self.mav.command_long_encode(
                self._tsys(), self.target_component, command, conf, *p7
            )

        return self._command(command, build, confirmation, wait, timeout_s, retries)

    def command_int(
        self,
        command: int,
        frame: int = 0,
        p1: float = 0.0,
        p2: float = 0.0,
        p3: float = 0.0,
        p4: float = 0.0,
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
        *,
        wait: bool = True,
        timeout_s: float = 1.0,
        retries: int = 2,
    ) -> PendingCommand:
        """Send COMMAND_INT; same ACK handling as :meth:`command_long`."""

        def build(conf: int) -> object:
            return self.mav.command_int_encode(
                self._tsys(),
                self.target_component,
                frame,
                command,
                0,
                0,
                p1,
                p2,
                p3,
                p4,
                int(x),
                int(y),
                float(z),
            )

        return self._command(command, build, 0, wait, timeout_s, retries)

    def _tsys(self) -> int:
        return self.target_system or 1

    def _command(self, command, build, confirmation, wait, timeout_s, retries) -> PendingCommand:
        attempt = 0
        while True:
            p = self._register(command, wait)
            self.send(build(confirmation + attempt))
            if not wait:
                return p
            if self._wait_ack(p, timeout_s):
                break
            self._forget(p)
            if attempt >= retries or self._stop.is_set():
                hint = (
                    ""
                    if self.signing_key
                    else " (a vehicle with signing on ignores unsigned commands)"
                )
                raise LinkError(
                    f"{command_name(command)}: no COMMAND_ACK after {attempt + 1} tries of "
                    f"{timeout_s} s{hint}"
                )
            attempt += 1
        if p.result != MAV_RESULT_ACCEPTED:
            raise CommandRejectedError(
                f"{p.name} ({command}) rejected: {result_name(p.result)} ({p.result})",
                command,
                p.result,
            )
        return p

    def _wait_ack(self, p: PendingCommand, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or not p.done.wait(remaining):
                return False
            if p.result == MAV_RESULT_IN_PROGRESS:  # keep waiting for the final result
                p.done.clear()
                with self._cond:
                    self._pending.setdefault(p.command, deque()).appendleft(p)
                continue
            return p.result is not None

    def _forget(self, p: PendingCommand) -> None:
        with self._cond:
            q = self._pending.get(p.command)
            if q is not None and p in q:
                q.remove(p)

    # -- receiving -------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._poll(0.02)
        except Exception as exc:  # a dead socket ends the link, visibly
            self.error = exc
            self.link_lost.set()
            with self._cond:
                self._cond.notify_all()

    def _poll(self, timeout_s: float) -> None:
        fd = getattr(self._conn, "fd", None)
        if fd is not None:
            with contextlib.suppress(OSError, ValueError):
                select.select([fd], [], [], timeout_s)
        else:
            self._conn.select(timeout_s)
        got = False
        while not self._stop.is_set():
            msg = self._conn.recv_msg()
            if msg is None:
                break
            got = True
            self._handle(msg, time.monotonic())
        now = time.monotonic()
        for job in self._periodic:
            period, due, fn = job
            if now >= due:
                nxt = due + period
                job[1] = nxt if nxt > now else now + period  # late: skip, don't burst
                fn(now)
        t = self.last_heartbeat_local_s
        lost = t is not None and now - t >= self.config.heartbeat_timeout_s
        if lost and not self.link_lost.is_set():
            self.link_lost.set()
            got = True
        if got:
            with self._cond:
                self._cond.notify_all()

    def _handle(self, msg, now_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.bad_packets += 1
            return
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            if msg.type == MAV_TYPE_GCS or msg.autopilot == MAV_AUTOPILOT_INVALID:
                return
            if self.target_system is None:
                self.target_system = src
                self.target_component = msg.get_srcComponent()
            if src == self.target_system:
                self.last_heartbeat_local_s = now_s
                self.link_lost.clear()
        if self.target_system is None or src != self.target_system:
            return
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        self.messages_received += 1
        self.rx_counts[mtype] = self.rx_counts.get(mtype, 0) + 1
        if mtype == "COMMAND_ACK":
            with self._cond:
                q = self._pending.get(msg.command)
                p = q.popleft() if q else None
            if p is not None:
                p.result = msg.result
                p.result_param2 = getattr(msg, "result_param2", 0)
                p.acked_local_s = now_s
                p.done.set()
                if (
                    not p.waited
                    and p.result not in (MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS)
                    and self.on_async_rejection is not None
                ):
                    self.on_async_rejection(p)
        for fn in self._listeners:
            fn(msg, now_s)
