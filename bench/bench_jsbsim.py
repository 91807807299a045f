"""Real-time factor of N JSBSim aircraft in lockstep with their agents (C2 chain behind a
scripted leader; our autopilot's outer loops once per 0.05 s control period, its inner
loops in JSBSim at the 100 Hz FDM rate).

    .venv/bin/python bench/bench_jsbsim.py [N ...] [--repeat R] [--workers W[,W ...]]
                                              # default 1 3 10, R = 3, W = 1 (in-process)

Prints, for each N and each W (``run(..., workers=W)``: the processes stepping the
aircraft, ``auto`` = one per usable CPU), simulated seconds per second of wall time and of
CPU time (this process's and its reaped workers'), the best of R runs; the W are
interleaved run by run (CPU time is the steadier figure on a loaded machine, wall time the
real-time factor; compare builds by interleaving runs of both on the same machine)."""

from __future__ import annotations

import copy
import math
import resource
import sys
import time

from uavform.app import config
from uavform.app.runner import run

CFG = config.resolve("jsbsim/j3cub_c2_turns")
BASE = config.load_dict(CFG)


def chain_data(n: int, duration_s: float = 60.0) -> dict:
    """The scenario table of the chain: the config's scripted leader and n - 1 copies of its
    follower, each behind the previous one (tests/sim/test_jsbsim_workers.py flies it too)."""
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
    return data


def scenario(n: int, duration_s: float = 60.0):
    return config.scenario_from_dict(chain_data(n, duration_s), CFG.parent)


def _cpu_s() -> float:
    """CPU time of this process and of its reaped children (the workers, once joined)."""
    me, kids = (resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _option(argv: list[str], name: str, default: str) -> tuple[str, list[str]]:
    if name not in argv:
        return default, argv
    i = argv.index(name)
    if i + 1 >= len(argv):
        sys.exit(f"bench_jsbsim: {name} needs a value")
    return argv[i + 1], argv[:i] + argv[i + 2 :]


def main(argv: list[str]) -> None:
    text, argv = _option(argv, "--repeat", "3")
    repeat = int(text)
    text, argv = _option(argv, "--workers", "1")
    workers = [w if w == "auto" else int(w) for w in text.split(",")]
    for n in [int(a) for a in argv] or [1, 3, 10]:
        wall = dict.fromkeys(workers, math.inf)
        cpu = dict.fromkeys(workers, math.inf)
        for r in range(repeat):
            # interleaved, each W meeting the machine's load alike, first and second in
            # turn (a process's second run of a scenario is a few % faster than its first)
            for w in workers if r % 2 == 0 else workers[::-1]:
                sc = scenario(n)
                t0, c0 = time.perf_counter(), _cpu_s()
                run(sc, workers=w)
                wall[w] = min(wall[w], time.perf_counter() - t0)
                cpu[w] = min(cpu[w], _cpu_s() - c0)
        ticks = sc.duration_s / sc.dt_s
        for w in workers:
            t, c = wall[w], cpu[w]
            print(f"{n:3d} aircraft, workers {w!s:>4}: "
                  f"{sc.duration_s / t:7.1f}x real time ({t / ticks * 1e3:.2f} ms per control "
                  f"tick), CPU {sc.duration_s / c:7.1f}x ({c / ticks * 1e3:.2f} ms)")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
