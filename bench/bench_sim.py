"""Benchmarks of the lockstep simulation and the controller steps (rerunnable).

    python bench/bench_sim.py [--repeat N]

Prints the median per-step time of C1, C2, C3 and the §4.4.2 scenario end to end at
100 Hz (run only, and run + log.csv), as times and as a real-time ratio.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

from uavform.app import config
from uavform.app.outputs import write_log
from uavform.app.runner import run
from uavform.controllers.feedback_linearization import FeedbackLinearizationController
from uavform.controllers.robust import RobustController
from uavform.controllers.sliding_mode import SlidingModeController
from uavform.types import FormationSetpoint, VehicleState


def bench_controllers(n: int = 20000) -> dict[str, float]:
    own = VehicleState(1.0, 150.0, 20.0, 900.0, math.pi, 20.0, 0.01, 0.0)
    leader = VehicleState(1.0, 0.0, 0.0, 1000.0, math.pi - 0.1, 17.5, 0.1, 0.0, 0.2, 0.01)
    sp = FormationSetpoint(100.0, 5 * math.pi / 4)
    out = {}
    for ctrl in (FeedbackLinearizationController(), SlidingModeController(), RobustController()):
        lead = leader.pose() if ctrl.name == "C3" else leader
        mem = ctrl.step(0.99, own, lead, sp, ctrl.reset()).memory
        times = []
        step = ctrl.step
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(n):
                step(1.0, own, lead, sp, mem)
            times.append((time.perf_counter() - t0) / n)
        out[ctrl.name] = statistics.median(times)
    return out


def bench_scenario(name: str = "ch4_c2_turns", repeat: int = 5) -> dict[str, float]:
    scenario = config.load(config.resolve(name))
    runs, with_log = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = run(scenario)
            t1 = time.perf_counter()
            write_log(result, Path(tmp) / "log.csv")
            t2 = time.perf_counter()
            runs.append(t1 - t0)
            with_log.append(t2 - t0)
    return {
        "steps": result.steps,
        "duration_s": scenario.duration_s,
        "run_s": statistics.median(runs),
        "run_and_log_s": statistics.median(with_log),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    for name, t in bench_controllers().items():
        print(f"{name} step: median {t * 1e6:.2f} us")
    s = bench_scenario(repeat=args.repeat)
    per_step = s["run_s"] / s["steps"]
    print(
        f"ch4_c2_turns ({s['duration_s']:.0f} s at 100 Hz, {s['steps']} steps): "
        f"run {s['run_s']:.3f} s ({s['duration_s'] / s['run_s']:.0f}x real time, "
        f"{per_step * 1e6:.1f} us/step); run + log.csv {s['run_and_log_s']:.3f} s "
        f"({s['duration_s'] / s['run_and_log_s']:.0f}x)"
    )


if __name__ == "__main__":
    main()
