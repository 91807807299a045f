"""Robustness margins of the formation controllers against real-autopilot non-idealities.

    python bench/margins.py [--out DIR]

For each controller on its thesis §4.4 scenario (nominal τv = 1 s, τω = 0.5 s, limits
12-35 m/s and |ω| ≤ 0.5 rad/s), finds by bisection the largest command dead time at which
the follower still settles (|e_l| < 1 m and |e_η| < 0.01 rad to the end, and settled more
than 20 s before the end), and the range of airframe turn-rate gain it tolerates; then
flies the "ArduPlane-like" corner (0.4 s dead time, turn gain 0.75 — what the MAVLink
adapter measured against the realistic plane SITL).  Writes margins.json (and prints it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from uavform.app import config
from uavform.app.runner import run

SCENARIOS = {"C1": "ch4_c1_circle", "C2": "ch4_c2_turns", "C3": "ch4_c3_turns"}
#: variants: name -> (controller, extra overrides)
VARIANTS = {
    "C1": ("C1", []),
    "C2": ("C2", []),
    "C3": ("C3", []),
    # C3 with the arctan boundary layer widened (docs/hold_mapping.md)
    "C3w": ("C3", ["formation.wing.controller.settings.switching_width=2.5"]),
    # with dead-time compensation by prediction (uavform/prediction.py), assumed d̂ = 0.3 s
    "C1p": ("C1", ["formation.wing.controller.hold.dead_time_s=0.3"]),
    "C2p": ("C2", ["formation.wing.controller.hold.dead_time_s=0.3"]),
    "C3p": ("C3", ["formation.wing.controller.hold.dead_time_s=0.3"]),
    "C3wp": (
        "C3",
        [
            "formation.wing.controller.settings.switching_width=2.5",
            "formation.wing.controller.hold.dead_time_s=0.3",
        ],
    ),
}
GRID_S = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8)


def settles(variant: str, extra: list[str]) -> tuple[bool, float | None]:
    controller, base = VARIANTS[variant]
    sc = config.load(config.resolve(SCENARIOS[controller]), [*base, *extra])
    s = run(sc).followers["wing"]
    ok = s.settle_time_s is not None and s.settle_time_s < sc.duration_s - 20.0
    return ok, s.settle_time_s


def bisect(pred, lo: float, hi: float, iters: int = 6) -> float:
    """Largest x in [lo, hi] with pred(x) true, assuming pred(lo) and monotonicity."""
    if pred(hi):
        return hi
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if pred(mid):
            lo = mid
        else:
            hi = mid
    return lo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="runs/margins")
    ap.add_argument("--controllers", default=",".join(VARIANTS))
    args = ap.parse_args()
    out: dict[str, dict[str, object]] = {}
    for c in args.controllers.split(","):
        t0 = time.perf_counter()
        res: dict[str, object] = {}
        res["settles_at_dead_time_s"] = {
            f"{d:.1f}": settles(c, [f"vehicles.wing.autopilot.dead_time_s={d}"])[0] for d in GRID_S
        }
        res["dead_time_margin_s"] = bisect(
            lambda d, c=c: settles(c, [f"vehicles.wing.autopilot.dead_time_s={d:.4f}"])[0],
            0.0,
            1.0,
        )
        res["turn_gain_min"] = 1.0 - bisect(
            lambda g, c=c: settles(c, [f"vehicles.wing.autopilot.turn_rate_gain={1 - g:.4f}"])[0],
            0.0,
            0.7,
        )
        res["turn_gain_max"] = 1.0 + bisect(
            lambda g, c=c: settles(c, [f"vehicles.wing.autopilot.turn_rate_gain={1 + g:.4f}"])[0],
            0.0,
            1.0,
        )
        ok, settle = settles(
            c,
            [
                "vehicles.wing.autopilot.dead_time_s=0.4",
                "formation.wing.controller.hold.tau_turn_s=0.12",
                "vehicles.wing.autopilot.turn_rate_gain=0.75",
                "vehicles.wing.autopilot.tau_turn_s=0.12",
            ],
        )
        res["arduplane_like"] = {"settles": ok, "settle_time_s": settle}
        res["wall_s"] = round(time.perf_counter() - t0, 1)
        out[c] = res
        print(c, json.dumps(res), file=sys.stderr, flush=True)
    print(f"{'variant':8s} {'d max':>6s} {'gain':>11s} {'ArduPlane-like':>15s}  settles at d =")
    for name, r in out.items():
        grid = " ".join(
            f"{d}:{'y' if ok else 'n'}" for d, ok in r["settles_at_dead_time_s"].items()
        )
        ap_like = r["arduplane_like"]["settles"]
        print(
            f"{name:8s} {r['dead_time_margin_s']:6.2f} "
            f"{r['turn_gain_min']:.2f}-{r['turn_gain_max']:.2f} {ap_like!s:>15s}  {grid}"
        )
    path = Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "margins.json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
