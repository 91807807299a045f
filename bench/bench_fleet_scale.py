"""How many ``uavform agent`` processes this machine carries at 1× real time.

N agents (a leader flying straight, N−1 C2 followers in a star, 20 Hz), each its own
process on a Zenoh peer mesh (gossip from one seed endpoint), their vehicles all in ONE
``uavform sitl --count N`` process (so the count measures the agents, not N SITLs); every
agent is given the same ``--epoch`` (no monitor). Reported per N: missed ticks (worst
agent), max tick lateness, CPU per agent in its fleet loop (its own process), leader
state age at the followers (median of medians).

    .venv/bin/python bench/bench_fleet_scale.py [--counts 5,10,20] [--duration 30]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bridges.zenoh import ZenohSettings, free_tcp_port, open_session
from uavform.app.sitl_process import free_udp_port

HOME = "-35.363262,149.165237,584.0"


def scenario(n: int, duration_s: float) -> str:
    v = ("limits = { min_speed_mps = 12.0, max_speed_mps = 35.0, max_turn_rate_rad_s = 0.5, "
         "max_climb_rate_mps = 5.0, max_sink_rate_mps = 5.0 }\n"
         "autopilot = { tau_speed_s = 1.0, tau_turn_s = 0.5, tau_alt_a_s = 1.0, "
         "tau_alt_b_s = 4.0 }\n")  # fmt: skip
    out = [f'[scenario]\nname = "scale{n}"\nduration_s = {duration_s}\ncontrol_period_s = 0.05\n']
    for i in range(n):
        out.append(
            f'[[vehicles]]\nid = "v{i}"\nkind = "fixed_wing"\n'
            "initial = { north_m = 0.0, east_m = 0.0, alt_m = 100.0, heading_rad = 0.0, "
            "speed_mps = 18.0 }\n" + v
            + ("schedule = [{ t_s = 0.0, speed_mps = 18.0, turn_rate_rad_s = 0.0 }]\n"
               if i == 0 else "")
        )  # fmt: skip
    for i in range(1, n):
        out.append(
            f'[[formation]]\nleader = "v0"\nfollower = "v{i}"\n'
            f"setpoint = {{ range_m = {40.0 + 10 * i}, bearing_rad = 3.9 }}\n"
            'controller = { type = "C2", hold = { tau_speed_s = 1.0, tau_turn_s = 0.5 } }\n'
        )
    return "\n".join(out)


def run(n: int, duration_s: float) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix=f"scale{n}-"))
    cfg = tmp / "scale.toml"
    cfg.write_text(scenario(n, duration_s))
    port = free_udp_port()
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sim.sitl", "--model=holding", "--firmware=arduplane",
         f"--home={HOME}", f"--port={port}", f"--count={n}", "--airborne", "--quiet",
         "--prearm-s=0", "--ideal", "--roll-limit-deg=70",
         "--initial=0,0,100,0,18"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    seed_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    seed = open_session(ZenohSettings(listen=(seed_ep,)))
    epoch = time.time() + 15.0 + 0.5 * n  # every agent up and connected by then
    agents = []
    try:
        for i in range(n):
            out = tmp / f"v{i}"
            agents.append(subprocess.Popen(
                [sys.executable, "-m", "uavform.app.cli", "agent", str(cfg), f"--vehicle=v{i}",
                 f"--mavlink=udpout:127.0.0.1:{port + i}", f"--epoch={epoch!r}",
                 f"--zenoh-connect={seed_ep}", f"--out={out}", "--quiet", "--ideal",
                 "--safe-mode=none"],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            ))  # fmt: skip
        for a in agents:
            a.wait(timeout=duration_s + 120)
    finally:
        for a in agents:
            if a.poll() is None:
                a.kill()
        sitl.kill()
        sitl.wait()
        seed.close()
    loops, cpus, ages = [], [], []
    for i in range(n):
        try:
            s = json.loads((tmp / f"v{i}" / "summary.json").read_text())
        except OSError:
            err = agents[i].stderr.read().decode()[-300:] if agents[i].stderr else ""
            return {"n": n, "error": f"v{i} wrote no summary: {err}"}
        loops.append(s["loop"])
        cpus.append(s["cpu_loop_s"])
        if "leader_state_age_s" in s["loop"]:
            ages.append(s["loop"]["leader_state_age_s"]["median"])
    return {
        "n": n,
        "missed_ticks_worst": max(lp["missed_ticks"] for lp in loops),
        "max_tick_late_ms": round(1e3 * max(lp["max_tick_late_s"] for lp in loops), 1),
        "cpu_per_agent_pct": round(100 * statistics.median(cpus) / duration_s, 1),
        "leader_state_age_median_s": statistics.median(ages) if ages else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="5,10,20")
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args()
    for n in (int(x) for x in args.counts.split(",")):
        print(json.dumps(run(n, args.duration)), flush=True)


if __name__ == "__main__":
    main()
