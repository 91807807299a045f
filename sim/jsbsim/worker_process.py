"""The worker process of :mod:`sim.jsbsim.workers`, and the shared memory both sides use.

The parent posts each tick's commands in the command area (an opcode, then
:data:`COMMAND_DOUBLES` an aircraft) and bumps its sequence number; the worker (:func:`_serve`,
forked) steps its aircraft and answers in the reply area (a status, then
:data:`REPLY_DOUBLES` an aircraft) with its own sequence number.  Each side polls the other's
number for :data:`SPIN_S`, then sleeps on an eventfd the other signals after every store
(:func:`_await`).  A failure travels on the pipe, pickled (:func:`_describe`).  Split from
:mod:`sim.jsbsim.workers`, which re-exports the public names.
"""

from __future__ import annotations

import contextlib
import ctypes
import mmap
import os
import pickle
import platform
import signal
import struct
import time
from collections.abc import Callable
from multiprocessing.connection import Connection

from sim.jsbsim.vehicle import JsbsimVehicle
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand

#: doubles a worker sends per aircraft and tick: the state's 10 fields
#: (:meth:`JsbsimVehicle.state_fields`), the airframe row's 8 values
#: (:meth:`JsbsimVehicle.airframe_sample`), crashed (0 or 1)
REPLY_DOUBLES = 19
#: doubles the parent sends per aircraft and tick: the command (speed, turn rate, altitude)
COMMAND_DOUBLES = 3
_FAILED = b"\x01"  # a pipe message that starts with it is a pickled failure
_STEP, _STOP = 1, 2  # the command area's opcode
#: how long a side polls the shared memory for the other's answer before it sleeps on its
#: eventfd (a tick's gap is ≈ 0.3-0.5 ms); 0 on CPUs that may reorder stores (below)
SPIN_S = 1e-3 if platform.machine().lower() in ("x86_64", "amd64", "i386", "i686") else 0.0
_SEQ = struct.Struct("<Q")
_SIGNALS = {signal.SIGINT, signal.SIGTERM}


#: an aircraft to build in the worker: (its index in the fleet, its builder)
Builder = tuple[int, Callable[[], JsbsimVehicle]]


class _Layout:
    """The shared memory of a worker of ``n`` aircraft: the command area (an opcode, then
    :data:`COMMAND_DOUBLES` an aircraft), the reply area (a status, 0 or failed, then
    :data:`REPLY_DOUBLES` an aircraft), the sequence numbers of the two (the ticks posted,
    the ticks answered)."""

    def __init__(self, n: int) -> None:
        self.commands = struct.Struct(f"<B{COMMAND_DOUBLES * n}d")
        self.reply = struct.Struct(f"<B{REPLY_DOUBLES * n}d")
        line = 64  # each area and each sequence number on its own cache lines
        self.reply_at = -(-self.commands.size // line) * line
        self.cseq_at = -(-(self.reply_at + self.reply.size) // line) * line
        self.rseq_at = self.cseq_at + line
        self.size = self.rseq_at + line


def _await(shm: mmap.mmap, at: int, seq: int, sleep: Callable[[], None]) -> None:
    """Until the sequence number at ``at`` is ``seq``: polled for :data:`SPIN_S`, then
    ``sleep`` (on the eventfd the other side signals after every store) between checks."""
    unpack, clock, deadline = _SEQ.unpack_from, time.perf_counter, 0.0
    while unpack(shm, at)[0] != seq:
        if not deadline:
            deadline = clock() + SPIN_S
        elif clock() > deadline:
            sleep()
        else:
            os.sched_yield()


def _describe(index: int, e: BaseException) -> bytes:
    """A construction failure, as :meth:`JsbsimWorker.ready` rebuilds it."""
    if isinstance(e, InvalidValueError):
        with contextlib.suppress(Exception):
            return pickle.dumps((index, type(e), e.field, e.value, e.allowed))
        return pickle.dumps((index, type(e), e.field, repr(e.value), e.allowed))
    return pickle.dumps((index, None, f"{type(e).__name__}: {e}", None, None))


def _die_with_parent(parent_pid: int) -> None:
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before the line above
        os._exit(1)


def _serve(
    conn: Connection,
    builders: list[Builder],
    inherited: list[int],
    parent_pid: int,
    shm: mmap.mmap,
    wake_me: int,
    wake_parent: int,
) -> None:
    """The worker process: build the aircraft, then one control period per wake-up."""
    for fd in inherited:
        with contextlib.suppress(OSError):
            os.close(fd)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)
    _die_with_parent(parent_pid)
    with contextlib.suppress(OSError):  # the parent has gone: nothing to report
        _loop(conn, builders, shm, wake_me, wake_parent)


def _loop(
    conn: Connection, builders: list[Builder], shm: mmap.mmap, wake_me: int, wake_parent: int
) -> None:
    vehicles: list[JsbsimVehicle] = []
    for index, build in builders:
        try:
            vehicles.append(build())
        except Exception as e:
            conn.send_bytes(_FAILED + _describe(index, e))
            return
    layout = _Layout(len(vehicles))
    commands, at = layout.commands.unpack_from, layout.reply_at
    reply, answered = layout.reply.pack_into, _SEQ.pack_into
    trusted = HoldCommand._trusted
    write = os.eventfd_write
    seq = 0

    def sleep() -> None:
        os.eventfd_read(wake_me)

    def answer() -> None:
        values: list[float] = [0]
        for veh in vehicles:
            values += veh.state_fields()
            values += veh.airframe_sample()
            values.append(1.0 if veh._crashed else 0.0)
        reply(shm, at, *values)

    answer()
    conn.send_bytes(b"\0")  # built: the initial states are in the reply area
    while True:
        seq += 1
        _await(shm, layout.cseq_at, seq, sleep)
        c = commands(shm, 0)
        if c[0] != _STEP:  # told to stop: the run is over
            return
        try:
            for i, veh in enumerate(vehicles):
                j = 1 + COMMAND_DOUBLES * i
                veh.send(trusted(c[j], c[j + 1], c[j + 2]))
            for veh in vehicles:
                veh.begin_period()
            for veh in vehicles:
                veh.run_period()
            for veh in vehicles:
                veh.end_period()
            answer()
        except Exception as e:
            conn.send_bytes(_FAILED + _describe(-1, e))
            shm[at] = 1
            answered(shm, layout.rseq_at, seq)
            write(wake_parent, 1)
            return
        answered(shm, layout.rseq_at, seq)
        write(wake_parent, 1)


__all__ = ["COMMAND_DOUBLES", "REPLY_DOUBLES", "SPIN_S", "Builder"]
