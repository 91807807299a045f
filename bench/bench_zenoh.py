"""Benchmark of the fleet's Zenoh path, loopback, real sessions:

1. raw: bytes published -> subscriber callback (zenoh-python alone);
2. state -> command: a leader StateMsg encoded and published -> the follower's callback
   decodes it, dead-reckons it, runs its C2 step and the hold mapping -> the hold command
   exists (what an event-driven agent would send; MAVLink's sendto adds ~20 µs);

each in peer mode (two sessions, one listening) and client mode (both clients of a router
session) — median, p99, max over N samples, one sample in flight at a time.

    .venv/bin/python bench/bench_zenoh.py [--samples N]

Note: ``uavform agent`` does not act on arrival: it reads its leader's newest state at its
own tick (aligned to the fleet epoch), so in a fleet the state's age at use is this latency
plus up to one control period (reported per run as ``loop.leader_state_age_s``).
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

from bridges.zenoh import FleetBus, StateMsg, ZenohSettings, free_tcp_port, open_session
from bridges.zenoh.payload import SCHEMA_VERSION
from uavform.app import config
from uavform.app.agent import FollowerAgent, PlanBoard
from uavform.app.mavlink_clocks import extrapolate


def _sessions(mode: str):
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    if mode == "peer":
        a = open_session(ZenohSettings(listen=(ep,)))
        b = open_session(ZenohSettings(connect=(ep,)))
        return [a, b], a, b
    router = open_session(ZenohSettings(mode="router", listen=(ep,)))
    a = open_session(ZenohSettings(mode="client", connect=(ep,), listen=()))
    b = open_session(ZenohSettings(mode="client", connect=(ep,), listen=()))
    return [a, b, router], a, b


def _stats(xs: list[float]) -> str:
    xs = sorted(xs)
    p99 = xs[min(len(xs) - 1, int(0.99 * len(xs)))]
    return (
        f"median {statistics.median(xs) * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms, "
        f"max {xs[-1] * 1e3:.3f} ms (n={len(xs)})"
    )


def bench_raw(mode: str, n: int) -> list[float]:
    sessions, a, b = _sessions(mode)
    got = threading.Event()
    stamp: list[float] = [0.0]

    def cb(sample) -> None:
        stamp[0] = time.perf_counter()
        got.set()

    sub = b.declare_subscriber("bench/raw", cb)
    pub = a.declare_publisher("bench/raw")
    out = []
    try:
        while not got.wait(0.05):  # until the subscription has propagated
            pub.put(b"x" * 150)
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            pub.put(b"x" * 150)
            if got.wait(2.0):
                out.append(stamp[0] - t0)
    finally:
        sub.undeclare()
        for s in sessions:
            s.close()
    return out


def bench_state_to_command(mode: str, n: int) -> list[float]:
    sc = config.load(config.resolve("fleet/c2_pair"))
    spec = sc.followers[0]
    wing = sc.vehicle("wing")
    from uavform.types import VehicleState

    i = wing.initial
    own = VehicleState(0.0, i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, 0.0)
    agent = FollowerAgent(spec, sc.dt_s, wing.limits, own)
    board = PlanBoard({})
    sessions, a, b = _sessions(mode)
    rx = FleetBus(b, "bench", ["leader", "wing"])
    tx = FleetBus(a, "bench", ["leader", "wing"])
    done = threading.Event()
    stamp: list[float] = [0.0]
    t_tick = [0.0]

    def on_state(msg: StateMsg) -> None:
        lst = extrapolate(msg.vehicle_state(), 0.0, msg.t_s)
        cmd, _ = agent.update(t_tick[0], own, lst, spec.setpoint, board)
        assert cmd is not None
        stamp[0] = time.perf_counter()
        done.set()

    # an event-driven follower: act in the subscriber callback
    orig = rx._on_state

    def hooked(sample) -> None:
        orig(sample)
        got = rx.latest.get("leader")
        if got is not None:
            on_state(got[0])

    rx._entities.append(b.declare_subscriber("uavform/bench/leader/state", hooked))
    out = []
    k = 0

    def msg() -> StateMsg:
        nonlocal k
        k += 1
        return StateMsg(
            SCHEMA_VERSION, "bench", "leader", k, k, k * 0.05, 0.0, 0.0, 1000.0,
            -35.36, 149.16, 1584.0, 3.14, 17.5, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip

    try:
        while not done.wait(0.05):
            tx.publish_state(msg())
        for _ in range(n):
            done.clear()
            t_tick[0] = k * 0.05
            t0 = time.perf_counter()
            tx.publish_state(msg())
            if done.wait(2.0):
                out.append(stamp[0] - t0)
    finally:
        rx.close()
        tx.close()
        for s in sessions:
            s.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    args = ap.parse_args()
    for mode in ("peer", "client"):
        print(f"{mode:6s} raw pub->sub        : {_stats(bench_raw(mode, args.samples))}")
        print(f"{mode:6s} state->hold command : "
              f"{_stats(bench_state_to_command(mode, args.samples))}")  # fmt: skip


if __name__ == "__main__":
    main()
