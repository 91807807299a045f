"""Benchmark the batched lockstep engine (uavform.batch) against the scalar runner.

    .venv/bin/python bench/bench_batch.py [--runs 1000] [--repeat 3]

Prints (1) one §4.4.2 run (200 s at 100 Hz, 2 vehicles): scalar runner vs the compiled
kernel, wall time and real-time factor; (2) a batch of ``--runs`` §4.4.2 runs with τv, τω
and the dead time varied, in one process: wall time and µs per vehicle-step (pack and
kernel separately); (3) why the kernel is compiled: a numpy-vectorised tick of the same
arithmetic (C2, the hold mapping, the vehicle step) over R runs, µs per tick at R = 1, 100,
1000.  The first kernel call compiles (cached afterwards: uavform/batch/_jit.py); it is timed
apart.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from uavform.app import config
from uavform.app.runner import run
from uavform.batch.engine import run_batch, run_packed
from uavform.batch.pack import pack


def _best(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def single_run(repeat: int) -> None:
    s = config.load(config.resolve("thesis/ch4_c2_turns"))
    t0 = time.perf_counter()
    run_batch([s])
    first = time.perf_counter() - t0
    scalar, _ = _best(lambda: run(s), repeat)
    batch, _ = _best(lambda: run_batch([s]), max(repeat, 5))
    print(f"first kernel call (load or compile + run): {first:.2f} s")
    print(
        f"§4.4.2 single run ({s.duration_s:g} s): scalar {scalar * 1e3:.0f} ms "
        f"({s.duration_s / scalar:.0f}x real time), batch kernel {batch * 1e3:.1f} ms "
        f"({s.duration_s / batch:.0f}x real time); ratio {scalar / batch:.0f}x"
    )


def many_runs(runs: int, repeat: int) -> None:
    rng = np.random.default_rng(1)
    base = config.resolve("thesis/ch4_c2_turns")
    t0 = time.perf_counter()
    scenarios = [
        config.load(
            base,
            [
                f"vehicles.wing.autopilot.tau_speed_s={rng.uniform(0.5, 2.0)!r}",
                f"vehicles.wing.autopilot.tau_turn_s={rng.uniform(0.25, 1.0)!r}",
                f"formation.wing.controller.hold.dead_time_s={rng.uniform(0.005, 0.3)!r}",
            ],
        )
        for _ in range(runs)
    ]
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    inp = pack(scenarios)
    t_pack = time.perf_counter() - t0
    best, _ = _best(lambda: run_packed(inp), repeat)
    steps = runs * inp.n_steps * len(inp.vehicle_ids)
    print(
        f"{runs} runs of §4.4.2 in one process: config load {t_load:.1f} s "
        f"({t_load / runs * 1e3:.1f} ms/run), pack {t_pack:.2f} s, kernel {best:.2f} s "
        f"= {best / steps * 1e6:.3f} µs per vehicle-step"
    )


def numpy_tick(r: int, ticks: int = 200) -> float:
    """µs per tick of a numpy-vectorised C2 + hold mapping + vehicle step over ``r`` runs
    (the arithmetic of one follower and one leader; no dead time)."""
    rng = np.random.default_rng(0)
    n = rng.uniform(100, 200, r)
    e = rng.uniform(-20, 20, r)
    psi = np.full(r, np.pi)
    v = np.full(r, 20.0)
    w = np.zeros(r)
    ln, le, lpsi = np.zeros(r), np.zeros(r), np.full(r, np.pi)
    vj, wj = 17.5, 0.0
    ref = v.copy()
    wd_prev = np.zeros(r)
    wdot_f = np.zeros(r)
    a_v, b_w, c_w = np.exp(-0.01), 0.5 * (1 - np.exp(-0.02)), np.exp(-0.02)
    t0 = time.perf_counter()
    for _ in range(ticks):
        dn, de = ln - n, le - e
        eta = np.mod(np.pi + np.arctan2(de, dn) - lpsi, 2 * np.pi)
        gam = np.mod(lpsi + eta - psi + np.pi, 2 * np.pi) - np.pi
        l = np.maximum(np.sqrt(dn * dn + de * de), 1.0)
        e1 = 100.0 - l
        e2 = np.mod(3.93 - eta + np.pi, 2 * np.pi) - np.pi
        sg, cg, se, ce = np.sin(gam), np.cos(gam), np.sin(eta), np.cos(eta)
        ldot = v * cg - vj * ce
        etadot = (vj * se - v * sg) / l - wj
        ed1, ed2 = -ldot, -etadot
        t1 = -(-sg * etadot) * v + (-(se * etadot) * vj + sg * v * wj)
        t2 = -((-cg / l) * etadot + sg / (l * l) * ldot) * v + (
            -(ce * etadot / l - se * ldot / (l * l)) * vj + cg / l * v * wj
        )
        r1, r2 = ed1 + 2 * e1, ed2 + 2 * e2
        w1 = -t1 - 2 * ed1 - (r1 + np.arctan(r1))
        w2 = -t2 - 2 * ed2 - (r2 + np.arctan(r2))
        u1 = -cg * w1 + l * sg * w2
        u2 = (-sg * w1 - l * cg * w2) / v
        ref = np.clip(ref + u1 * 0.01, 12, 35)
        vc = np.clip(ref + u1, 12, 35)
        wdm = np.clip(u2, -0.5, 0.5)
        wdot_f = wdot_f + 0.2 * ((wdm - wd_prev) / 0.01 - wdot_f)
        wd_prev = wdm
        wc = np.clip(wdm + 0.5 * wdot_f, -0.5, 0.5)
        dv, dw = v - vc, w - wc
        for s, wt in ((0.0011, 0.0028), (0.005, 0.0044), (0.0089, 0.0028)):
            ps = psi + wc * s + dw * s
            vs = wt * (vc + dv * (1 - s))
            n = n + vs * np.cos(ps)
            e = e + vs * np.sin(ps)
        v = vc + dv * a_v
        psi = np.mod(psi + wc * 0.01 + dw * b_w + np.pi, 2 * np.pi) - np.pi
        w = wc + dw * c_w
        ln = ln - 17.5 * 0.01
    return (time.perf_counter() - t0) / ticks * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    single_run(args.repeat)
    many_runs(args.runs, args.repeat)
    for r in (1, 100, 1000):
        us = numpy_tick(r)
        print(f"numpy-vectorised tick, R = {r}: {us:.0f} µs per tick = {us / r:.2f} µs per run")


if __name__ == "__main__":
    main()
