"""The fleet-loop clock of one ``uavform agent`` (:mod:`uavform.app.zenoh_agent`): its own
vehicle through a MAVLink clock (real time from the fleet's epoch, or a stepped SITL whose
ticks the fleet's monitor releases), the vehicles it follows through the fleet bus — the
newest state of each, dead-reckoned to the tick, and the link's quality for supervision."""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from bridges.zenoh import FleetBus, Plan, StateMsg, ZenohSettings
from bridges.zenoh.faults import LinkFault
from bridges.zenoh.payload import SCHEMA_VERSION, check_name
from uavform.app.agent import PlanBoard
from uavform.app.mavlink_clocks import (
    MAX_EXTRAPOLATION_S,
    RealTimeClock,
    SteppedSitlClock,
    extrapolate,
)
from uavform.app.mavlink_run import (
    CLOCKS,
    DEFAULT_HOME,
    SAFE_MODES,
)
from uavform.errors import InvalidValueError, LinkError
from uavform.supervision import LinkSample
from uavform.types import FormationSetpoint, VehicleState

#: how many leader-state ages the statistics keep (memory bounded for long flights)
LEADER_AGE_SAMPLES = 100_000


class FleetStopped(KeyboardInterrupt):
    """The fleet's monitor published ``stop`` (handled like Ctrl-C: a clean early end)."""


@dataclass(frozen=True)
class AgentOptions:
    """How one agent runs (CLI ``uavform agent``)."""

    vehicle: str
    fleet: str
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    speedup: float = 1.0
    realistic: bool = True
    home: tuple[float, float, float] = DEFAULT_HOME
    #: "realtime" or "stepped" (module docstring)
    clock: str = "realtime"
    #: the autopilot's MAVLink URL (overrides the vehicle's ``mavlink`` table; None: spawn)
    mavlink_url: str | None = None
    #: the fleet's epoch (UTC seconds) instead of waiting for the clock message
    epoch_unix_s: float | None = None
    #: wall seconds to wait for the fleet clock (and, stepped, for each tick)
    start_timeout_s: float = 120.0
    tick_timeout_s: float = 20.0
    #: fleet seconds a real-time follower waits for its leader's first state (after that,
    #: an old or missing state is the supervisor's business: uavform.supervision)
    leader_timeout_s: float = 2.0
    safe_mode: str = "loiter"
    startup_timeout_s: float = 30.0
    #: faults injected on the leader link (bridges.zenoh.faults)
    link_fault: LinkFault | None = None
    #: fleet time at which the agent SIGKILLs its own spawned SITL (a fault to inject)
    kill_sitl_at_s: float | None = None

    def __post_init__(self) -> None:
        check_name("--vehicle", self.vehicle)
        check_name("--fleet", self.fleet)
        if not (math.isfinite(self.speedup) and 0.0 < self.speedup <= 100.0):
            raise InvalidValueError("--speedup", self.speedup, "a number in (0, 100]")
        if self.clock not in CLOCKS:
            raise InvalidValueError("--clock", self.clock, " or ".join(CLOCKS))
        if self.clock == "stepped" and self.mavlink_url is not None:
            raise InvalidValueError(
                "--clock", "stepped", "realtime (an external autopilot cannot be stepped)"
            )
        if self.safe_mode not in SAFE_MODES:
            raise InvalidValueError("--safe-mode", self.safe_mode, " or ".join(SAFE_MODES))
        for name in ("start_timeout_s", "tick_timeout_s", "leader_timeout_s"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x > 0.0):
                raise InvalidValueError(name, x, "a number of seconds > 0")
        if self.epoch_unix_s is not None and not math.isfinite(self.epoch_unix_s):
            raise InvalidValueError("--epoch", self.epoch_unix_s, "UTC seconds")


class ZenohAgentClock:
    """The fleet-loop clock of one agent: its own vehicle through ``inner`` (real time or a
    stepped SITL), its leader through the fleet bus (module docstring)."""

    def __init__(
        self,
        vid: str,
        inner: RealTimeClock | SteppedSitlClock,
        bus: FleetBus,
        frame: Any,
        leader: str | None,
        board: PlanBoard,
        dt_s: float,
        options: AgentOptions,
        successor: str | None = None,
    ) -> None:
        self.vid = vid
        #: the vehicles whose states this agent reads: its leader and, for a sibling of a
        #: successor, that successor (it re-attaches to it when the leader is lost)
        self.watched = tuple(v for v in (leader, successor) if v is not None)
        self.watched_states: dict[str, VehicleState] = {}
        self.link_samples: dict[str, LinkSample] = {}
        self._last_msgs: dict[str, StateMsg] = {}
        self.inner = inner
        self.bus = bus
        self.frame = frame
        self.leader = leader
        self.board = board
        self.dt_s = dt_s
        self.options = options
        self.stepped = options.clock == "stepped"
        #: the leader state's age at use, the last LEADER_AGE_SAMPLES ticks (percentiles)
        self.leader_ages: deque[float] = deque(maxlen=LEADER_AGE_SAMPLES)
        self.seq = 0

    def start(self) -> float:
        """Wait for the fleet clock (or take ``--epoch``); returns the epoch (UTC s).  A
        stepped SITL is held (zero steps) while waiting."""
        o = self.options
        epoch = o.epoch_unix_s
        if epoch is None:
            bus = self.bus
            deadline = time.monotonic() + o.start_timeout_s
            while not bus.wait(lambda: bus.clock is not None, min(1.0, o.start_timeout_s)):
                if time.monotonic() >= deadline:
                    break
                if isinstance(self.inner, SteppedSitlClock):
                    self.inner.hold()
            if bus.clock is None:
                raise LinkError(
                    f"zenoh: no fleet clock on uavform/{bus.fleet}/clock within "
                    f"{o.start_timeout_s:g} s (start the fleet with `uavform fly`, or give "
                    "every agent the same --epoch)"
                )
            assert bus.clock is not None
            if bus.clock.stop:
                raise FleetStopped
            if bus.clock.stepped != self.stepped:
                raise InvalidValueError(
                    "--clock", o.clock, "the fleet's: " + ("stepped" if bus.clock.stepped else
                                                           "realtime")
                )  # fmt: skip
            epoch = bus.clock.epoch_unix_s
        if not self.stepped:  # tick k is due at epoch + k·δT/speed-up (local monotonic)
            self.inner.t0 = time.monotonic() + (epoch - time.time())
        return epoch

    def _wait_tick(self, k: int) -> None:
        bus = self.bus

        def released() -> bool:
            c = bus.clock
            return c is not None and (c.stop or c.tick >= k)

        if not bus.wait(released, self.options.tick_timeout_s):
            raise LinkError(
                f"zenoh: the fleet clock did not release tick {k} within "
                f"{self.options.tick_timeout_s:g} s (monitor gone?)"
            )
        if bus.clock is not None and bus.clock.stop:
            raise FleetStopped

    def begin(self, k: int) -> int:
        kill_at = self.options.kill_sitl_at_s
        if kill_at is not None and k * self.dt_s >= kill_at - 1e-9:
            self._kill_own_sitl()
        if self.stepped:
            self._wait_tick(k)
        elif self.bus.clock is not None and self.bus.clock.stop:
            raise FleetStopped
        k = self.inner.begin(k)
        t = k * self.dt_s
        st = self.inner.states[self.vid]
        self.bus.publish_state(self._state_msg(k, st))
        for lid in self.watched:
            self.watched_states[lid] = self._leader_at(lid, k, t)
        return k

    def _kill_own_sitl(self) -> None:
        """The injected fault ``kill_sitl_at_s``: SIGKILL this agent's SITL child."""
        lv = self.inner.vehicles[self.vid]
        if lv.process is not None and lv.process.proc.poll() is None:
            lv.process.proc.kill()
            lv.process.proc.wait()

    def _state_msg(self, k: int, st: VehicleState) -> StateMsg:
        lat, lon, alt_amsl = self.frame.from_local(st.north_m, st.east_m, st.alt_m)
        plan = self.board.plans.get(self.vid)
        self.seq += 1
        return StateMsg(
            SCHEMA_VERSION, self.bus.fleet, self.vid, self.seq, k, st.t_s,
            st.north_m, st.east_m, st.alt_m, lat, lon, alt_amsl, st.heading_rad,
            st.speed_mps, st.turn_rate_rad_s, st.climb_rate_mps, st.speed_rate_mps2,
            st.turn_accel_rad_s2,
            Plan(plan[0], plan[1], tuple(plan[2])) if plan else None,
        )  # fmt: skip

    def _leader_at(self, lid: str, k: int, t: float) -> VehicleState:
        bus = self.bus
        known = lid in self.watched_states
        if self.stepped:  # the leader's tick-k state was sent (perhaps hidden by a fault),
            # or the leader is gone (its liveliness token with it)
            def sent() -> bool:
                gone = lid in bus.seen_alive and lid not in bus.alive
                return gone or bus.seen_tick.get(lid, -1) >= k

            wait_s = self.options.tick_timeout_s
        else:  # real time: at the first tick, wait for the leader's first state
            sent = lambda: lid in bus.latest  # noqa: E731
            wait_s = self.options.leader_timeout_s / self.options.speedup if k == 0 else 0.0
        if wait_s > 0.0 and not bus.wait(sent, wait_s) and not known:
            raise LinkError(f"leader {lid}: no state on Zenoh within {wait_s:g} s")
        got = bus.visible(lid, t)
        last = self._last_msgs.get(lid)
        # nothing visible (every state so far hidden by a fault): the last one known
        msg = got[0] if got is not None else last
        if msg is None:
            raise LinkError(f"leader {lid}: no state on Zenoh")
        age = t - msg.t_s
        if lid == self.leader:
            self.leader_ages.append(age)
        present = lid in bus.alive or lid not in bus.seen_alive
        self.link_samples[lid] = LinkSample(
            age_s=max(0.0, age),
            fresh=last is None or msg.seq != last.seq,
            has_rates=msg.has_rates,
            present=present,
        )
        self._last_msgs[lid] = msg
        if msg.plan is not None:
            p = msg.plan
            self.board.plans[lid] = (p.start_t_s, p.dt_s, p.inputs)
        return extrapolate(msg.vehicle_state(), min(max(age, 0.0), MAX_EXTRAPOLATION_S), t)

    def setpoint(self, vid: str, t_s: float) -> FormationSetpoint | None:
        """The set point of the newest formation message in force at ``t_s`` that names
        ``vid`` (adopted at its stated time, §7.3.1), else None (the config's)."""
        for msg in reversed(self.bus.formations):
            if msg.effective_t_s <= t_s + 1e-9 and vid in msg.setpoints:
                rng, brg, alt = msg.setpoints[vid]
                return FormationSetpoint(rng, brg, alt)
        return None

    def link(self, vid: str) -> LinkSample | None:
        """The link to ``vid`` at this tick (the fleet loop's supervision input)."""
        return self.link_samples.get(vid)

    def observe(self, vid: str, reference: bool) -> VehicleState:
        if vid == self.vid:
            return self.inner.states[vid]
        st = self.watched_states.get(vid)
        if st is None:
            raise LinkError(f"vehicle {vid}: not observed by {self.vid}'s agent")
        return st

    def end(self, k: int, last: bool) -> None:
        self.inner.end(k, last)

    def stats(self, duration_s: float) -> dict[str, Any]:
        ages = sorted(self.leader_ages)
        out = self.inner.stats(duration_s)
        if ages:
            out["leader_state_age_s"] = {
                "median": ages[len(ages) // 2],
                "p99": ages[min(len(ages) - 1, int(0.99 * len(ages)))],
                "max": ages[-1],
            }
        return out
