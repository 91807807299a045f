"""Fleet-loop clocks for vehicles reached over MAVLink (:mod:`uavform.app.fleet`).

* :class:`RealTimeClock` — ticks paced at δT / speed-up on the local monotonic clock; each
  tick samples every vehicle's newest state and brings it to the tick by dead-reckoning over
  its age (:func:`extrapolate`); a tick the loop is a whole period late for is skipped
  (counted), never bunched.  What a real flight does — and what a loaded machine disturbs.
* :class:`SteppedSitlClock` — for spawned ``uavform sitl`` vehicles only: each tick first
  steps every SITL by δT of vehicle time (``step`` on its stdin) and waits for its end-of-
  step barrier over MAVLink, so the vehicles' time advances only when the loop has sent its
  commands.  Results are then independent of how loaded the machine is (ages are vehicle
  time, no tick is ever missed); the pace is at most the speed-up.

States carry the run clock t = k·δT as ``t_s`` (each vehicle's own clock only measures
ages), so controllers that difference leader poses over time (C3) see the run's period.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from sim.sitl.server import LOCKSTEP_NAME
from uavform.app.sitl_process import SitlProcess
from uavform.errors import LinkError
from uavform.kinematics import arc_displacement
from uavform.scenario import VehicleSpec
from uavform.types import VehicleState, wrap_pi

#: states older than this (vehicle seconds) are not extrapolated further
MAX_EXTRAPOLATION_S = 0.5
#: a stepped SITL that has not answered a step within this (wall seconds) is hung; one
#: whose process died is reported within STEP_POLL_S.  Generous: on a loaded machine (two
#: cores, load 7) a SITL's first answer after bring-up took over 10 s
STEP_TIMEOUT_S = 30.0
STEP_POLL_S = 0.5


def extrapolate(st: VehicleState, dt_s: float, t_s: float) -> VehicleState:
    """``st`` advanced by ``dt_s`` (>= 0) along the arc of (4.2) with constant V̇ and ω̇
    (speed and turn rate change linearly; the position integral uses their mean over the
    step, exact for constant V and ω), stamped ``t_s``."""
    if dt_s <= 0.0:
        return dataclasses.replace(st, t_s=t_s)
    v0, w0 = st.speed_mps, st.turn_rate_rad_s
    v1 = v0 + st.speed_rate_mps2 * dt_s
    w1 = w0 + st.turn_accel_rad_s2 * dt_s
    v, w = 0.5 * (v0 + v1), 0.5 * (w0 + w1)
    psi0 = st.heading_rad
    psi1 = psi0 + w * dt_s
    dn, de = arc_displacement(v, w, psi0, dt_s)
    return dataclasses.replace(
        st,
        t_s=t_s,
        north_m=st.north_m + dn,
        east_m=st.east_m + de,
        alt_m=st.alt_m + st.climb_rate_mps * dt_s,
        heading_rad=wrap_pi(psi1),
        speed_mps=v1,
        turn_rate_rad_s=w1,
    )


@dataclass
class LinkedVehicle:
    """One vehicle of the run: its adapter, its latest state with the local receive time."""

    spec: VehicleSpec
    adapter: Any
    process: SitlProcess | None = None
    sysid: int | None = None
    latest: tuple[VehicleState, float] | None = None
    states: int = 0
    age_sum_s: float = 0.0
    age_max_s: float = 0.0
    samples: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def on_state(self, st: VehicleState) -> None:  # reader thread
        self.latest = (st, time.monotonic())
        self.states += 1

    def sample_aged(self, age_s: float, t_run: float) -> VehicleState | None:
        """The latest state brought forward by ``age_s`` vehicle seconds, stamped ``t_run``."""
        got = self.latest
        if got is None:
            return None
        age = max(0.0, age_s)
        self.samples += 1
        self.age_sum_s += age
        self.age_max_s = max(self.age_max_s, age)
        return extrapolate(got[0], min(age, MAX_EXTRAPOLATION_S), t_run)

    def check_alive(self, vid: str, heartbeat: bool = True) -> None:
        """LinkError if its SITL died or (``heartbeat``) its MAVLink heartbeat lapsed."""
        if self.process is not None and (why := self.process.died()) is not None:
            raise LinkError(f"vehicle {vid}: {why}")
        if heartbeat and not self.adapter.link_alive:
            url = self.adapter.link.config.url
            raise LinkError(f"vehicle {vid}: MAVLink heartbeat lost ({url})")

    def link_stats(self, duration_s: float) -> dict[str, Any]:
        link = self.adapter.link
        out = {
            "firmware": self.adapter.firmware_name,
            "url": link.config.url,
            "sysid": link.target_system,
            "spawned": self.process is not None,
            "messages_received": link.messages_received,
            "bad_packets": link.bad_packets,
            "states_received": self.states,
            "state_rate_hz": self.states / duration_s if duration_s > 0 else None,
            "mean_state_age_s": self.age_sum_s / self.samples if self.samples else None,
            "max_state_age_s": self.age_max_s,
            "granted_rates_hz": dict(self.adapter.granted_rates_hz),
            "setpoints_streamed": self.adapter.stream_count,
        }
        out.update(self.extra)
        return out


class _PacedClock:
    """Shared by both clocks: the states sampled at the tick, pacing, statistics."""

    name = "?"  # the clock's name in the summary

    def __init__(self, vehicles: dict[str, LinkedVehicle], dt_s: float, speedup: float) -> None:
        self.vehicles = vehicles
        self.dt_s = dt_s
        self.speedup = speedup
        self.real_dt_s = dt_s / speedup
        self.states: dict[str, VehicleState] = {}
        self.missed = 0
        self.max_late_s = 0.0
        self.t0: float | None = None
        self.ticks = 0

    def _pace(self, k: int) -> float:
        """Wait for tick ``k``'s due time; returns how late it is (s)."""
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
        due = self.t0 + k * self.real_dt_s
        if now < due:
            time.sleep(due - now)  # pacing to the real-time tick (not synchronisation)
            now = time.monotonic()
        late = now - due
        self.max_late_s = max(self.max_late_s, late)
        return late

    def observe(self, vid: str, reference: bool) -> VehicleState:
        return self.states[vid]

    def end(self, k: int, last: bool) -> None:
        self.ticks += 1

    def stats(self, duration_s: float) -> dict[str, Any]:
        wall = time.monotonic() - self.t0 if self.t0 is not None else 0.0
        return {
            "clock": self.name,
            "ticks": self.ticks,
            "missed_ticks": self.missed,
            "max_tick_late_s": self.max_late_s,
            "wall_s": wall,
            "achieved_speedup": duration_s / wall if wall > 0 else None,
        }


class RealTimeClock(_PacedClock):
    """Ticks paced in real time at δT / speed-up (module docstring)."""

    name = "realtime"

    def __init__(
        self, vehicles: dict[str, LinkedVehicle], dt_s: float, speedup: float, n_steps: int
    ) -> None:
        super().__init__(vehicles, dt_s, speedup)
        self.n_steps = n_steps

    def begin(self, k: int) -> int:
        while True:
            late = self._pace(k)
            skip = min(int(late / self.real_dt_s), self.n_steps - k) if k > 0 else 0
            if skip <= 0:
                break
            self.missed += skip  # a whole period late: skip to the current tick
            k += skip
        now = time.monotonic()
        t = k * self.dt_s
        for vid, lv in self.vehicles.items():
            rx = lv.latest[1] if lv.latest is not None else now
            st = lv.sample_aged((now - rx) * self.speedup, t)
            if st is None:
                raise LinkError(f"vehicle {vid}: no state telemetry")
            self.states[vid] = st
            if k % 10 == 0:
                lv.check_alive(vid)
        return k


class SteppedSitlClock(_PacedClock):
    """Every vehicle a spawned SITL stepped by the loop (module docstring)."""

    name = "stepped"

    def __init__(self, vehicles: dict[str, LinkedVehicle], dt_s: float, speedup: float) -> None:
        super().__init__(vehicles, dt_s, speedup)
        self._barrier: dict[str, tuple[int, float]] = {}  # vid -> (seq, vehicle time s)
        self._lock = threading.Lock()
        self._seq = 0
        self._last_k: int | None = None
        for vid, lv in vehicles.items():
            if lv.process is None:
                raise LinkError(f"vehicle {vid}: the stepped clock needs a spawned SITL")
            lv.adapter.link.add_listener(self._listener(vid))
            # the loop sends every tick; a wall-clock re-send would land in a step at a
            # moment that depends on the machine's load — and a tick that waits long for a
            # leader must not count the (frozen) vehicle as lost and drop its command
            lv.adapter.pause_stream()
            lv.adapter.link.externally_paced = True

    def _listener(self, vid: str):
        def on_message(msg: Any, _local_s: float) -> None:  # reader thread
            if msg.get_type() == "NAMED_VALUE_INT" and msg.name == LOCKSTEP_NAME:
                with self._lock:
                    self._barrier[vid] = (int(msg.value), msg.time_boot_ms / 1000.0)
                self.vehicles[vid].adapter.link.note_alive()

        return on_message

    def _await(self, vid: str, seq: int, what: str) -> None:
        """Wait for vehicle ``vid``'s barrier ``seq``: LinkError as soon as its SITL process
        is found dead (checked every STEP_POLL_S), or after STEP_TIMEOUT_S without it."""
        lv = self.vehicles[vid]
        deadline = time.monotonic() + STEP_TIMEOUT_S
        while not lv.adapter.link.wait_until(lambda: self._reached(vid, seq), STEP_POLL_S):
            lv.check_alive(vid, heartbeat=False)
            if time.monotonic() >= deadline:
                raise LinkError(
                    f"vehicle {vid}: its SITL did not {what} within {STEP_TIMEOUT_S:g} s"
                )

    def _reached(self, vid: str, seq: int) -> bool:
        with self._lock:
            got = self._barrier.get(vid)
        return got is not None and got[0] >= seq

    def hold(self, reset: bool = False) -> None:
        """Put every SITL on the stepped clock now (a zero step): their vehicles wait for
        the first tick instead of flying on; ``reset``: back at their initial states (the
        bring-up flew them freely for a while) — the run then starts exactly where the
        scenario says.  Repeated while the loop waits to start, it keeps the links alive
        (each barrier counts as heard from)."""
        if reset:
            self.hold()  # on the stepped clock first: nothing moves after the reset
        self._seq += 1
        seq = self._seq
        for lv in self.vehicles.values():
            assert lv.process is not None
            if reset:
                lv.process.reset()
                # nothing is in flight (the barrier above came after every sample): the
                # decoder and the adapter's estimates start afresh, so nothing is
                # differenced or filtered across the reset (a bring-up's history would
                # otherwise shape the run's first seconds)
                lv.adapter.restart_estimates()
            lv.process.step(0.0, seq)
        for vid in self.vehicles:
            self._await(vid, seq, "hold")

    def begin(self, k: int) -> int:
        self._pace(k)
        steps = 0 if self._last_k is None else k - self._last_k
        self._last_k = k
        self._seq += 1
        seq = self._seq
        for lv in self.vehicles.values():
            assert lv.process is not None
            lv.process.step(steps * self.dt_s, seq)
        t = k * self.dt_s
        for vid, lv in self.vehicles.items():
            self._await(vid, seq, "finish a step")
            with self._lock:
                t_vehicle = self._barrier[vid][1]
            got = lv.latest
            if got is None:
                raise LinkError(f"vehicle {vid}: no state telemetry")
            st = lv.sample_aged(t_vehicle - got[0].t_s, t)
            assert st is not None
            self.states[vid] = st
            if k % 10 == 0:
                lv.check_alive(vid, heartbeat=False)  # the barrier is the liveness signal
        return k


__all__ = [
    "MAX_EXTRAPOLATION_S",
    "LinkedVehicle",
    "RealTimeClock",
    "SteppedSitlClock",
    "extrapolate",
]
