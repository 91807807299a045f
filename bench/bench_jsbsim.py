"""Real-time factor of N JSBSim aircraft in lockstep with their agents (C2 chain behind a
scripted leader; our autopilot's outer loops once per 0.05 s control period, its inner
loops in JSBSim at the 100 Hz FDM rate).

    .venv/bin/python bench/bench_jsbsim.py [N ...] [--repeat R]    # default 1 3 10, R = 3

Prints, for each N, simulated seconds per second of wall time and of process CPU time,
the best of R runs (CPU time is the steadier figure on a loaded machine; compare builds
by interleaving runs of both on the same machine)."""

from __future__ import annotations

import copy
import math
import sys
import time

from uavform.app import config
from uavform.app.runner import run

CFG = config.resolve("jsbsim/j3cub_c2_turns")
BASE = config.load_dict(CFG)


def scenario(n: int, duration_s: float = 60.0):
    data = copy.deepcopy(BASE)
    data["scenario"]["duration_s"] = duration_s
    leader, wing = data["vehicles"]
    form = data["formation"][0]
    data["vehicles"], data["formation"] = [leader], []
    for i in range(1, n):
        v = copy.deepcopy(wing)
        v["id"] = f"w{i}"
        v["initial"] = dict(v["initial"], north_m=70.7 * i, east_m=70.7 * i, alt_m=1000.0)
        data["vehicles"].append(v)
        f = copy.deepcopy(form)
        f["leader"], f["follower"] = ("leader" if i == 1 else f"w{i - 1}"), f"w{i}"
        data["formation"].append(f)
    return config.scenario_from_dict(data, CFG.parent)


def main(argv: list[str]) -> None:
    repeat = 3
    if "--repeat" in argv:
        i = argv.index("--repeat")
        repeat = int(argv[i + 1])
        argv = argv[:i] + argv[i + 2 :]
    for n in [int(a) for a in argv] or [1, 3, 10]:
        wall = cpu = math.inf
        for _ in range(repeat):
            sc = scenario(n)
            t0, c0 = time.perf_counter(), time.process_time()
            run(sc)
            wall = min(wall, time.perf_counter() - t0)
            cpu = min(cpu, time.process_time() - c0)
        ticks = sc.duration_s / sc.dt_s
        print(f"{n:3d} aircraft: {sc.duration_s / wall:7.1f}x real time "
              f"({wall / ticks * 1e3:.2f} ms per control tick), "
              f"CPU {sc.duration_s / cpu:7.1f}x ({cpu / ticks * 1e3:.2f} ms)")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
