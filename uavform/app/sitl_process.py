"""Spawned ``uavform sitl`` children of a MAVLink run: their command lines, start-up and
shutdown (a child never outlives the run: it stops when its stdin closes)."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time

from uavform.errors import InvalidValueError, LinkError
from uavform.scenario import AirframeModel, VehicleSpec
from uavform.types import VehicleKind

#: ideal plant: bank limit wide enough for |ω| = 0.5 rad/s at 35 m/s (60.7°)
IDEAL_ROLL_LIMIT_DEG = 70.0


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 that is free now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ChildProcess:
    """A child process of a run: stdin a pipe (the child ends when it closes, so it never
    outlives this process, even one that is killed), stderr kept for the error message, in
    its own session (a terminal's Ctrl-C reaches us; we stop the children)."""

    #: what it is, in messages ("SITL process", "agent process")
    what = "child process"

    def __init__(self, vid: str, argv: list[str], stdout: int = subprocess.PIPE) -> None:
        self.vid = vid
        self.argv = argv
        self._err = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=stdout, stderr=self._err,
            start_new_session=True,
        )  # fmt: skip

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stderr_tail(self, n: int = 600) -> str:
        with contextlib.suppress(OSError, ValueError):
            self._err.seek(0)
            return self._err.read().decode("utf-8", "replace").strip()[-n:]
        return ""

    def died(self) -> str | None:
        """None while running, else why it ended."""
        rc = self.proc.poll()
        if rc is None:
            return None
        tail = self.stderr_tail()
        return f"{self.what} exited with code {rc}" + (f": {tail}" if tail else "")

    def say(self, word: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdin is not None
            self.proc.stdin.write(word.encode() + b"\n")
            self.proc.stdin.flush()

    def _reap(self, timeout_s: float, term_s: float) -> int | None:
        """Close its stdin (it ends by itself), continue it if it was stopped, then SIGTERM,
        then SIGKILL; reap it."""
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        if self.proc.poll() is None:  # a stopped (SIGSTOP, Ctrl-Z) child must run to exit
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGCONT)
        for sig in (None, signal.SIGTERM, signal.SIGKILL):
            if sig is not None and self.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s if sig is None else term_s)
                break
            except subprocess.TimeoutExpired:
                continue
        return self.proc.returncode

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._err.close()


class SitlProcess(ChildProcess):
    """One ``python -m sim.sitl --control-stdin`` child: it announces ``ready``, starts its
    vehicle on ``start`` and stops on ``stop`` or when its stdin closes."""

    what = "SITL process"

    def __init__(self, vid: str, argv: list[str]) -> None:
        super().__init__(vid, argv)
        self._buf = b""

    def read_line(self, prefix: str, deadline: float) -> str:
        """The next stdout line starting with ``prefix`` (LinkError on timeout or exit)."""
        out = self.proc.stdout
        assert out is not None
        fd = out.fileno()
        while True:
            while b"\n" in self._buf:
                line, self._buf = self._buf.split(b"\n", 1)
                text = line.decode("utf-8", "replace").strip()
                if text.startswith(prefix):
                    return text
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise LinkError(f"vehicle {self.vid}: no '{prefix}' from its SITL in time")
            ready, _, _ = select.select([fd], [], [], min(left, 0.5))
            if ready:
                chunk = os.read(fd, 4096)
                if not chunk:
                    why = self.died() or "SITL closed its output"
                    raise LinkError(f"vehicle {self.vid}: {why}")
                self._buf += chunk
            elif (why := self.died()) is not None:
                raise LinkError(f"vehicle {self.vid}: {why}")

    def step(self, dt_s: float, seq: int) -> None:
        """Advance the child's vehicles by ``dt_s`` on the stepped clock (its barrier with
        ``seq`` answers over MAVLink, :data:`sim.sitl.server.LOCKSTEP_NAME`)."""
        self.say(f"step {dt_s!r} {seq}")

    def reset(self) -> None:
        """Put the child's vehicles back to their initial state (stepped clock: the next
        step sends it)."""
        self.say("reset")

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Ask it to stop (``stop``, then EOF), then SIGTERM, then SIGKILL; reap it."""
        if self.proc.poll() is None:
            self.say("stop")
        rc = self._reap(timeout_s, 3.0)
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdout is not None
            self.proc.stdout.close()
        self.close()
        return rc


def check_jsbsim_over_mavlink(v: VehicleSpec) -> None:
    """What of a ``model = "jsbsim"`` vehicle's settings the SITL flies: the aircraft with
    its catalogued autopilot, in still air, at the SITL's FDM rate (≥ 100 Hz).  Anything
    else would be dropped silently: refused, naming the field."""
    s = v.jsbsim
    path = f"vehicles.{v.id}.jsbsim"
    if s.gains is not None:
        raise InvalidValueError(f"{path}.gains", "set", "absent over MAVLink (the aircraft's)")
    if s.limits is not None:
        raise InvalidValueError(f"{path}.limits", "set", "absent over MAVLink (the aircraft's)")
    w = s.wind
    if (w.north_mps, w.east_mps, w.down_mps) != (0.0, 0.0, 0.0) or w.turbulence.value != "none":
        raise InvalidValueError("wind", "set", "absent over MAVLink (the SITL flies in still air)")


def sitl_argv(
    v: VehicleSpec,
    port: int,
    sysid: int,
    home: tuple[float, float, float],
    speedup: float,
    ideal: bool,
) -> list[str]:
    """The command line of a spawned SITL vehicle for ``v``."""
    i, lim, ap = v.initial, v.limits, v.autopilot
    plane = v.kind is VehicleKind.FIXED_WING
    jsbsim = v.model is AirframeModel.JSBSIM
    if jsbsim:
        check_jsbsim_over_mavlink(v)
        model = f"jsbsim:{v.jsbsim.aircraft}"
    else:
        model = "holding" if plane else "unicycle"

    def nums(*xs: float) -> str:
        return ",".join(repr(float(x)) for x in xs)

    # "--opt=value": values may start with "-" (negative coordinates)
    argv = [
        sys.executable, "-m", "sim.sitl",
        "--model=" + model,
        "--firmware=" + ("arduplane" if plane else "ardurover"),
        "--home=" + nums(*home),
        f"--port={port}", f"--sysid={sysid}", f"--speedup={float(speedup)!r}",
        "--airborne", "--control-stdin", "--quiet", "--prearm-s=0",
        "--initial=" + nums(
            i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, i.turn_rate_rad_s),
        "--limits=" + nums(
            lim.min_speed_mps, lim.max_speed_mps, lim.max_turn_rate_rad_s,
            lim.max_climb_rate_mps, lim.max_sink_rate_mps),
    ]  # fmt: skip
    if not jsbsim:  # a JSBSim aircraft's response is its own
        argv.append(
            "--time-constants="
            + nums(ap.tau_speed_s, ap.tau_turn_s, ap.tau_alt_a_s, ap.tau_alt_b_s)
        )
    if plane:
        argv.append("--hold-initial")
    if ideal and not jsbsim:
        argv.append("--ideal")
        if plane:
            argv.append(f"--roll-limit-deg={IDEAL_ROLL_LIMIT_DEG!r}")
    return argv


__all__ = ["IDEAL_ROLL_LIMIT_DEG", "ChildProcess", "SitlProcess", "free_udp_port", "sitl_argv"]
