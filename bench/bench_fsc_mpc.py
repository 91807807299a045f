"""Per-step FSC-MPC solve time, H = 6, on the §6.5.1 closed loop (and §6.5.2 start 1).

Run: /tmp/venv/bin/python bench/bench_fsc_mpc.py [--repeats 5] [--reference]
Prints median / p95 / max over all steps of all repeats (the first, warm-up run is
discarded).  ``--reference`` also times the SLSQP reference solve.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uavform.app.thesis_tables import ScheduledReference, reference_651, reference_at_rest
from uavform.controllers._mpc_model import unicycle_step
from uavform.controllers.fsc_mpc import FscMpcController, reference_solve
from uavform.types import LeaderFrameOffset, VehicleState

ZERO = LeaderFrameOffset(0.0, 0.0)


def run(ref: ScheduledReference, start, n: int, use_reference: bool = False) -> list[float]:
    ctrl = FscMpcController()
    dt = ctrl.settings.dt_s
    x, y, th = start
    mem = ctrl.reset()
    times = []
    for k in range(n):
        t = k * dt
        own = VehicleState(t, x, y, 0.0, th, 0.0, 0.0)
        lead = ref.state(t)
        t0 = time.perf_counter()
        if use_reference:
            pb = ctrl.problem(own, lead, ZERO)
            res = ctrl._result(pb, reference_solve(pb, ctrl._warm(mem)))
        else:
            res = ctrl.step(t, own, lead, ZERO, mem)
        times.append(time.perf_counter() - t0)
        mem = res.memory
        v, w = res.output.as_tuple()
        x, y, th = unicycle_step(x, y, th, v, w, dt)
    return times


def report(name: str, times: list[float]) -> None:
    a = np.array(times) * 1e3
    print(
        f"{name:<34} n={a.size:4d}  median {np.median(a):6.3f} ms  "
        f"p95 {np.percentile(a, 95):6.3f} ms  max {a.max():6.3f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--reference", action="store_true")
    args = ap.parse_args()
    cases = {
        "§6.5.1 tracking (60 steps)": (reference_651(), (0.0, 3.0, 0.0), 60),
        "§6.5.2 start 1 (20 steps)": (reference_at_rest(), (1.0, 0.0, 1.5707963267948966), 20),
    }
    for name, (ref, start, n) in cases.items():
        run(ref, start, n)  # warm-up
        times: list[float] = []
        for _ in range(args.repeats):
            times += run(ref, start, n)
        report(f"FSC-MPC SQP, {name}", times)
        if args.reference:
            report(f"SLSQP reference, {name}", run(ref, start, n, use_reference=True))


if __name__ == "__main__":
    main()
