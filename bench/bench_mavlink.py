"""MAVLink adapter latency on loopback UDP (rerunnable):

* command-to-ACK: MAV_CMD_GUIDED_CHANGE_SPEED (COMMAND_INT) sent → COMMAND_ACK matched, as
  ``ArduPlaneAutopilot.change_speed`` sees it (sim.sitl plane, real-time);
* telemetry-to-state: vehicle sends a message (the vehicle's ``time_boot_ms``, mapped to
  local time by the clock-offset estimate) → ``VehicleState`` available in the adapter
  (state listener); measured against a scripted vehicle whose clock is time.monotonic();
* decode cost: TelemetryDecoder.update per message, in-process.

Usage: python bench/bench_mavlink.py [--n 500]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.fixtures (a checkout)

import argparse
import statistics
import time


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def report(name: str, xs_s: list[float]) -> None:
    ms = [x * 1e3 for x in xs_s]
    print(
        f"{name:34s} n={len(ms):5d}  median {statistics.median(ms):7.3f} ms  "
        f"p99 {pct(ms, 0.99):7.3f} ms  max {max(ms):7.3f} ms"
    )


def bench_command_ack(n: int) -> None:
    from bridges.mavlink import AdapterConfig, ArduPlaneAutopilot, GeoPoint, LinkConfig
    from sim.sitl import Firmware, SitlConfig, SitlServer
    from sim.vehicle import InitialState
    from uavform.types import HoldCommand, VehicleLimits

    home = GeoPoint(-35.36, 149.16, 584.0)
    lim = VehicleLimits(15.0, 30.0)
    with SitlServer(
        [
            SitlConfig(
                model="holding",
                firmware=Firmware.ARDUPLANE,
                home=GeoPoint(-35.36, 149.16, 584.0),
                port=0,
                limits=lim,
                initial=InitialState(0, 0, 100, 0, 20),
                start_airborne_guided=True,
            )
        ]
    ) as srv:
        ap = ArduPlaneAutopilot(
            AdapterConfig(LinkConfig(f"udpout:127.0.0.1:{srv.vehicles[0].port}"), home, limits=lim)
        )
        try:
            ap.bring_up(HoldCommand(20.0, 0.0, 100.0), timeout_s=10.0)
            lat = []
            for k in range(n):
                p = ap.change_speed(20.0 + (k % 5))
                lat.append(p.acked_local_s - p.sent_local_s)
            report("command→ACK (sim.sitl plane)", lat)
        finally:
            ap.close()


def bench_telemetry(n: int) -> None:
    from bridges.mavlink import AdapterConfig, ArduRoverAutopilot, GeoPoint, LinkConfig
    from tests.fixtures.scripted_peer import ScriptedVehicle

    home = GeoPoint(47.39, 8.54, 488.0)
    with ScriptedVehicle("ardurover", home, airborne=True, rate_hz=50.0) as v:
        ap = ArduRoverAutopilot(
            AdapterConfig(
                LinkConfig(f"udpout:127.0.0.1:{v.port}"),
                home,
                message_rates_hz=(("ATTITUDE", 50.0),),
            )
        )
        lat: list[float] = []
        # peer's boot clock is monotonic() - t0: true send time of a state = t_v + t0
        ap.add_state_listener(
            lambda s: lat.append(time.monotonic() - (ap.decoder.vehicle_time_s + v.t0))
        )
        try:
            ap.connect(5.0)
            ap.link.wait_until(lambda: len(lat) >= n, n / 25.0 + 10.0)
            report("telemetry→state (scripted peer)", lat[5:n])
            off_err = abs(ap.clock.offset_s - v.t0)
            print(
                f"{'clock-offset estimate error':34s} {off_err * 1e3:.3f} ms (includes min delay)"
            )
        finally:
            ap.close()


def bench_decode(n: int) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as m2

    from bridges.mavlink import GeoPoint, LocalFrame, TelemetryDecoder

    d = TelemetryDecoder(LocalFrame(GeoPoint(47.39, 8.54, 488.0)))
    msgs = []
    for k in range(n):
        msgs.append(m2.MAVLink_attitude_message(k * 20, 0.1, 0.02, 0.5, 0.0, 0.01, 0.1))
        msgs.append(
            m2.MAVLink_global_position_int_message(
                k * 20 + 10, 473900000 + k, 85400000, 500000, 12000, 100, 50, 0, 3000
            )
        )
    t = time.perf_counter()
    for i, m in enumerate(msgs):
        d.update(m, i * 0.01)
    dt = time.perf_counter() - t
    print(f"{'decode per message (in-process)':34s} {dt / len(msgs) * 1e6:.1f} µs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500)
    a = ap.parse_args()
    bench_command_ack(a.n)
    bench_telemetry(a.n)
    bench_decode(a.n * 10)


if __name__ == "__main__":
    main()
