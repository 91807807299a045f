"""Per-step FSC-MPC solve time, H = 6, on the §6.5.1 closed loop (and §6.5.2 start 1).

Run: /tmp/venv/bin/python bench/bench_fsc_mpc.py [--repeats 5] [--reference]
Prints median / p95 / max over all steps of all repeats (the first, warm-up run is
discarded), the SQP iteration counts (machine-independent: one iteration = one exact
Hessian + one QP) and solves per second.  ``--reference`` also times the SLSQP reference
solve.  On a shared machine pin it, e.g. ``taskset -c 1 python bench/bench_fsc_mpc.py``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uavform.app.thesis_tables import ScheduledReference, reference_651, reference_at_rest
from uavform.controllers._mpc_model import unicycle_step
from uavform.controllers._mpc_reference import reference_solve
from uavform.controllers.fsc_mpc import (
    FscMpcController,
    FscMpcSettings,
    MpcState,
)
from uavform.types import LeaderFrameOffset, VehicleState

ZERO = LeaderFrameOffset(0.0, 0.0)


ITERS: list[int] = []


def run(
    ref: ScheduledReference, start, n: int, use_reference: bool = False, state=None
) -> list[float]:
    ctrl = FscMpcController(FscMpcSettings(state=state) if state else None)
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
        ITERS.append(int(res.info["iterations"]))
        mem = res.memory
        v, w = res.output.as_tuple()
        x, y, th = unicycle_step(x, y, th, v, w, dt)
    return times


def report(name: str, times: list[float]) -> None:
    a = np.array(times) * 1e3
    it = np.array(ITERS[-a.size :])
    print(
        f"{name:<44} n={a.size:4d}  median {np.median(a):6.3f} ms  "
        f"p95 {np.percentile(a, 95):6.3f} ms  max {a.max():6.3f} ms  "
        f"{1e3 * a.size / a.sum():6.0f} solves/s  SQP iterations mean {it.mean():.2f} "
        f"median {np.median(it):.0f} max {it.max()}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--reference", action="store_true")
    args = ap.parse_args()
    half = 1.5707963267948966
    cases = {
        "§6.5.1 tracking (60 steps)": (reference_651(), (0.0, 3.0, 0.0), 60, None),
        "§6.5.2 start 1, polar (20 steps)": (
            reference_at_rest(),
            (1.0, 0.0, half),
            20,
            MpcState.AUTO,
        ),
        "§6.5.2 start 2, polar (20 steps)": (
            reference_at_rest(),
            (-0.5, 0.867, half),
            20,
            MpcState.AUTO,
        ),
        "§6.5.2 start 1, Cartesian (20 steps)": (
            reference_at_rest(),
            (1.0, 0.0, half),
            20,
            MpcState.CARTESIAN,
        ),
    }
    for name, (ref, start, n, state) in cases.items():
        run(ref, start, n, state=state)  # warm-up
        times: list[float] = []
        for _ in range(args.repeats):
            times += run(ref, start, n, state=state)
        report(f"FSC-MPC SQP, {name}", times)
        if args.reference:
            times = run(ref, start, n, use_reference=True, state=state)
            report(f"SLSQP reference, {name}", times)


if __name__ == "__main__":
    main()
