"""The compiled lockstep kernel: many runs of one formation, each run the scalar reference
path's arithmetic in the same order (uavform.app.fleet / agent, sim.vehicle, uavform.hold,
uavform.prediction, C1 (4.15), C2 (4.24), C3 (4.30)) — compiled with numba.

Plain arrays in, plain arrays out; :mod:`uavform.batch.pack` builds them from validated
:class:`~uavform.scenario.Scenario` objects and checks that a scenario is one this kernel
covers.  The layout of every array is given by the index constants below (numba reads
module-level integers as compile-time constants).

Why compiled, not numpy over runs (bench/bench_batch.py, docs/campaign.md): a
numpy-vectorised tick costs ~200 array operations whatever the batch size — ≈ 100 µs per
tick at one run, 0.35 µs per run at 1,000 runs — so it cannot make a single run faster than
the scalar path; the compiled per-run loop costs ≈ 0.3 µs per vehicle-step at any batch
size (more with a long dead time: the predictor).
"""

from __future__ import annotations

import math

import numpy as np

from uavform.batch._jit import jit
from uavform.batch.formulas import (
    TWO_PI,
    approach,
    arc,
    clip,
    g_solve_sc,
    minmax,
    polar,
    py_mod,
    s_terms_sc,
    sliding_terms_sc,
    step_position,
    switch,
    tecs_up_rate_mps2,
    toward,
    vk_squared_term_sc,
    wrap_pi,
)

# --- vehicle parameters: vpar[r, v, :] ---
VP_VMIN, VP_VMAX, VP_WMAX, VP_CLIMB, VP_SINK = 0, 1, 2, 3, 4
VP_TAU_V, VP_TAU_W, VP_GAIN = 5, 6, 7
VP_DELAY = 8  # dead-time steps of the vehicle's pipeline
VP_UNICYCLE = 9  # 1.0: a ground vehicle (keeps its altitude)
VP_HAS_ALT = 10  # 1.0: altitude lag (4.3); 0.0: h follows h_c
VP_NQ = 11  # quadrature nodes used (3 · substeps)
VP_END_A, VP_END_B, VP_END_C = 12, 13, 14  # lags at s = δT (HoldingStep)
VP_ALT = 15  # 8 entries: the two rows of the altitude transition
VP_NSEG = 23  # schedule segments
VP_SHAPE_W, VP_SHAPE_V = 24, 25  # leader shaping: turn-rate / speed slew (uavform.shaping)
VP_SHAPED = 26  # 1.0: the schedule is shaped
N_VP = 27

# --- follower parameters: fpar[r, f, :] ---
FP_TYPE = 0  # 1 = C1, 2 = C2, 3 = C3
FP_K1, FP_K2 = 1, 2
FP_LIN, FP_SWG = 3, 4  # C2: φ(r) = c·r + a·s(r)
FP_SWKIND, FP_SWWIDTH = 5, 6  # 0 sign, 1 arctan, 2 saturation
FP_BETA1, FP_BETA2 = 7, 8  # C3
FP_TRK_A, FP_TRK_B = 9, 10  # C3's α-β tracker
FP_RGUARD, FP_SGUARD = 11, 12
FP_H_TAUV, FP_H_TAUW, FP_H_KV, FP_H_KW = 13, 14, 15, 16  # hold mapping
FP_H_FILT, FP_H_BLEED, FP_H_ACC, FP_H_DEC = 17, 18, 19, 20
FP_PERIOD = 21  # controller period, s
FP_EVERY = 22  # ticks per controller period
FP_NDELAY = 23  # in-flight commands predicted over (dead-time compensation)
FP_SP = 24  # 7 entries: l^d, η^d, alt offset, l̇^d, η̇^d, l̈^d, η̈^d
FP_P_END_A, FP_P_END_B, FP_P_END_C = 31, 32, 33  # predictor model's lags at s = period
FP_METRICS_FROM = 34  # summary metrics from this time
FP_T_HALF = 35  # campaign RMS from this time (half the run)
FP_GOV = 36  # 1.0: the reference governor (uavform.governor) is on
FP_GOV_LMAX, FP_GOV_BMAX = 37, 38
FP_GOV_RR, FP_GOV_RA, FP_GOV_BR, FP_GOV_BA = 39, 40, 41, 42
FP_C3_LEAD = 43  # 1.0: C3's leader_terms = estimated (robust.LeaderTerms)
FP_H_ACC_REF = 44  # hold mapping: the speed FP_H_ACC holds at (∝ 1/V; 0: constant)
N_FP = 45
#: predictor quadrature (one sub-interval, 3 nodes): ppar[r, f, node, (w·h, s, a, b)]
N_PNODES = 3

# --- per-follower results: out[r, f, :] ---
M_FINAL_EL, M_FINAL_EB = 0, 1
M_SETTLED_FROM = 2  # NaN: not settled at the end
M_MAX_V, M_MAX_W, M_MIN_RANGE, M_ENERGY = 3, 4, 5, 6
M_SAT, M_UPDATES = 7, 8
M_L2, M_B2, M_N, M_LMAX, M_BMAX = 9, 10, 11, 12, 13  # from metrics_from_s
M_H_L2, M_H_B2, M_H_N = 14, 15, 16  # from half the run
M_ALL_LMAX, M_ALL_BMAX = 17, 18  # whole run
M_EV_RANGE, M_EV_SPEED, M_EV_NONFINITE = 19, 20, 21  # guard / non-finite events
N_M = 22

#: trace columns per vehicle and tick (the log row's): n, e, h, ψ, V, ω, V_c, ω_c, h_c,
#: then for followers e_l, e_η (NaN for scripted vehicles)
N_TRACE = 11

SETTLE_RANGE_M = 1.0
SETTLE_BEARING_RAD = 0.01


@jit
def run_batch(
    dt, n_steps, order, lead_of, follower_of, x0, vpar, nodes, seg, fpar, pnodes,
    out, series, stride, trace,
):  # fmt: skip
    """Run every run r of the batch for ``n_steps`` control periods of ``dt``.

    ``order``: vehicle indices, leaders first; ``follower_of[v]``: v's follower slot or −1
    (scripted); ``lead_of[f]``: follower f's leader vehicle.  ``x0[r, v]``: the 7-state of
    (4.2)-(4.3) (models.py); ``vpar``/``fpar``: see the index
    constants; ``nodes[r, v, q]``: the vehicle step's quadrature (w·h, s, a, b);
    ``seg[r, v, j]``: schedule segments (t, V, ω, h or NaN); ``pnodes[r, f, q]``: the
    predictor's.  Fills ``out[r, f]`` (M_*), ``series[r, f, p]`` (|e_l| every ``stride``
    ticks) and, if it has ticks, ``trace[r, v, k]`` (N_TRACE columns)."""
    n_runs, n_veh = vpar.shape[0], vpar.shape[1]
    n_fol = fpar.shape[1]
    with_trace = trace.shape[2] > 0
    max_delay = 1
    max_nd = 1
    for r in range(n_runs):
        for v in range(n_veh):
            max_delay = max(max_delay, int(vpar[r, v, VP_DELAY]))
        for f in range(n_fol):
            max_nd = max(max_nd, int(fpar[r, f, FP_NDELAY]))
    for r in range(n_runs):
        X = x0[r].copy()
        cmd = np.empty((n_veh, 3))
        alt_ref = np.empty(n_veh)
        prev = np.empty((n_veh, 2))
        pipe = np.empty((n_veh, max_delay, 2))
        pidx = np.zeros(n_veh, np.int64)
        nseg = np.zeros(n_veh, np.int64)
        sched = np.empty((n_veh, 3))
        shaped = np.empty((n_veh, 2))
        for v in range(n_veh):
            p = vpar[r, v]
            cmd[v, 0], cmd[v, 1], cmd[v, 2] = X[v, 3], X[v, 4], X[v, 5]
            alt_ref[v] = X[v, 5]
            prev[v, 0], prev[v, 1] = X[v, 3], X[v, 4]
            for j in range(int(p[VP_DELAY])):
                pipe[v, j, 0] = X[v, 3]
                pipe[v, j, 1] = X[v, 4] / p[VP_GAIN]
            # the fleet loop's initial command of a scripted vehicle (fleet.initial_command)
            sched[v, 0] = min(max(X[v, 3], p[VP_VMIN]), p[VP_VMAX])
            sched[v, 1], sched[v, 2] = X[v, 4], X[v, 5]
            shaped[v, 0], shaped[v, 1] = sched[v, 0], sched[v, 1]
        # agents (created at the first tick from the observed states)
        hold = np.empty((n_fol, 3))  # V_ref, ω_d, ω̇_d
        last = np.empty((n_fol, 3))
        infl = np.empty((n_fol, max_nd, 3))
        iidx = np.zeros(n_fol, np.int64)
        trk = np.zeros((n_fol, 8))  # C3: t, n, e, ψ, v_n, v_e, ω, samples
        gov = np.zeros((n_fol, 5))  # governor: started, l_v, l̇_v, η_v, η̇_v
        acc = out[r]
        for f in range(n_fol):
            acc[f, :] = 0.0
            acc[f, M_MIN_RANGE] = np.inf
            acc[f, M_SETTLED_FROM] = np.nan
        obs = np.empty(10)
        lobs = np.empty(10)
        for k in range(n_steps + 1):
            t = k * dt
            for i in range(n_veh):
                v = order[i]
                p = vpar[r, v]
                f = follower_of[v]
                if f < 0:  # a scripted vehicle: its schedule
                    j = nseg[v]
                    while j < p[VP_NSEG] and seg[r, v, j, 0] <= t + 1e-9:
                        sched[v, 0] = seg[r, v, j, 1]
                        sched[v, 1] = seg[r, v, j, 2]
                        if not math.isnan(seg[r, v, j, 3]):
                            sched[v, 2] = seg[r, v, j, 3]
                        j += 1
                    nseg[v] = j
                    if with_trace:
                        _observe(X, cmd, pipe, pidx, prev, vpar, r, v, t, dt, False, obs)
                    vc, wc = sched[v, 0], sched[v, 1]
                    if p[VP_SHAPED] > 0.0:  # uavform.shaping.shape
                        wc = toward(shaped[v, 1], wc, p[VP_SHAPE_W] * dt)
                        vc = toward(shaped[v, 0], vc, p[VP_SHAPE_V] * dt)
                        shaped[v, 0], shaped[v, 1] = vc, wc
                    _send(cmd, p, v, vc, wc, sched[v, 2])
                    if with_trace:
                        _trace_row(trace, r, v, k, obs, cmd[v, 0], cmd[v, 1], cmd[v, 2])
                        trace[r, v, k, 9] = np.nan
                        trace[r, v, k, 10] = np.nan
                    continue
                q = fpar[r, f]
                lv = lead_of[f]
                _observe(X, cmd, pipe, pidx, prev, vpar, r, v, t, dt, False, obs)
                _observe(X, cmd, pipe, pidx, prev, vpar, r, lv, t, dt, follower_of[lv] < 0, lobs)
                if k == 0:  # HoldMapper.reset, the in-flight queue (hold what it does)
                    hold[f, 0] = clip(obs[5], p[VP_VMIN], p[VP_VMAX])
                    hold[f, 1] = obs[6]
                    hold[f, 2] = 0.0
                    for j in range(int(q[FP_NDELAY])):
                        infl[f, j, 0], infl[f, j, 1], infl[f, j, 2] = obs[5], obs[6], obs[3]
                if k == 0 or k % int(q[FP_EVERY]) == 0:
                    _update(r, f, t, obs, lobs, q, p, pnodes, hold, last, infl, iidx, trk, gov, acc)
                _send(cmd, p, v, last[f, 0], last[f, 1], last[f, 2])
                el, eb = _record(acc[f], q, t, obs, lobs, last[f], dt)
                if k % stride == 0:
                    series[r, f, k // stride] = abs(el)
                if with_trace:
                    _trace_row(trace, r, v, k, obs, last[f, 0], last[f, 1], last[f, 2])
                    trace[r, v, k, 9] = el
                    trace[r, v, k, 10] = eb
            if k < n_steps:
                for v in range(n_veh):
                    _advance(X, cmd, alt_ref, prev, pipe, pidx, vpar, nodes, r, v, dt)


@jit
def _trace_row(trace, r, v, k, obs, vc, wc, hc):
    trace[r, v, k, 0] = obs[1]
    trace[r, v, k, 1] = obs[2]
    trace[r, v, k, 2] = obs[3]
    trace[r, v, k, 3] = obs[4]
    trace[r, v, k, 4] = obs[5]
    trace[r, v, k, 5] = obs[6]
    trace[r, v, k, 6] = vc
    trace[r, v, k, 7] = wc
    trace[r, v, k, 8] = hc


@jit
def _send(cmd, p, v, vc, wc, hc):
    """SimVehicle.send: clip to the limits (VehicleLimits.clamp)."""
    wmax = p[VP_WMAX]
    if p[VP_VMIN] <= vc <= p[VP_VMAX] and -wmax <= wc <= wmax:
        cmd[v, 0], cmd[v, 1] = vc, wc
    else:
        cmd[v, 0] = minmax(vc, p[VP_VMIN], p[VP_VMAX])
        cmd[v, 1] = minmax(wc, -wmax, wmax)
    cmd[v, 2] = hc


@jit
def _observe(X, cmd, pipe, pidx, prev, vpar, r, v, t, dt, reference, o):
    """SimVehicle.latest_state (or reference_state) into ``o``: t, n, e, h, ψ, V, ω, ḣ,
    V̇, ω̇."""
    p = vpar[r, v]
    tv, tw, gain = p[VP_TAU_V], p[VP_TAU_W], p[VP_GAIN]
    d = int(p[VP_DELAY])
    if d:
        v_in, w_in = pipe[v, pidx[v], 0], pipe[v, pidx[v], 1]
    else:
        v_in, w_in = cmd[v, 0], cmd[v, 1]
    sv, sw = X[v, 3], X[v, 4]
    vdot = (v_in - sv) / tv if tv > 0.0 else (sv - prev[v, 0]) / dt
    wdot = (w_in * gain - sw) / tw if tw > 0.0 else (sw - prev[v, 1]) / dt
    o[0], o[1], o[2], o[3], o[4] = t, X[v, 0], X[v, 1], X[v, 5], X[v, 2]
    o[5], o[6], o[7], o[8], o[9] = sv, sw, X[v, 6], vdot, wdot
    if reference and not (d or (tv > 0.0 and tw > 0.0)):
        if tv == 0.0:
            o[5] = cmd[v, 0]
        if tw == 0.0:
            o[6] = cmd[v, 1] * gain


@jit
def _advance(X, cmd, alt_ref, prev, pipe, pidx, vpar, nodes, r, v, dt):
    """SimVehicle.advance: one period with the command in force (HoldingStep.step)."""
    p = vpar[r, v]
    if p[VP_UNICYCLE] > 0.0:
        rate = 0.0
        alt_ref[v] = X[v, 5]
    else:
        want = (cmd[v, 2] - alt_ref[v]) / dt
        rate = min(max(want, -p[VP_SINK]), p[VP_CLIMB])
    prev[v, 0], prev[v, 1] = X[v, 3], X[v, 4]
    v_in, w_in = cmd[v, 0], cmd[v, 1]
    d = int(p[VP_DELAY])
    if d:
        i = pidx[v]
        ov, ow = pipe[v, i, 0], pipe[v, i, 1]
        pipe[v, i, 0], pipe[v, i, 1] = v_in, w_in
        pidx[v] = (i + 1) % d
        v_in, w_in = ov, ow
    gain = p[VP_GAIN]
    if gain != 1.0:
        w_in *= gain
    n, e, psi, v0, w0, h, hd = X[v, 0], X[v, 1], X[v, 2], X[v, 3], X[v, 4], X[v, 5], X[v, 6]
    alt_cmd = alt_ref[v]
    dv = v0 - v_in
    dw = w0 - w_in
    n, e = step_position(n, e, psi, v_in, w_in, dv, dw, nodes[r, v], int(p[VP_NQ]))
    v1 = v_in + dv * p[VP_END_A]
    w1 = w_in + dw * p[VP_END_C]
    psi1 = psi + w_in * dt + dw * p[VP_END_B]
    if p[VP_HAS_ALT] > 0.0:
        a = VP_ALT
        h1 = p[a] * h + p[a + 1] * hd + p[a + 2] * alt_cmd + p[a + 3] * rate
        hd1 = p[a + 4] * h + p[a + 5] * hd + p[a + 6] * alt_cmd + p[a + 7] * rate
    else:
        h1 = alt_cmd + rate * dt
        hd1 = rate
    X[v, 0], X[v, 1], X[v, 2], X[v, 3] = n, e, wrap_pi(psi1), v1
    X[v, 4], X[v, 5], X[v, 6] = w1, h1, hd1
    alt_ref[v] += rate * dt


@jit
def _update(r, f, t, obs, lobs, q, p, pnodes, hold, last, infl, iidx, trk, gov, acc):
    """FollowerAgent.update for C1/C2/C3: predict over the dead time, the law, the hold
    mapping; the command goes to ``last[f]`` and the in-flight queue."""
    period = q[FP_PERIOD]
    nd = int(q[FP_NDELAY])
    # own state where the next command takes effect (prediction.predict_own)
    st_t, n, e, psi, sv, sw = obs[0], obs[1], obs[2], obs[4], obs[5], obs[6]
    ln, le, lh, lpsi, lv, lw = lobs[1], lobs[2], lobs[3], lobs[4], lobs[5], lobs[6]
    lt, lhd, lvdot, lwdot = lobs[0], lobs[7], lobs[8], lobs[9]
    ctype = int(q[FP_TYPE])
    if nd:
        ea, eb, ec = q[FP_P_END_A], q[FP_P_END_B], q[FP_P_END_C]
        for j in range(nd):
            c = infl[f, (iidx[f] + j) % nd]
            vc, wc = c[0], c[1]
            dv = sv - vc
            dw = sw - wc
            n, e = step_position(n, e, psi, vc, wc, dv, dw, pnodes[r, f], N_PNODES)
            psi = wrap_pi(psi + wc * period + dw * eb)
            sv = vc + dv * ea
            sw = wc + dw * ec
        st_t = obs[0] + period * nd
        if ctype != 3:  # prediction.extrapolate of the leader's state
            hz = st_t - lt
            if hz > 0.0:
                dn, de = arc(lv, lw, lpsi, hz)
                lt = lt + hz
                ln, le = ln + dn, le + de
                lh = lh + lhd * hz
                lpsi = wrap_pi(lpsi + lw * hz)
    sp = FP_SP
    sp_l, sp_b, sp_ld, sp_bd, sp_la, sp_ba = (
        q[sp], q[sp + 1], q[sp + 3], q[sp + 4], q[sp + 5], q[sp + 6],
    )  # fmt: skip
    if q[FP_GOV] > 0.0:  # the reference governor (uavform.governor.govern)
        g_rng, g_brg, _ = polar(ln, le, lpsi, n, e, psi)
        sp_l, sp_b, sp_ld, sp_bd, sp_la, sp_ba = _govern(
            gov[f], g_rng, g_brg, q[sp], q[sp + 1], q, period
        )
    rg, sg = q[FP_RGUARD], q[FP_SGUARD]
    k1, k2 = q[FP_K1], q[FP_K2]
    if ctype == 3:  # C3: the α-β tracker on the leader's pose (robust.track_leader)
        ta, tb = q[FP_TRK_A], q[FP_TRK_B]
        pt, pn_, pe_, ph_ = lobs[0], lobs[1], lobs[2], lobs[4]
        if trk[f, 7] == 0.0:
            trk[f, 0], trk[f, 1], trk[f, 2], trk[f, 3] = pt, pn_, pe_, ph_
            trk[f, 4], trk[f, 5], trk[f, 6], trk[f, 7] = 0.0, 0.0, 0.0, 1.0
        else:
            tdt = pt - trk[f, 0]
            if tdt > 0.0:
                prn = trk[f, 1] + trk[f, 4] * tdt
                pre = trk[f, 2] + trk[f, 5] * tdt
                prh = trk[f, 3] + trk[f, 6] * tdt
                rn, re, rh = pn_ - prn, pe_ - pre, wrap_pi(ph_ - prh)
                if trk[f, 7] == 1.0:
                    vn = (pn_ - trk[f, 1]) / tdt
                    ve = (pe_ - trk[f, 2]) / tdt
                    w = wrap_pi(ph_ - trk[f, 3]) / tdt
                    trk[f, 0], trk[f, 1], trk[f, 2], trk[f, 3] = pt, pn_, pe_, ph_
                    trk[f, 4], trk[f, 5], trk[f, 6], trk[f, 7] = vn, ve, w, 2.0
                else:
                    trk[f, 4] = trk[f, 4] + tb * rn / tdt
                    trk[f, 5] = trk[f, 5] + tb * re / tdt
                    trk[f, 6] = trk[f, 6] + tb * rh / tdt
                    trk[f, 0] = pt
                    trk[f, 1] = prn + ta * rn
                    trk[f, 2] = pre + ta * re
                    trk[f, 3] = wrap_pi(prh + ta * rh)
                    trk[f, 7] += 1.0
        lpsi = ph_
        ln, le = pn_, pe_
        lead_t = st_t - trk[f, 0]
        if lead_t > 0.0:
            ln = trk[f, 1] + trk[f, 4] * lead_t
            le = trk[f, 2] + trk[f, 5] * lead_t
            lpsi = trk[f, 3] + trk[f, 6] * lead_t
        vj = trk[f, 4] * math.cos(trk[f, 3]) + trk[f, 5] * math.sin(trk[f, 3])
        wj = trk[f, 6]
    else:
        vj, wj = lv, lw
    # measure + error_state (_formation)
    l_true, eta, gam = polar(ln, le, lpsi, n, e, psi)
    l = l_true
    v = sv
    if l < rg:
        l = rg
        acc[f, M_EV_RANGE] += 1.0
    if abs(v) < sg:
        v = sg if v >= 0.0 else -sg
        acc[f, M_EV_SPEED] += 1.0
    e1 = sp_l - l_true
    e2 = wrap_pi(sp_b - eta)
    sgam, cgam, seta, ceta = math.sin(gam), math.cos(gam), math.sin(eta), math.cos(eta)
    ldot = v * cgam - vj * ceta
    etadot = (vj * seta - v * sgam) / l - wj
    ed1 = sp_ld - ldot
    ed2 = sp_bd - etadot
    if ctype == 1:  # C1 (4.15)
        s1, s2 = s_terms_sc(l, sgam, cgam, seta, ceta, v, vj, wj, lvdot, lwdot)
        w1 = -sp_la + s1 - k1 * ed1 - e1
        w2 = -sp_ba + s2 - k2 * ed2 - e2
    elif ctype == 2:  # C2 (4.24)
        t1, t2 = sliding_terms_sc(l, sgam, cgam, seta, ceta, v, vj, wj, lvdot, lwdot, ldot, etadot)
        r1 = ed1 + k1 * e1
        r2 = ed2 + k2 * e2
        kind, width = int(q[FP_SWKIND]), q[FP_SWWIDTH]
        phi1 = q[FP_LIN] * r1 + q[FP_SWG] * switch(kind, r1, width)
        phi2 = q[FP_LIN] * r2 + q[FP_SWG] * switch(kind, r2, width)
        w1 = -sp_la - t1 - k1 * ed1 - phi1
        w2 = -sp_ba - t2 - k2 * ed2 - phi2
    else:  # C3 (4.30)
        if q[FP_C3_LEAD] > 0.0:  # S (4.13) at the tracker's (V̂_j, ω̂_j, 0, 0)
            s1, s2 = s_terms_sc(l, sgam, cgam, seta, ceta, v, vj, wj, 0.0, 0.0)
        else:
            q1, q2 = vk_squared_term_sc(l, sgam, cgam)
            s1, s2 = q1 * v * v, q2 * v * v
        kind, width = int(q[FP_SWKIND]), q[FP_SWWIDTH]
        w1 = (
            -sp_la + s1 - 2.0 * k1 * ed1 - k1 * k1 * e1
            - q[FP_BETA1] * switch(kind, e1, width)
        )  # fmt: skip
        w2 = (
            -sp_ba + s2 - 2.0 * k2 * ed2 - k2 * k2 * e2
            - q[FP_BETA2] * switch(kind, e2, width)
        )  # fmt: skip
    u1, u2 = g_solve_sc(l, sgam, cgam, v, w1, w2)
    if not (math.isfinite(u1) and math.isfinite(u2)):
        u1 = u2 = 0.0
        acc[f, M_EV_NONFINITE] += 1.0
    # the hold mapping (uavform.hold.HoldMapper.map, ExtendedInput)
    vmin, vmax, wmax = p[VP_VMIN], p[VP_VMAX], p[VP_WMAX]
    a = u1
    a_max = q[FP_H_ACC]
    if a_max > 0.0:
        if q[FP_H_ACC_REF] > 0.0:  # TECS's up rate at the speed flown
            a_max = tecs_up_rate_mps2(sv, a_max, q[FP_H_ACC_REF])
        if a > a_max:
            a = a_max
    if q[FP_H_DEC] > 0.0 and a < -q[FP_H_DEC]:
        a = -q[FP_H_DEC]
    rate_clipped = a != u1
    ref = hold[f, 0] + a * period
    if q[FP_H_BLEED] > 0.0:
        ref += (sv - ref) * min(1.0, period / q[FP_H_BLEED])
    ref_c = clip(ref, vmin, vmax)
    v_want = ref_c + q[FP_H_TAUV] * a + q[FP_H_KV] * (ref_c - sv)
    vc = clip(v_want, vmin, vmax)
    wd = clip(u2, -wmax, wmax)
    raw_rate = (wd - hold[f, 1]) / period
    filt = min(1.0, period / q[FP_H_FILT]) if q[FP_H_FILT] > 0.0 else 1.0
    wdot = hold[f, 2] + filt * (raw_rate - hold[f, 2])
    w_want = wd + q[FP_H_TAUW] * wdot + q[FP_H_KW] * (wd - sw)
    wc = clip(w_want, -wmax, wmax)
    sat = rate_clipped or ref_c != ref or vc != v_want or wd != u2 or wc != w_want
    hold[f, 0], hold[f, 1], hold[f, 2] = ref_c, wd, wdot
    alt_cmd = lh + q[sp + 2]
    last[f, 0], last[f, 1], last[f, 2] = vc, wc, alt_cmd
    if nd:
        i = iidx[f]
        infl[f, i, 0], infl[f, i, 1], infl[f, i, 2] = vc, wc, alt_cmd
        iidx[f] = (i + 1) % nd
    if sat:
        acc[f, M_SAT] += 1.0
    acc[f, M_UPDATES] += 1.0


@jit
def _govern(g, range_m, bearing_rad, l_d, eta_d, q, dt):
    """uavform.governor.govern on memory ``g`` (started, l_v, l̇_v, η_v, η̇_v): the set
    point (l, η, l̇, η̇, l̈, η̈) handed to the law."""
    eta_min, eta_max = 0.5 * math.pi, 1.5 * math.pi
    if g[0] == 0.0:
        g[0], g[1], g[2] = 1.0, max(range_m, 1.0), 0.0
        g[3], g[4] = clip(bearing_rad, eta_min, eta_max), 0.0
    l_v, l_dot, l_acc = approach(g[1], g[2], l_d, q[FP_GOV_RR], q[FP_GOV_RA], dt)
    eta_target = g[3] + wrap_pi(eta_d - g[3])
    e_v, e_dot, e_acc = approach(g[3], g[4], eta_target, q[FP_GOV_BR], q[FP_GOV_BA], dt)
    lmax, bmax = q[FP_GOV_LMAX], q[FP_GOV_BMAX]
    lo, hi = range_m - lmax, range_m + lmax
    if not lo <= l_v <= hi:
        l_v, l_dot, l_acc = clip(l_v, lo, hi), 0.0, 0.0
    d_eta = wrap_pi(e_v - bearing_rad)
    if abs(d_eta) > bmax:
        e_v = bearing_rad + math.copysign(bmax, d_eta)
        e_dot = e_acc = 0.0
    l_v = max(l_v, 1.0)
    e_v = clip(py_mod(e_v, TWO_PI), eta_min, eta_max)
    g[1], g[2], g[3], g[4] = l_v, l_dot, e_v, e_dot
    return l_v, e_v, l_dot, e_dot, l_acc, e_acc


@jit
def _record(m, q, t, obs, lobs, cmd, dt):
    """FollowerAgent.record's statistics (and the campaign's): returns (e_l, e_η)."""
    rng, brg, _ = polar(lobs[1], lobs[2], lobs[4], obs[1], obs[2], obs[4])
    e_l = q[FP_SP] - rng
    e_b = wrap_pi(q[FP_SP + 1] - brg)
    vc, wc = cmd[0], cmd[1]
    m[M_ENERGY] += (vc * vc + wc * wc) * dt
    if abs(vc) > m[M_MAX_V]:
        m[M_MAX_V] = abs(vc)
    if abs(wc) > m[M_MAX_W]:
        m[M_MAX_W] = abs(wc)
    if rng < m[M_MIN_RANGE]:
        m[M_MIN_RANGE] = rng
    ael, aeb = abs(e_l), abs(e_b)
    if t >= q[FP_METRICS_FROM] - 1e-9:
        m[M_L2] += e_l * e_l
        m[M_B2] += e_b * e_b
        m[M_N] += 1.0
        m[M_LMAX] = max(m[M_LMAX], ael)
        m[M_BMAX] = max(m[M_BMAX], aeb)
    if t >= q[FP_T_HALF]:
        m[M_H_L2] += e_l * e_l
        m[M_H_B2] += e_b * e_b
        m[M_H_N] += 1.0
    m[M_ALL_LMAX] = max(m[M_ALL_LMAX], ael)
    m[M_ALL_BMAX] = max(m[M_ALL_BMAX], aeb)
    if ael < SETTLE_RANGE_M and aeb < SETTLE_BEARING_RAD:
        if math.isnan(m[M_SETTLED_FROM]):
            m[M_SETTLED_FROM] = t
    else:
        m[M_SETTLED_FROM] = np.nan
    m[M_FINAL_EL] = e_l
    m[M_FINAL_EB] = e_b
    return e_l, e_b
