"""The QP of one SQP iteration (:mod:`._mpc_sqp`): box bounds and a single general row,
solved by a primal active-set method warm-started from the active bounds."""

from __future__ import annotations

import numpy as np


def qp_box_one_row(
    hm: np.ndarray,
    g: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    a: np.ndarray,
    b: float,
    x0: np.ndarray,
    w_lo: np.ndarray,
    w_hi: np.ndarray,
    w_lin: bool,
    max_iter: int = 60,
) -> tuple[np.ndarray, float, int, bool]:
    """Primal active-set QP (Nocedal & Wright, Alg. 16.3) from a feasible ``x0`` whose
    working set (w_lo, w_hi, w_lin) holds with equality at x0.  After a full (unblocked)
    step the multipliers are checked at once.  Returns (x, λ_lin, iterations, converged).

    Bookkeeping in Python lists; numpy only for the equality-constrained solves."""
    n = g.size
    x = x0.tolist()
    lo_l, hi_l, a_l = lo.tolist(), hi.tolist(), a.tolist()
    wl, wh = w_lo.tolist(), w_hi.tolist()
    grad_a = hm @ x0 + g
    grad = grad_a.tolist()
    lam = 0.0
    gscale = 1e-11 * (1.0 + max(abs(v) for v in grad))
    rng = range(n)
    for it in range(1, max_iter + 1):
        idx = [i for i in rng if not (wl[i] or wh[i])]
        lam = 0.0
        pf = None
        k = len(idx)
        if k:
            hff = hm[np.ix_(idx, idx)] if k < n else hm
            af = [a_l[i] for i in idx]
            rhs = [-grad[i] for i in idx]
            if w_lin and sum(v * v for v in af) > 1e-24:
                kkt = np.zeros((k + 1, k + 1))
                kkt[:k, :k] = hff
                kkt[:k, k] = af
                kkt[k, :k] = af
                rhs.append(0.0)
                sol = np.linalg.solve(kkt, rhs).tolist()
                pf = sol[:k]
                lam = sol[k]
            else:
                pf = np.linalg.solve(hff, rhs).tolist()
        blocked = False
        if pf is not None and max(abs(v) for v in pf) > 1e-14 * (1.0 + max(abs(v) for v in x)):
            alpha = 1.0
            block = -1
            kind = 0
            for j, i in enumerate(idx):
                p = pf[j]
                if p > 1e-15:
                    r = (hi_l[i] - x[i]) / p
                elif p < -1e-15:
                    r = (lo_l[i] - x[i]) / p
                else:
                    continue
                if r < alpha:
                    alpha, block = max(r, 0.0), i
                    kind = 1 if p > 0.0 else -1
            if not w_lin:
                ap = sum(a_l[i] * pf[j] for j, i in enumerate(idx))
                if ap > 1e-15:
                    r_lin = (b - sum(a_l[i] * x[i] for i in rng)) / ap
                    if r_lin < alpha:
                        alpha, kind = max(r_lin, 0.0), 2
            step = [alpha * p for p in pf]
            for j, i in enumerate(idx):
                x[i] += step[j]
            hcols = hm[:, idx] if k < n else hm
            grad_a = grad_a + hcols @ step
            grad = grad_a.tolist()
            if kind == 1:
                x[block] = hi_l[block]
                wh[block] = True
                blocked = True
            elif kind == -1:
                x[block] = lo_l[block]
                wl[block] = True
                blocked = True
            elif kind == 2:
                w_lin = True
                blocked = True
        if blocked:
            continue
        # at the minimizer on the working set: multipliers
        lin = lam if w_lin else 0.0
        worst = -gscale
        drop = None
        for i in rng:
            if wh[i]:
                m = -(grad[i] + lin * a_l[i])
                if m < worst:
                    worst, drop = m, ("hi", i)
        for i in rng:
            if wl[i]:
                m = grad[i] + lin * a_l[i]
                if m < worst:
                    worst, drop = m, ("lo", i)
        if w_lin and lam < worst:
            drop = ("lin", -1)
        if drop is None:
            return np.array(x), lin, it, True
        if drop[0] == "hi":
            wh[drop[1]] = False
        elif drop[0] == "lo":
            wl[drop[1]] = False
        else:
            w_lin = False
    return np.array(x), lam if w_lin else 0.0, max_iter, False


# --------------------------------------------------------------------------------------
# Feasibility phase: min ‖y_1(u_0)‖²_P over the box (2 variables)
