"""Benchmark of the dual-mode MPC (§5.3): per-solve time of problem (5.6) for H = 6
(median / p95 / max over the solves of the §5.5.3 chain, re-timed in isolation) and the
chain of five end to end (50 s simulated, terminal controllers at 10 Hz).

    /tmp/venv/bin/python bench/bench_dual_mode.py [--repeat N]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.fixtures (a checkout)

import argparse
import math
import statistics
import time

from tests.fixtures.dmpc_reference import RobotStart, run_formation
from uavform.controllers._dmpc_model import CostModel
from uavform.controllers.dual_mode_mpc import DualModeMPC, DualModeSettings, TerminalKind, solve
from uavform.types import LeaderFrameOffset

STARTS = {
    "1": RobotStart(0.0, 0.0, math.pi, 20.0),
    "2": RobotStart(50.0, 10.0, math.pi, 20.0),
    "3": RobotStart(100.0, -10.0, math.pi, 20.0),
    "4": RobotStart(150.0, 10.0, math.pi, 20.0),
    "5": RobotStart(200.0, -10.0, math.pi, 20.0),
}
OFF = LeaderFrameOffset(-20.0, 0.0)
EDGES = [("1", "2", OFF), ("2", "3", OFF), ("3", "4", OFF), ("4", "5", OFF)]


def schedule(t: float) -> tuple[float, float]:
    k = math.floor(t / 0.5 + 1e-9)
    return (20.0, 0.2) if 11 <= k <= 70 else (20.0, 0.0)


def chain(kind: TerminalKind, call_dt: float) -> float:
    st = DualModeSettings(terminal=kind, terminal_dt_s=call_dt)
    ctrls = {i: DualModeMPC(st) for i in "2345"}
    t0 = time.perf_counter()
    run_formation(EDGES, STARTS, {"1": schedule}, ctrls, 50.0, call_dt, 0.5, 6)
    return time.perf_counter() - t0


def solve_times(repeat: int) -> list[float]:
    """Time solve() on the MPC instances met along the chain (conventional MPC, so that
    every instant is a solve: 4 followers x 100 instants)."""
    captured: list[tuple[CostModel, list]] = []
    original = solve

    import uavform.controllers.dual_mode_mpc as dm

    def spy(model, warm, bounds, settings):
        captured.append((model, list(warm)))
        return original(model, warm, bounds, settings)

    dm.solve = spy  # type: ignore[assignment]
    try:
        st = DualModeSettings(terminal=TerminalKind.NONE, terminal_dt_s=None)
        ctrls = {i: DualModeMPC(st) for i in "2345"}
        run_formation(EDGES, STARTS, {"1": schedule}, ctrls, 50.0, 0.5, 0.5, 6)
    finally:
        dm.solve = original  # type: ignore[assignment]
    st = DualModeSettings()
    times = []
    for model, warm in captured:
        best = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            solve(model, warm, st.bounds, st)
            best = min(best, time.perf_counter() - t0)
        times.append(best)
    return times


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    times = sorted(solve_times(args.repeat))
    n = len(times)
    p95 = times[min(n - 1, math.ceil(0.95 * n) - 1)]
    print(f"solve (5.6), H = 6, {n} instances (best of {args.repeat}):")
    print(
        f"  median {1e3 * statistics.median(times):.2f} ms   p95 {1e3 * p95:.2f} ms   "
        f"max {1e3 * times[-1]:.2f} ms"
    )
    for kind in (TerminalKind.ROBUST, TerminalKind.SBC):
        for call_dt in (0.1, 0.5):
            walls = [chain(kind, call_dt) for _ in range(args.repeat)]
            print(
                f"chain of 5, 50 s, terminal {kind.value:6s} at {call_dt:.1f} s: "
                f"wall {min(walls):.3f} s (best of {args.repeat})"
            )


if __name__ == "__main__":
    main()
