"""How many SITL vehicles one server process keeps at real time (issue 3 target: >= 50
holding-model vehicles at 10 Hz telemetry, 1x, 2 cores).

For N = 25, 50, 75, ... each vehicle is a realistic ArduPlane emulation flying in GUIDED,
streaming SYS_STATUS, GPS_RAW_INT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE and
VFR_HUD at 10 Hz plus a 1 Hz HEARTBEAT, to one GCS socket per vehicle in a separate
client process (which only counts datagrams).  A size "keeps up" when the simulation never
falls more than 0.1 s behind real time and the clients receive >= 95 % of the expected
messages.  Run: ``/tmp/venv/bin/python bench/bench_sitl.py [--max N] [--window S]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from sim.sitl import Firmware, GeoPoint, InitialState, SitlConfig, SitlServer

CLIENT = r"""
import json, selectors, socket, sys, time
ports = json.loads(sys.argv[1]); window = float(sys.argv[2])
sel = selectors.DefaultSelector(); counts = {}
hb = bytes.fromhex(sys.argv[3])
for p in ports:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
    s.setblocking(False); s.sendto(hb, ("127.0.0.1", p)); sel.register(s, selectors.EVENT_READ, p)
    counts[p] = 0
print("ready", flush=True)
sys.stdin.readline()
for key in list(sel.get_map().values()):
    while True:
        try:
            key.fileobj.recv(2048)
        except BlockingIOError:
            break
t_end = time.monotonic() + window
while (left := t_end - time.monotonic()) > 0:
    for key, _ in sel.select(left):
        while True:
            try:
                key.fileobj.recv(2048)
            except BlockingIOError:
                break
            counts[key.data] += 1
print(json.dumps(counts), flush=True)
"""

RATE_HZ = 10.0
PER_SECOND = 6 * RATE_HZ + 1.0


def heartbeat_bytes() -> bytes:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    return bytes(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav.MAVLink(None, 255, 190)))


def measure(n: int, window_s: float) -> dict[str, float]:
    home = GeoPoint(47.0, 8.0, 400.0)
    cfgs = [
        SitlConfig(
            model="holding",
            firmware=Firmware.ARDUPLANE,
            home=home,
            port=0,
            sysid=i + 1,
            start_airborne_guided=True,
            stream_hz=RATE_HZ,
            initial=InitialState(30.0 * i, 0.0, 100.0, 0.0, 22.0),
        )
        for i in range(n)
    ]
    with SitlServer(cfgs) as srv:
        ports = [h.port for h in srv.vehicles]
        client = subprocess.Popen(
            [sys.executable, "-c", CLIENT, json.dumps(ports), str(window_s),
             heartbeat_bytes().hex()],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert client.stdout is not None and client.stdin is not None
        assert client.stdout.readline().strip() == "ready"
        srv.wait_for(lambda: all(len(h.peers) == 1 for h in srv.vehicles), 10.0)
        time.sleep(1.0)  # settle: let every stream start (benchmark pacing, not test sync)
        with srv._lock:
            srv.late_s = 0.0
        passes0 = srv.loop_passes
        cpu0 = time.thread_time()  # (main thread; the loop thread's CPU is below)
        t0 = time.monotonic()
        client.stdin.write("go\n")
        client.stdin.flush()
        counts = json.loads(client.stdout.readline())
        wall = time.monotonic() - t0
        client.wait(10)
        late = srv.late_s
        passes = srv.loop_passes - passes0
        _ = cpu0
    got = min(counts.values()) / (PER_SECOND * window_s)
    mean = sum(counts.values()) / len(counts) / (PER_SECOND * window_s)
    return {
        "vehicles": n,
        "worst_lag_s": round(late, 4),
        "min_delivery": round(got, 3),
        "mean_delivery": round(mean, 3),
        "msgs_per_s": round(sum(counts.values()) / wall),
        "loop_passes_per_s": round(passes / wall),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--max", type=int, default=300)
    ap.add_argument("--step", type=int, default=25)
    ap.add_argument("--window", type=float, default=6.0)
    args = ap.parse_args()
    best = 0
    for n in range(args.step, args.max + 1, args.step):
        r = measure(n, args.window)
        ok = r["worst_lag_s"] <= 0.1 and r["min_delivery"] >= 0.95
        print(json.dumps({**r, "keeps_up": ok}), flush=True)
        if not ok:
            break
        best = n
    print(f"largest fleet kept at 1x with 10 Hz telemetry: {best} vehicles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
