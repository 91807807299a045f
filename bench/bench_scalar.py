"""Benchmark of the scalar reference path, piece by piece (rerunnable; issue 11 item 4).

    python bench/bench_scalar.py [--n N] [--repeats K] [--runs R]
    python bench/bench_scalar.py --controllers            # C1-C3 only (a few seconds)
    python bench/bench_scalar.py --compare TREE [--rounds M]

Prints the median time per call of C1, C2, C3 ``step()`` on a realistic state (C3 with a
fresh leader pose each call, as it runs), of the hold
mapping, of one full agent tick (``FollowerAgent.update`` + ``record``), of one vehicle
advance + state, and the wall time and real-time factor of one lockstep run of thesis
§4.4.2 (``ch4_c2_turns``: 200 s at 100 Hz, 2 vehicles).  Each per-call figure is the
median over ``--repeats`` batches of ``--n`` calls (``time.perf_counter_ns``), with the best
batch in brackets (what a loaded machine lets through).

``--compare TREE`` times C1-C3 of another copy of the package against this one, in
alternating fresh processes (``PYTHONPATH=TREE``; e.g. ``git archive REV uavform | tar -x -C
TREE``), ``--rounds`` each: on a loaded machine only interleaved figures compare; it prints
each tree's best and median per-round median.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from sim.vehicle import InitialState, SimVehicle
from uavform.app import config
from uavform.app.agent import FollowerAgent, PlanBoard
from uavform.app.runner import run
from uavform.controllers.feedback_linearization import FeedbackLinearizationController
from uavform.controllers.robust import RobustController
from uavform.controllers.sliding_mode import SlidingModeController
from uavform.hold import HoldMapper, HoldMappingSettings
from uavform.models import HoldingParams
from uavform.types import FormationSetpoint, Pose, VehicleKind, VehicleLimits, VehicleState

SCENARIO = "thesis/ch4_c2_turns"
# mid-manoeuvre states of §4.4.2 (follower behind and to the side of a turning leader)
OWN = VehicleState(1.0, 150.0, 20.0, 900.0, math.pi, 20.0, 0.01, 0.0)
LEADER = VehicleState(1.0, 0.0, 0.0, 1000.0, math.pi - 0.1, 17.5, 0.1, 0.0, 0.2, 0.01)
SP = FormationSetpoint(100.0, 5 * math.pi / 4)


def per_call_ns(fn: Callable[[], object], n: int, repeats: int) -> tuple[float, float]:
    """(median, best) over ``repeats`` batches of the time per call of ``fn``, in ns."""
    fn()
    batches = []
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter_ns()
            for _ in range(n):
                fn()
            batches.append((time.perf_counter_ns() - t0) / n)
    finally:
        gc.enable()
    return statistics.median(batches), min(batches)


def bench_controllers(n: int, repeats: int) -> dict[str, tuple[float, float]]:
    out = {}
    for ctrl in (FeedbackLinearizationController(), SlidingModeController()):
        step = ctrl.step
        out[f"{ctrl.name} step()"] = per_call_ns(
            lambda step=step: step(1.0, OWN, LEADER, SP, None), n, repeats
        )
    out["C3 step()"] = bench_c3(n, repeats)
    return out


def bench_c3(n: int, repeats: int) -> tuple[float, float]:
    """C3 as it runs: a new leader pose every step, one control period old (so the α-β
    tracker updates and the leader is extrapolated to the follower's time, each step)."""
    ctrl = RobustController()
    dt = 0.01
    own_at, pose_at = [], []
    for k in range(n + 3):
        t = 1.0 + k * dt
        own_at.append(dataclasses.replace(OWN, t_s=t, north_m=OWN.north_m - 17.5 * k * dt))
        pose_at.append(
            Pose(t - dt, LEADER.north_m - 17.5 * k * dt, LEADER.east_m, LEADER.alt_m,
                 LEADER.heading_rad + 0.1 * k * dt)
        )  # fmt: skip
    warm = ctrl.reset()
    for k in range(3):
        warm = ctrl.step(own_at[k].t_s, own_at[k], pose_at[k], SP, warm).memory
    pairs = list(zip(own_at[3:], pose_at[3:], strict=True))
    step = ctrl.step
    batches = []
    gc.disable()
    try:
        for _ in range(repeats):
            mem = warm
            t0 = time.perf_counter_ns()
            for own, pose in pairs:
                mem = step(1.0, own, pose, SP, mem).memory
            batches.append((time.perf_counter_ns() - t0) / n)
    finally:
        gc.enable()
    return statistics.median(batches), min(batches)


def bench_hold(n: int, repeats: int) -> dict[str, tuple[float, float]]:
    hold = HoldMapper(VehicleLimits(), 0.01, HoldMappingSettings(tau_speed_s=1.0, tau_turn_s=0.5))
    mem = hold.reset(OWN)
    out = SlidingModeController().step(1.0, OWN, LEADER, SP, None).output
    return {"hold map()": per_call_ns(lambda: hold.map(out, OWN, 1000.0, mem), n, repeats)}


def bench_agent(n: int, repeats: int) -> dict[str, tuple[float, float]]:
    scenario = config.load(config.resolve(SCENARIO))
    spec = scenario.followers[0]
    agent = FollowerAgent(spec, scenario.dt_s, scenario.vehicle(spec.follower).limits, OWN)
    board = PlanBoard({})
    sp = spec.setpoint

    def tick() -> None:
        agent.update(1.0, OWN, LEADER, sp, board)
        agent.record(1.0, OWN, LEADER, sp, 0.01, False)

    return {"agent tick (update + record)": per_call_ns(tick, n, repeats)}


def bench_vehicle(n: int, repeats: int) -> dict[str, tuple[float, float]]:
    veh = SimVehicle(
        VehicleKind.FIXED_WING,
        InitialState(150.0, 20.0, 900.0, math.pi, 20.0),
        VehicleLimits(),
        HoldingParams(),
        0.01,
    )

    def tick() -> None:
        veh.advance()
        veh.latest_state()

    return {"vehicle advance + latest_state": per_call_ns(tick, n, repeats)}


def bench_run(runs: int) -> tuple[int, float, float, float]:
    """(steps, simulated s, median wall s, best wall s) of the §4.4.2 lockstep run."""
    scenario = config.load(config.resolve(SCENARIO))
    walls = []
    for _ in range(runs):
        t0 = time.perf_counter_ns()
        result = run(scenario)
        walls.append((time.perf_counter_ns() - t0) * 1e-9)
    return result.steps, scenario.duration_s, statistics.median(walls), min(walls)


def compare(tree: str, rounds: int, n: int, repeats: int) -> None:
    """C1-C3 ``step()`` of ``tree``'s package against this one's, interleaved (module doc)."""
    here = str(Path(__file__).resolve().parents[1])
    trees = [("this tree", here), (tree, str(Path(tree).resolve()))]
    medians: dict[str, dict[str, list[float]]] = {name: {} for name, _ in trees}
    for k in range(rounds):
        for name, path in trees if k % 2 == 0 else trees[::-1]:
            env = dict(os.environ, PYTHONPATH=os.pathsep.join([path, here]))
            cmd = [sys.executable, __file__, "--controllers", "--json", f"--n={n}",
                   f"--repeats={repeats}"]  # fmt: skip
            out = subprocess.run(cmd, env=env, cwd=path, capture_output=True, text=True,
                                 check=True).stdout  # fmt: skip
            for ctrl, (median, _) in json.loads(out).items():
                medians[name].setdefault(ctrl, []).append(median)
    for name, figures in medians.items():
        print(name)
        for ctrl, ms in figures.items():
            print(f"  {ctrl:10s} best median {min(ms) / 1000:5.2f} us, median of "
                  f"{len(ms)} medians {statistics.median(ms) / 1000:5.2f} us")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="calls per batch")
    ap.add_argument("--repeats", type=int, default=7, help="batches per figure")
    ap.add_argument("--runs", type=int, default=5, help="§4.4.2 runs (median wall time)")
    ap.add_argument("--controllers", action="store_true", help="C1-C3 step() only")
    ap.add_argument("--json", action="store_true", help="--controllers as JSON (for --compare)")
    ap.add_argument("--compare", metavar="TREE", help="C1-C3 of TREE's package vs this one")
    ap.add_argument("--rounds", type=int, default=6, help="--compare: processes per tree")
    args = ap.parse_args()
    if args.compare:
        compare(args.compare, args.rounds, args.n, args.repeats)
        return
    if args.controllers:
        figures = bench_controllers(args.n, args.repeats)
        if args.json:
            print(json.dumps(figures))
            return
        for name, (median, best) in figures.items():
            print(f"{name:34s} median {median / 1000:6.2f} us  [best {best / 1000:6.2f}]")
        return
    figures: dict[str, tuple[float, float]] = {}
    for bench in (bench_controllers, bench_hold, bench_agent, bench_vehicle):
        figures.update(bench(args.n, args.repeats))
    for name, (median, best) in figures.items():
        print(f"{name:34s} median {median / 1000:6.2f} us  [best {best / 1000:6.2f}]")
    steps, sim_s, wall, best = bench_run(args.runs)
    print(
        f"{SCENARIO} ({sim_s:.0f} s at 100 Hz, {steps} steps, 2 vehicles): median wall "
        f"{wall:.3f} s over {args.runs} runs = {sim_s / wall:.0f}x real time, "
        f"{wall / steps * 1e6:.1f} us per tick  [best {best:.3f} s = {sim_s / best:.0f}x]"
    )


if __name__ == "__main__":
    main()
