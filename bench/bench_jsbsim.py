"""Real-time factor of N JSBSim aircraft in lockstep with their agents (C2 chain behind a
scripted leader, our autopilot at the FDM rate, 0.05 s control period).

    .venv/bin/python bench/bench_jsbsim.py [N ...]     # default 1 3 10

Prints simulated seconds per wall second for each N (run on a quiet machine)."""

from __future__ import annotations

import copy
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
    for n in [int(a) for a in argv] or [1, 3, 10]:
        sc = scenario(n)
        t0 = time.perf_counter()
        run(sc)
        wall = time.perf_counter() - t0
        print(f"{n:3d} aircraft: {sc.duration_s / wall:7.1f}x real time "
              f"({wall / (sc.duration_s / sc.dt_s) * 1e3:.2f} ms per control tick)")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
