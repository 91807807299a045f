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
import threading
import time
from collections.abc import Callable, Sequence
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl.config import GeoPoint, SitlConfig
from sim.sitl.endpoint import SitlStats, VehicleEndpoint
from sim.sitl.telemetry import LOCKSTEP_NAME
from uavform.errors import InvalidValueError
from uavform.types import VehicleState


class SitlVehicleHandle:
    """Thread-safe, read-only view of one SITL vehicle (see API.md)."""

    def __init__(self, server: SitlServer, v: VehicleEndpoint) -> None:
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
            return round(self._v.emu.t_s * 1000.0)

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
        self._vehicles: list[VehicleEndpoint] = []
        self._handles: dict[int, SitlVehicleHandle] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self.loop_passes = 0
        self.late_s = 0.0  # worst lag of the simulation behind real time (× speedup)
        self.stepped = False  # True from the first step(): vehicle time moves by steps only
        self._step_req: tuple[float, int, threading.Event] | None = None
        #: sysid -> vehicle seconds asked for but not yet stepped (less than a physics step)
        self._step_debt: dict[int, float] = {}
        self.error: BaseException | None = None

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        try:
            for cfg in self._configs:
                self._vehicles.append(VehicleEndpoint(cfg))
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
        (in whole physics steps: the remainder is carried to the next step, so vehicle time
        keeps up with the time asked for — a 0.05 s period on 0.02 s physics steps is 2, 3,
        2, 3, ... steps; 0 only re-sends the state): first every datagram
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
            self._step_req = (dt_s, seq, done)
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
                # the geodetic linearisation point too (it follows the path flown): the
                # reset state is encoded as it would be at a fresh start
                v.geo_ref = None
                v.geo_cache = (-1.0, (0.0, 0.0, 0.0))
            self._step_debt.clear()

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
        dt_s, seq, done = req
        for v in self._vehicles:  # what was sent before the step acts on it
            self._drain(v)
        with self._lock:
            for v in self._vehicles:
                dt = v.cfg.physics_dt_s
                owed = self._step_debt.get(v.cfg.sysid, 0.0) + dt_s
                n = math.floor(owed / dt + 1e-9)
                self._step_debt[v.cfg.sysid] = owed - n * dt
                for _ in range(n):
                    v.emu.step(dt)
                    v.emit_due()
                if n == 0:
                    v.emit_due()
                t_ms = round(v.emu.t_s * 1000.0) & 0xFFFFFFFF  # as build() stamps
                v.send(mav.MAVLink_named_value_int_message(t_ms, LOCKSTEP_NAME.encode(), seq))
            self.loop_passes += 1
            self._cond.notify_all()
        done.set()

    def _drain(self, v: VehicleEndpoint) -> None:
        for _ in range(256):
            try:
                data, addr = v.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable from a peer that went away
                continue
            with self._lock:
                v.receive(data, addr, time.monotonic())
