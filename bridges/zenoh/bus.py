"""A fleet on a Zenoh session: publish one vehicle's state and log, keep the newest valid
state of every other vehicle, track presence by liveliness tokens, follow the fleet clock.

Received payloads are validated (:func:`~bridges.zenoh.payload.decode`); a malformed,
wrong-version, foreign-fleet, non-finite or replayed one (older than the newest accepted
from that vehicle) is dropped and counted by reason in :attr:`FleetBus.rejected`; a vehicle
id outside the fleet is ignored and counted in :attr:`FleetBus.ignored`.  Nothing received
can raise into the session's threads.  Waiting is on a condition variable
(:meth:`FleetBus.wait`), never on sleeps.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Collection
from typing import Any, TypeVar

from bridges.zenoh.faults import LinkFault
from bridges.zenoh.payload import (
    ClockMsg,
    FormationMsg,
    LogMsg,
    PayloadError,
    StateMsg,
    alive_key,
    check_name,
    clock_key,
    decode,
    encode,
    formation_key,
    log_key,
    state_key,
    vehicle_of_key,
)
from uavform.errors import InvalidValueError
from uavform.types import FormationSetpoint

M = TypeVar("M")


class FleetBus:
    """One session's view of fleet ``fleet`` (vehicles ``vehicles``)."""

    def __init__(self, session: Any, fleet: str, vehicles: Collection[str]) -> None:
        self.session = session
        self.fleet = check_name("fleet", fleet)
        self.vehicles = frozenset(vehicles)
        self._cond = threading.Condition()
        #: vehicle -> (newest accepted state, local monotonic receive time)
        self.latest: dict[str, tuple[StateMsg, float]] = {}
        self._order: dict[tuple[str, str], tuple[float, int]] = {}
        self.received: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.last_rejection: str | None = None
        self.alive: set[str] = set()
        self.presence_events: list[tuple[float, str, bool]] = []
        self.clock: ClockMsg | None = None
        self.formations: list[FormationMsg] = []
        self._log_handlers: list[Callable[[LogMsg], None]] = []
        self._publishers: dict[str, Any] = {}
        self._entities: list[Any] = []
        self._seq: Counter[str] = Counter()
        #: vehicle -> the newest tick received (faulted states included: a stepped follower
        #: knows the tick was sent even when the fault hides it)
        self.seen_tick: dict[str, int] = {}
        self.seen_alive: set[str] = set()
        self._faults: dict[str, tuple[LinkFault, Any]] = {}
        self._delayed: dict[str, deque[tuple[float, StateMsg, float]]] = {}
        self.faulted: Counter[str] = Counter()

    def inject(self, vehicle: str, fault: LinkFault) -> None:
        """Apply ``fault`` to the states received from ``vehicle`` (bridges.zenoh.faults)."""
        with self._cond:
            self._faults[vehicle] = (fault, fault.rng())
            self._delayed[vehicle] = deque()

    def visible(self, vehicle: str, t_s: float) -> tuple[StateMsg, float] | None:
        """The newest state of ``vehicle`` visible at fleet time ``t_s`` (delayed states are
        released once ``t_s`` reaches their stamp plus the delay)."""
        with self._cond:
            q = self._delayed.get(vehicle)
            while q and q[0][0] <= t_s + 1e-9:
                _, msg, rx = q.popleft()
                cur = self.latest.get(vehicle)
                if cur is None or msg.t_s > cur[0].t_s:
                    self.latest[vehicle] = (msg, rx)
            return self.latest.get(vehicle)

    # -- subscriptions ------------------------------------------------------------------

    def subscribe_states(self, only: Collection[str] | None = None) -> None:
        """Keep the newest state of each vehicle (of ``only``, if given)."""
        keys = [state_key(self.fleet, v) for v in only] if only else [state_key(self.fleet)]
        for key in keys:
            self._entities.append(self.session.declare_subscriber(key, self._on_state))

    def subscribe_logs(self, handler: Callable[[LogMsg], None]) -> None:
        self._log_handlers.append(handler)
        if len(self._log_handlers) == 1:
            sub = self.session.declare_subscriber(log_key(self.fleet), self._on_log)
            self._entities.append(sub)

    def subscribe_clock(self) -> None:
        self._entities.append(
            self.session.declare_subscriber(clock_key(self.fleet), self._on_clock)
        )

    def subscribe_formation(self) -> None:
        self._entities.append(
            self.session.declare_subscriber(formation_key(self.fleet), self._on_formation)
        )

    def subscribe_presence(self) -> None:
        self._entities.append(
            self.session.liveliness().declare_subscriber(
                alive_key(self.fleet), self._on_alive, history=True
            )
        )

    def declare_alive(self, vehicle: str) -> None:
        """This session's liveliness token for ``vehicle`` (gone when the session ends)."""
        self._entities.append(
            self.session.liveliness().declare_token(alive_key(self.fleet, vehicle))
        )

    # -- publishing ---------------------------------------------------------------------

    def _put(self, key: str, payload: bytes, newest_wins: bool = False) -> None:
        """Publish ``payload`` on ``key``: states (``newest_wins``) may be dropped under
        congestion — a newer one follows within a tick; logs, clock and formation messages
        block instead (a monitor's barrier and a follower's adoption depend on each)."""
        pub = self._publishers.get(key)
        if pub is None:
            import zenoh

            cc = zenoh.CongestionControl.DROP if newest_wins else zenoh.CongestionControl.BLOCK
            pub = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=cc, express=True
            )
        pub.put(payload)

    def next_seq(self, stream: str) -> int:
        n = self._seq[stream]
        self._seq[stream] = n + 1
        return n

    def publish_state(self, msg: StateMsg) -> None:
        self._put(state_key(self.fleet, msg.vehicle), encode(msg), newest_wins=True)

    def publish_log(self, msg: LogMsg) -> None:
        self._put(log_key(self.fleet, msg.vehicle), encode(msg))

    def publish_clock(self, msg: ClockMsg) -> None:
        self._put(clock_key(self.fleet), encode(msg))

    def publish_formation(self, msg: FormationMsg) -> None:
        self._put(formation_key(self.fleet), encode(msg))

    # -- receiving (Zenoh threads: never raise) -------------------------------------------

    def _reject(self, reason: str, text: str) -> None:
        with self._cond:
            self.rejected[reason] += 1
            self.last_rejection = text

    def _vehicle(self, sample: Any, kind: str) -> str | None:
        vid = vehicle_of_key(str(sample.key_expr))
        if vid is None or vid not in self.vehicles:
            with self._cond:
                self.ignored[vid or "?"] += 1
            return None
        return vid

    def _accept(self, kind: str, vid: str, msg: Any, t_s: float) -> bool:
        """Whether ``msg`` is newer than the newest accepted (t_s, seq) of ``vid``."""
        if msg.vehicle != vid:
            self._reject("vehicle", f"{kind} on {vid}'s key names vehicle {msg.vehicle!r}")
            return False
        order = (t_s, msg.seq)
        last = self._order.get((kind, vid))
        if last is not None and order <= last:
            self._reject("replay", f"{kind} of {vid}: (t, seq) {order} not after {last}")
            return False
        self._order[(kind, vid)] = order
        return True

    def _receive(
        self,
        sample: Any,
        kind: type[M],
        what: str,
        keyed: bool = True,
        check: Callable[[M], None] | None = None,
    ) -> tuple[str, M] | None:
        """``(vehicle of the key, decoded message)``, or None — the payload rejected and
        counted by reason (or its vehicle ignored); never raises (a Zenoh callback)."""
        try:
            vid = self._vehicle(sample, what) if keyed else ""
            if vid is None:
                return None
            msg = decode(sample.payload.to_bytes(), kind, self.fleet)
            if check is not None:
                check(msg)
        except PayloadError as e:
            self._reject(e.reason, f"{what}: {e}")
            return None
        except Exception as e:
            self._reject("malformed", f"{what}: {type(e).__name__}: {e}")
            return None
        return vid, msg

    def _on_state(self, sample: Any) -> None:
        got = self._receive(sample, StateMsg, "state")
        if got is None:
            return
        vid, msg = got
        now = time.monotonic()
        with self._cond:
            if not self._accept("state", vid, msg, msg.t_s):
                return
            self.received["state"] += 1
            self.seen_tick[vid] = max(self.seen_tick.get(vid, -1), msg.tick)
            fault = self._faults.get(vid)
            if fault is None:
                self.latest[vid] = (msg, now)
            else:
                f, rng = fault
                if f.cut_at(msg.t_s):
                    self.faulted["cut"] += 1
                elif f.active(msg.t_s) and f.drop > 0.0 and rng.random() < f.drop:
                    self.faulted["dropped"] += 1
                elif f.active(msg.t_s) and f.delay_s > 0.0:
                    self.faulted["delayed"] += 1
                    self._delayed[vid].append((msg.t_s + f.delay_s, msg, now))
                else:
                    self.latest[vid] = (msg, now)
            self._cond.notify_all()

    def _on_log(self, sample: Any) -> None:
        got = self._receive(sample, LogMsg, "log")
        if got is None:
            return
        vid, msg = got
        with self._cond:
            if not self._accept("log", vid, msg, float(msg.tick)):
                return
            self.received["log"] += 1
            handlers = list(self._log_handlers)
        for h in handlers:
            try:
                h(msg)
            except Exception as e:
                self._reject("handler", f"log handler: {type(e).__name__}: {e}")
        with self._cond:
            self._cond.notify_all()

    def _on_clock(self, sample: Any) -> None:
        got = self._receive(sample, ClockMsg, "clock", keyed=False)
        if got is None:
            return
        msg = got[1]
        with self._cond:
            last = self.clock
            if last is not None and msg.seq <= last.seq and not msg.stop:
                self.rejected["replay"] += 1
                return
            self.received["clock"] += 1
            self.clock = msg
            self._cond.notify_all()

    def _check_formation(self, msg: FormationMsg) -> None:
        for f, sp in msg.setpoints.items():
            if f not in self.vehicles:
                raise PayloadError("vehicle", "setpoints", f, "a vehicle of the fleet")
            try:
                FormationSetpoint(*sp)
            except InvalidValueError as e:
                raise PayloadError(
                    "malformed", f"setpoints.{f}.{e.field}", e.value, e.allowed
                ) from None

    def _on_formation(self, sample: Any) -> None:
        got = self._receive(
            sample, FormationMsg, "formation", keyed=False, check=self._check_formation
        )
        if got is None:
            return
        msg = got[1]
        with self._cond:
            if self.formations and msg.seq <= self.formations[-1].seq:
                self.rejected["replay"] += 1
                return
            self.received["formation"] += 1
            self.formations.append(msg)
            self._cond.notify_all()

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        vid = vehicle_of_key(str(sample.key_expr))
        if vid is None or vid not in self.vehicles:
            with self._cond:
                self.ignored[vid or "?"] += 1
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            self.seen_alive.add(vid)
            if up:
                self.alive.add(vid)
            else:
                self.alive.discard(vid)
            self.presence_events.append((time.monotonic(), vid, up))
            self._cond.notify_all()

    # -- waiting ------------------------------------------------------------------------

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Whether ``predicate()`` (evaluated under the bus lock) became true in time."""
        with self._cond:
            return self._cond.wait_for(predicate, timeout_s)

    def stats(self) -> dict[str, Any]:
        with self._cond:
            return {
                "received": dict(self.received),
                "rejected": dict(self.rejected),
                "ignored_vehicles": dict(self.ignored),
                "faulted": dict(self.faulted),
                "last_rejection": self.last_rejection,
            }

    def close(self) -> None:
        """Undeclare everything this bus declared (the session stays open)."""
        for ent in [*self._entities, *self._publishers.values()]:
            with contextlib.suppress(Exception):  # the session may already be closed
                ent.undeclare()
        self._entities.clear()
        self._publishers.clear()


__all__ = ["FleetBus"]
