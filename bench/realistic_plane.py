"""C1, C2, C3 (and C3 with a wider boundary layer) against the realistic ArduPlane-like
SITL over MAVLink, with the ideal plant and lockstep for comparison.

    python bench/realistic_plane.py [--speedup 10] [--out runs/realistic_plane]
                                    [--variants C1,C2,C3,C3w,C1p,...]
                                    [--plants realistic,ideal,lockstep]

Variants: C1, C2, C3 with the thesis gains, C3w (arctan boundary layer 2.5), and each with
the agent's dead-time compensation (``p``: ``hold.dead_time_s = 0.3``); ``...cal``: the hold
mapping calibrated to the realistic plant (CALIBRATION below: measured turn lag and dead
time, TECS speed-rate limits); ``C1t...``: C1 on the §4.4.2 turns scenario; ``C1tk4cal``
(``C1k4cal`` on the circle): C1 with K = diag(4, 2), an overdamped range channel;
``C2k05cal`` / ``C3k05cal``: C2 / C3 with a slow bearing channel (docs/mavlink.md).  Each variant
flies its thesis §4.4 scenario (C1: circle, 60 s; C2, C3: three turns, 200 s)
at δT = 0.1 s (what MAVLink carries: telemetry ≤ 25 Hz) via ``uavform simulate --via
mavlink`` in-process (every vehicle a SITL process), and the same scenario in lockstep at
the same δT.  Reports per run: final and tail (last 20 s, max) formation errors, the max
error through the leader's turns after the initial transient (t ≥ 30 s for the turn
scenarios, t ≥ 20 s for the circle), settle time (|e_l| < 1 m and |e_η| < 0.01 rad to the
end), saturation fraction, missed ticks.  Prints a table and writes realistic_plane.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from uavform.app import config
from uavform.app.mavlink_run import MavlinkRunOptions, run_mavlink
from uavform.app.runner import run

# the same scenarios and variants as the in-process margins study
sys.path.insert(0, str(Path(__file__).resolve().parent))
from margins import SCENARIOS, VARIANTS

#: where "through the turns, after the initial transient" starts
TURNS_FROM_S = {"C1": 20.0, "C2": 30.0, "C3": 30.0}
#: the hold mapping told what the realistic plant does (docs/mavlink.md, "Calibrating")
CALIBRATION = [
    "formation.wing.controller.hold.tau_turn_s=0.12",
    "formation.wing.controller.hold.dead_time_s=0.4",
    "formation.wing.controller.hold.max_accel_mps2=1.2",
    "formation.wing.controller.hold.max_decel_mps2=0.8",
    "formation.wing.controller.hold.tau_speed_s=0.5",
]
_C1_ON_TURNS = ["formation.wing.controller.type=C1", "formation.wing.controller.settings={}"]
#: name -> (scenario of controller, overrides) for variants beyond bench/margins.py's
EXTRA_VARIANTS: dict[str, tuple[str, list[str]]] = {
    "C1cal": ("C1", CALIBRATION),
    "C1k4cal": ("C1", ["formation.wing.controller.settings={k1=4.0,k2=2.0}", *CALIBRATION]),
    "C2cal": ("C2", CALIBRATION),
    "C3wcal": ("C3", ["formation.wing.controller.settings.switching_width=2.5", *CALIBRATION]),
    "C1tcal": ("C2", [*_C1_ON_TURNS, *CALIBRATION]),
    "C1tk4cal": (
        "C2",
        [
            "formation.wing.controller.type=C1",
            "formation.wing.controller.settings={k1=4.0,k2=2.0}",
            *CALIBRATION,
        ],
    ),
    "C1tk83cal": (
        "C2",
        [
            "formation.wing.controller.type=C1",
            "formation.wing.controller.settings={k1=8.0,k2=3.0}",
            *CALIBRATION,
        ],
    ),
    # slower bearing channel (k2 = 0.5) and a softer switching term
    "C2k05cal": (
        "C2",
        [
            "formation.wing.controller.settings.k2=0.5",
            "formation.wing.controller.settings.switching_gain=0.25",
            *CALIBRATION,
        ],
    ),
    "C3k05cal": (
        "C3",
        [
            "formation.wing.controller.settings.k2=0.5",
            "formation.wing.controller.settings.beta2=1.0",
            "formation.wing.controller.settings.switching_width=5.0",
            *CALIBRATION,
        ],
    ),
}
ALL_VARIANTS = {**VARIANTS, **EXTRA_VARIANTS}
TAIL_S = 20.0
PERIOD = ["scenario.control_period_s=0.1"]


def metrics(rows: list[tuple[Any, ...]], summary: Any, duration_s: float, turns_from_s: float):
    wing = [r for r in rows if r[1] == "wing"]
    last = wing[-1]

    def peak(t0: float) -> tuple[float, float]:
        sel = [r for r in wing if r[0] >= t0 - 1e-9]
        return max(abs(r[14]) for r in sel), max(abs(r[15]) for r in sel)

    tail = peak(duration_s - TAIL_S)
    turns = peak(turns_from_s)
    return {
        "final_range_error_m": last[14],
        "final_bearing_error_rad": last[15],
        "tail_max_range_error_m": tail[0],
        "tail_max_bearing_error_rad": tail[1],
        "turns_max_range_error_m": turns[0],
        "turns_max_bearing_error_rad": turns[1],
        "settle_time_s": summary.settle_time_s,
        "saturated_fraction": summary.saturated_fraction,
        "min_range_m": summary.min_range_m,
    }


def one(variant: str, mode: str, speedup: float) -> dict[str, Any]:
    controller, extra = ALL_VARIANTS[variant]
    sc = config.load(config.resolve(SCENARIOS[controller]), [*PERIOD, *extra])
    t0 = time.perf_counter()
    if mode == "lockstep":
        res = run(sc)
        out: dict[str, Any] = {}
    else:
        res = run_mavlink(sc, MavlinkRunOptions(speedup=speedup, realistic=mode == "realistic"))
        loop = res.extra["loop"]
        out = {"missed_ticks": loop["missed_ticks"], "speedup": speedup}
    out.update(metrics(res.rows, res.followers["wing"], sc.duration_s, TURNS_FROM_S[controller]))
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out


def fmt(x: Any, spec: str) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "nan"
    return format(x, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--out", default="runs/realistic_plane")
    ap.add_argument("--variants", default=",".join(VARIANTS))  # any of ALL_VARIANTS
    ap.add_argument("--plants", default="realistic,ideal,lockstep")
    args = ap.parse_args()
    results: dict[str, dict[str, Any]] = {}
    for v in args.variants.split(","):
        results[v] = {}
        for mode in args.plants.split(","):
            r = one(v, mode, args.speedup)
            results[v][mode] = r
            print(v, mode, json.dumps(r), file=sys.stderr, flush=True)
    head = (
        f"{'ctrl':8s} {'plant':9s} {'final e_l':>10s} {'final e_η':>10s} {'tail e_l':>9s} "
        f"{'tail e_η':>9s} {'turns e_l':>9s} {'turns e_η':>9s} {'settle':>7s} {'sat':>5s}"
    )
    print(head)
    print("-" * len(head))
    for v, by_mode in results.items():
        for mode, r in by_mode.items():
            print(
                f"{v:8s} {mode:9s} {fmt(r['final_range_error_m'], '10.3f')} "
                f"{fmt(r['final_bearing_error_rad'], '10.4f')} "
                f"{fmt(r['tail_max_range_error_m'], '9.2f')} "
                f"{fmt(r['tail_max_bearing_error_rad'], '9.4f')} "
                f"{fmt(r['turns_max_range_error_m'], '9.2f')} "
                f"{fmt(r['turns_max_bearing_error_rad'], '9.4f')} "
                f"{fmt(r['settle_time_s'], '7.1f')} {fmt(r['saturated_fraction'], '5.2f')}"
            )
    path = Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "realistic_plane.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {path / 'realistic_plane.json'}")


if __name__ == "__main__":
    main()
