"""JSBSim aircraft stepped by worker processes, in lockstep with the fleet loop.

JSBSim's ``FGFDMExec.run`` holds the GIL, so a fleet's aircraft cannot be stepped in
parallel by threads; they can by processes.  :class:`JsbsimWorker` is one forked process
owning some of the fleet's aircraft (:class:`~sim.jsbsim.vehicle.JsbsimVehicle`, built in
the worker); the fleet loop sees each of them as a :class:`RemoteJsbsimVehicle`, the same
:class:`~uavform.autopilot.HoldingAutopilot` port.  Every tick: as soon as the last of a
worker's aircraft has been sent its command of the tick, :meth:`JsbsimWorker.post` hands
the worker those commands (shared memory and a wake-up; the runner gives the workers the
aircraft that come first in the leader-before-follower order, so a worker steps them while
the fleet loop still runs the later followers' agents, and this process its own aircraft);
at the end of the tick (:class:`~uavform.app.runner.LockstepClock`)
:meth:`JsbsimWorker.collect` takes every remote aircraft's new state and airframe row.
Until then the fleet loop sees the states of the tick.  A worker does to each of its
aircraft exactly what the in-process path does (``send``, ``begin_period``, ``run_period``,
``end_period``; the aircraft are independent) and hands back the doubles it computed, so a
run's results are the same to the bit.

Faults end the run cleanly: a worker that dies (or fails) raises :class:`WorkerError` in the
fleet loop at the tick it was needed; Ctrl-C and SIGTERM are the parent's (a worker ignores
SIGINT — a terminal sends it to the whole process group — and is ended by its parent);
:meth:`JsbsimWorker.close` (the runner's ``finally``) tells the worker to stop, which ends
its loop, and reaps it, killing it if it has not ended within 2 s.  A worker also dies
with its parent (``PR_SET_PDEATHSIG``) if the parent is killed outright.

Workers are forked (after the parent's imports: no start-up cost, the aircraft built in
parallel); the platform must offer ``fork`` (Linux does).
"""

from __future__ import annotations

import contextlib
import mmap
import multiprocessing
import os
import pickle
import select
import signal
from collections.abc import Sequence
from typing import Any

from sim.jsbsim.fdm import _aircraft_root_with_autopilot, available_aircraft
from sim.jsbsim.vehicle import crashed_error, state_of
from sim.jsbsim.worker_process import (
    _FAILED,
    _SEQ,
    _SIGNALS,
    _STEP,
    _STOP,
    COMMAND_DOUBLES,
    REPLY_DOUBLES,
    Builder,
    _await,
    _Layout,
    _serve,
)
from uavform.autopilot import AutopilotMode
from uavform.errors import InvalidValueError, UavformError
from uavform.types import NO_SATURATION, HoldCommand, Saturation, VehicleLimits, VehicleState

#: how long :meth:`JsbsimWorker.close` waits for a worker to end before killing it
CLOSE_TIMEOUT_S = 2.0


class WorkerError(UavformError, RuntimeError):
    """A worker process stepping some of the fleet's aircraft died or failed."""


def fork_available() -> bool:
    return "fork" in multiprocessing.get_all_start_methods()


def usable_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def idle_cpus() -> int:
    """CPUs to step aircraft on (``workers = "auto"``): the usable CPUs the last minute's
    load average left idle, at least 1 (this process); a CPU counts when at least 3/4 of
    it was.  Processes in lockstep gain only from a CPU of their own: sharing one with
    other work, each waits for the other (docs/jsbsim.md: on this 2-core machine, 10
    aircraft in 2 processes ran 1.3-1.4x as fast as in 1 with the other CPU idle, 0.4-0.9x
    with other work on it)."""
    cpus = usable_cpus()
    try:
        load = os.getloadavg()[0]
    except OSError:
        return 1
    return max(1, min(cpus, int(cpus - load + 0.25)))


def partition(n: int, processes: int) -> list[range]:
    """``n`` aircraft (in order) in ``processes`` contiguous shares (at most one per
    aircraft), as equal as can be, the larger ones first."""
    if processes < 1:
        raise InvalidValueError("processes", processes, ">= 1")
    processes = min(processes, max(1, n))
    size, extra = divmod(n, processes)
    shares, start = [], 0
    for p in range(processes):
        stop = start + size + (p < extra)
        shares.append(range(start, stop))
        start = stop
    return shares


def prepare_aircraft(settings: Sequence[Any]) -> None:
    """Make this process's private aircraft copies (inner loops in JSBSim) before forking:
    the workers inherit and share them, and the parent removes them at its exit (a worker's
    own copy would outlive it — a worker ends without ``atexit``)."""
    for s in settings:
        if s.inner_loops == "jsbsim" and s.aircraft in available_aircraft():
            _aircraft_root_with_autopilot(s.aircraft)


class RemoteJsbsimVehicle:
    """A :class:`JsbsimVehicle` stepped by a :class:`JsbsimWorker`, as the fleet loop sees
    it: the commands are clipped here (the saturation is the loop's), the state and the
    airframe row are the worker's numbers of the last tick, built as the in-process vehicle
    builds them (:func:`~sim.jsbsim.vehicle.state_of`)."""

    def __init__(
        self, vid: str, limits: VehicleLimits, aircraft: str, initial_command: HoldCommand
    ) -> None:
        #: the worker stepping it (:class:`JsbsimWorker` sets it)
        self.worker: JsbsimWorker | None = None
        self.vid = vid
        self.limits = limits
        self.aircraft = aircraft
        self._cmd = initial_command
        self.last_saturation = NO_SATURATION
        self._fields: tuple[float, ...] = ()
        self._airframe: tuple[float, ...] = ()
        self._state: VehicleState | None = None
        self._crashed = False

    def _load(self, values: tuple[float, ...], i: int) -> None:
        self._fields = values[i : i + 10]
        self._airframe = values[i + 10 : i + 18]
        self._crashed = values[i + 18] != 0.0
        self._state = None

    # -- HoldingAutopilot -----------------------------------------------------------
    @property
    def mode(self) -> AutopilotMode:
        return AutopilotMode.FAILSAFE if self._crashed else AutopilotMode.HOLD

    @property
    def link_alive(self) -> bool:
        return True

    def send(self, cmd: HoldCommand) -> Saturation:
        """The tick's command (one a tick: the worker's aircraft are sent theirs as soon as
        the last of them has one)."""
        clipped, sat = self.limits.clamp(cmd)
        w = self.worker
        if w is not None:
            if w._posted:
                raise WorkerError(
                    f"vehicle {self.vid}: a second command in one tick (its worker has "
                    "already been sent the tick's)"
                )
            self._cmd = clipped
            w._unsent -= 1
            if not w._unsent:
                w._all_sent()
        else:
            self._cmd = clipped
        self.last_saturation = sat
        return sat

    @property
    def command(self) -> HoldCommand:
        return self._cmd

    def reference_state(self) -> VehicleState:
        return self.latest_state()

    def latest_state(self) -> VehicleState:
        st = self._state
        if st is None:
            st = self._state = state_of(self._fields)
        return st

    # -- lockstep -----------------------------------------------------------------
    def check_flying(self) -> None:
        if self._crashed:
            raise crashed_error(self.aircraft)

    def airframe_sample(self) -> tuple[float, ...]:
        return self._airframe

    def airframe_row(self, vid: str = "") -> tuple[float | str, ...]:
        return (self._fields[0], vid, *self._airframe)


#: (index in the scenario, builder) of each aircraft a worker owns


class JsbsimWorker:
    """One worker process: builds its aircraft (``builders``), then advances them one
    control period per :meth:`post`, answering each with their new states
    (:meth:`collect`).  ``vehicles``: the fleet loop's side of each, in the same order.
    ``periods``: the control periods of the run (the last tick advances nothing: no
    aircraft is posted more often).  ``inherited``: what the parent holds of the other
    workers (file descriptors), closed in the child.

    Transport: the set-up (the initial states, a construction failure) and any failure
    go over a pipe; the ticks through shared memory (the commands, the states, each area
    followed by its sequence number), each side woken by an eventfd.  Not a pipe or a
    socket for the ticks: their wake-ups are "sync" (the waker is taken to sleep next), so
    Linux puts the woken worker on the waker's CPU — measured, the parent and its worker
    then shared one CPU every tick and were slower than one process; an eventfd wakes the
    worker where it last ran.  Each side first polls the other's sequence number for up to
    :data:`~sim.jsbsim.worker_process.SPIN_S` (yielding the CPU between polls) and only
    then sleeps on its eventfd: waking a sleeping CPU cost this virtual machine ≈ 0.2-0.4 ms
    of CPU a tick.  (The writer stores an area, then its sequence number, then signals the
    eventfd — cheap with no one asleep on it; the reader reads the number, then the area:
    in order on x86's total store order, so the polling is on x86 only.)"""

    def __init__(
        self,
        builders: Sequence[Builder],
        vehicles: Sequence[RemoteJsbsimVehicle],
        periods: int,
        inherited: Sequence[int] = (),
    ) -> None:
        if len(builders) != len(vehicles) or not vehicles:
            raise InvalidValueError("vehicles", len(vehicles), f"{len(builders)} (>= 1)")
        self.vehicles = list(vehicles)
        self.indices = [i for i, _ in builders]
        for veh in self.vehicles:
            veh.worker = self
        n = len(vehicles)
        #: periods still to post; whether this tick's is posted; its vehicles not yet sent
        #: their command of the tick
        self._periods = periods
        self._seq = 0  # ticks posted (the command area's sequence number)
        self._posted = False
        self._unsent = n
        self._layout = layout = _Layout(n)
        self._shm = mmap.mmap(-1, layout.size)  # shared with the child (MAP_SHARED)
        self._wake_worker = os.eventfd(0)
        self._wake_parent = os.eventfd(0, os.EFD_NONBLOCK)
        ctx = multiprocessing.get_context("fork")
        self.conn, child = ctx.Pipe(duplex=True)
        #: what the parent holds of this worker, for the workers forked after it to close
        self.fds = (self.conn.fileno(), self._wake_worker, self._wake_parent)
        self.process = ctx.Process(
            target=_serve,
            args=(child, list(builders), [*inherited, self.conn.fileno()], os.getpid(),
                  self._shm, self._wake_worker, self._wake_parent),
            name="uavform-jsbsim-" + ",".join(v.vid for v in vehicles),
            daemon=True,
        )  # fmt: skip
        # a signal between the fork and the child's handlers would hit the child as the
        # parent's (KeyboardInterrupt): blocked across the fork, pending in the parent
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
        try:
            self.process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
            child.close()
        self.pid = self.process.pid
        self._sentinel = self.process.sentinel

    def ready(self) -> tuple[int, BaseException] | None:
        """Wait for the aircraft to be built; their initial states, or the first one's
        failure (its scenario index, the error its construction raised)."""
        data = self._receive()
        if data[:1] == _FAILED:
            return self._failure(data)
        self._load()
        return None

    @property
    def posted(self) -> bool:
        """Whether the tick's commands have gone (:meth:`post`) and not been answered."""
        return self._posted

    def _all_sent(self) -> None:
        """Every aircraft of the worker has its command of the tick: post it now, unless it
        is the run's last tick or one of them has crashed (the tick's end raises)."""
        if self._periods > 0 and not any(v._crashed for v in self.vehicles):
            self.post()

    def post(self) -> None:
        """Send the tick's commands: the worker advances its aircraft one control period."""
        if self._posted:
            raise WorkerError(f"{self._who()}: posted twice in one tick")
        self._posted = True
        self._periods -= 1
        values: list[float] = []
        for veh in self.vehicles:
            c = veh._cmd
            values += (c.speed_mps, c.turn_rate_rad_s, c.alt_m)
        layout, shm = self._layout, self._shm
        layout.commands.pack_into(shm, 0, _STEP, *values)
        self._seq += 1
        _SEQ.pack_into(shm, layout.cseq_at, self._seq)
        os.eventfd_write(self._wake_worker, 1)

    def collect(self) -> None:
        """Receive the aircraft's new states and airframe rows (after :meth:`post`)."""
        _await(self._shm, self._layout.rseq_at, self._seq, self._wait)
        if self._shm[self._layout.reply_at]:  # the worker failed: why, on the pipe
            raise self._failure(self._receive())[1]
        self._load()
        self._posted = False
        self._unsent = len(self.vehicles)

    def close(self) -> None:
        """End the worker (told to stop: it leaves its loop) and reap it; killed if it has
        not ended within :data:`CLOSE_TIMEOUT_S`."""
        p = self.process
        if p.pid is not None and p.exitcode is None:
            with contextlib.suppress(OSError, ValueError):
                self._shm[0] = _STOP
                self._seq += 1
                _SEQ.pack_into(self._shm, self._layout.cseq_at, self._seq)
                os.eventfd_write(self._wake_worker, 1)
            p.join(CLOSE_TIMEOUT_S)
            if p.exitcode is None:
                p.kill()
                p.join()
        for fd in (self._wake_worker, self._wake_parent):
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(OSError):
            self.conn.close()
        self._shm.close()
        if p.pid is not None:
            p.close()

    # -- internals ------------------------------------------------------------------
    def _wait(self) -> None:
        """Sleep until the worker signals (maybe an answer polled already), or ends (then
        :meth:`_lost`)."""
        ready, _, _ = select.select([self._wake_parent, self._sentinel], [], [])
        if self._wake_parent not in ready:
            raise self._lost()
        os.eventfd_read(self._wake_parent)

    def _receive(self) -> bytes:
        """A message on the pipe (the set-up, a failure); the worker's end is a loss."""
        try:
            return self.conn.recv_bytes()
        except (EOFError, OSError):
            raise self._lost() from None

    def _failure(self, data: bytes) -> tuple[int, BaseException]:
        """A failure the worker sent (:func:`_describe`): an ``InvalidValueError`` as it
        was raised there, anything else as a :class:`WorkerError` naming it."""
        index, cls, field, value, allowed = pickle.loads(data[1:])
        if cls is None:
            return index, WorkerError(f"{self._who()} failed: {field}")
        return index, cls(field, value, allowed)

    def _load(self) -> None:
        values = self._layout.reply.unpack_from(self._shm, self._layout.reply_at)
        i = 1
        for veh in self.vehicles:
            veh._load(values, i)
            i += REPLY_DOUBLES

    def _who(self) -> str:
        return f"JSBSim worker process {self.pid} ({', '.join(v.vid for v in self.vehicles)})"

    def _lost(self) -> WorkerError:
        p = self.process
        p.join(CLOSE_TIMEOUT_S)
        code = p.exitcode
        how = (
            "still running"
            if code is None
            else f"killed by signal {-code}"
            if code < 0
            else f"exit code {code}"
        )
        return WorkerError(f"{self._who()} ended during the run ({how})")


__all__ = [
    "COMMAND_DOUBLES",
    "REPLY_DOUBLES",
    "JsbsimWorker",
    "RemoteJsbsimVehicle",
    "WorkerError",
    "fork_available",
    "idle_cpus",
    "partition",
    "prepare_aircraft",
    "usable_cpus",
]
