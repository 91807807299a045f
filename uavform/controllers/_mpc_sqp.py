"""A small tailored SQP for the FSC-MPC problem (6.15).

Problem, for decision u = (u_0, …, u_{H−1}) ∈ R^{2H} (u_i = (v_i, ω_i)):

    min  f(u) = Σ_{i=1..H} ‖y_i‖²_Q + ‖u_{i−1} − ū_{i−1}‖²_R      (6.13)-(6.14)
    s.t. lo ≤ u ≤ hi                                               (u ∈ U)
         c(u_0) = ‖y_1‖²_P − κ ≤ 0,  κ = ρ²‖y_0‖²_P + ε²            (6.15)

with z_{i+1} = F(z_i, u_i) the exact step of the tracking error (6.3) (:mod:`._mpc_model`),
y_i = z_i (Cartesian, tracking) or y_i = z_q(z_i), the polar coordinates (6.8) of the goal
(stabilization; α and φ lifted continuously along the prediction), and ū the input the
penalty is taken about (0, or [v_r cos θ_e, ω_r] for the error input u_e of (6.5)).

Why this method: f is a sum of squares whose Jacobian is cheap to get exactly from the
step Jacobians A_i, B_i (forward sensitivities); the exact Hessian adds the curvature of
the dynamics and of the output map, contracted with the adjoint (second-order adjoint).
The constraints are a box plus *one* smooth inequality that depends only on u_0.  Each SQP
iteration therefore needs one 2H×2H QP with box bounds and a single general row, solved by
a primal active-set method warm-started from the bounds active at the current iterate.
With the MPC's shifted warm start one or two SQP iterations suffice in steady state.

Speed: the model, the adjoint and the constraint are evaluated in scalar Python (``math``)
and the matrix products in a fixed, small number of numpy calls (no per-element numpy).

Feasibility: before the SQP, if the warm start violates (6.15), a feasible u_0 is sought
by minimizing ‖y_1(u_0)‖²_P over the box — a 2-variable problem (:func:`min_first_state`:
a coarse scan over ω with the exact minimizing v for each ω where it is a quadratic, then
projected Gauss-Newton).  If even the minimum exceeds κ, (6.15) is infeasible at this
state and κ is relaxed to that minimum (status RELAXED): the controller then contracts
as much as the input bounds allow and optimizes the tail u_1..u_{H−1} (at most
``max_relaxed_iter`` SQP iterations: u_0 is already fixed).  The SQP keeps the best
feasible iterate and returns it, so a returned solution with status OPTIMAL/SUBOPTIMAL
always satisfies (6.15).
"""

from __future__ import annotations

import math

import numpy as np

from uavform.controllers._mpc_model import (
    error_step,
    error_step_jac,
    polar_output_derivs,
)
from uavform.controllers._mpc_problem import (
    Problem,
    Solution,
    SolveStatus,
    _pnorm2,
    constraint,
    constraint_grad,
    cost_and_z1,
    derivatives,
    first_state,
)
from uavform.controllers._mpc_qp import qp_box_one_row


def _first_state_jac(
    pb: Problem, v: float, w: float
) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """(y_1, ∂y_1/∂u_0 row-major 3×2)."""
    z1, _, b = error_step_jac(pb.z0, v, w, pb.ref_inc[0], pb.dt_s)
    if not pb.polar:
        return z1, b
    y, j, _ = polar_output_derivs(z1, pb.alpha0, pb.phi_shift, pb.min_range_m)
    jb = tuple(
        j[3 * r] * b[c] + j[3 * r + 1] * b[2 + c] + j[3 * r + 2] * b[4 + c]
        for r in range(3)
        for c in range(2)
    )
    return y, jb


def min_first_state(
    pb: Problem, start: tuple[float, float], target: float
) -> tuple[float, float, float]:
    """(v, ω, ‖y_1‖²_P): a point of the box with ‖y_1‖²_P ≤ target if one is found (early
    exit), else the best local minimum found.

    The search is over u_0 only, a 2-D problem.  A scan over 9 values of ω (and the
    start's): for the Cartesian state z_1 is affine in v at fixed ω, so the best v is a
    clipped quadratic minimizer; for the polar state 9 values of v are tried.  Then
    projected Gauss-Newton from the best point, in scalar arithmetic."""
    lo0, lo1 = float(pb.lo[0]), float(pb.lo[1])
    hi0, hi1 = float(pb.hi[0]), float(pb.hi[1])
    p = pb._f[2]
    z0, inc0, t = pb.z0, pb.ref_inc[0], pb.dt_s
    out = pb.output

    def m_of(v: float, w: float) -> float:
        return _pnorm2(p, out(error_step(z0, v, w, inc0, t)))

    v, w = start
    m = m_of(v, w)
    if m <= target:
        return v, w, m
    best = (v, w, m)
    ws = [lo1 + (hi1 - lo1) * k / 8.0 for k in range(9)]
    ws.append(w)
    vs = [lo0 + (hi0 - lo0) * k / 8.0 for k in range(9)]
    for wc in ws:
        if pb.polar:
            cands = vs
        else:
            za = error_step(z0, 0.0, wc, inc0, t)
            zb = error_step(z0, 1.0, wc, inc0, t)
            d = (zb[0] - za[0], zb[1] - za[1], 0.0)
            den = _pnorm2(p, d)
            if den <= 0.0:
                cands = [0.0]
            else:
                cross = _pnorm2(p, (za[0] + d[0], za[1] + d[1], za[2])) - _pnorm2(p, za) - den
                cands = [min(max(-0.5 * cross / den, lo0), hi0)]
        for vc in cands:
            mc = m_of(vc, wc)
            if mc < best[2]:
                best = (vc, wc, mc)
                if mc <= target:
                    return best
    v, w, m = best
    for _ in range(30):
        if m <= target:
            break
        y, jb = _first_state_jac(pb, v, w)
        py = (
            p[0] * y[0] + p[1] * y[1] + p[2] * y[2],
            p[3] * y[0] + p[4] * y[1] + p[5] * y[2],
            p[6] * y[0] + p[7] * y[1] + p[8] * y[2],
        )
        gv = 2.0 * (jb[0] * py[0] + jb[2] * py[1] + jb[4] * py[2])
        gw = 2.0 * (jb[1] * py[0] + jb[3] * py[1] + jb[5] * py[2])
        pj = [  # P·JB (3×2)
            (p[3 * r] * jb[c] + p[3 * r + 1] * jb[2 + c] + p[3 * r + 2] * jb[4 + c])
            for r in range(3)
            for c in range(2)
        ]
        hvv = 2.0 * (jb[0] * pj[0] + jb[2] * pj[2] + jb[4] * pj[4])
        hvw = 2.0 * (jb[0] * pj[1] + jb[2] * pj[3] + jb[4] * pj[5])
        hww = 2.0 * (jb[1] * pj[1] + jb[3] * pj[3] + jb[5] * pj[5])
        # bounds active with the gradient pushing outwards stay fixed
        fix_v = (v <= lo0 and gv > 0.0) or (v >= hi0 and gv < 0.0)
        fix_w = (w <= lo1 and gw > 0.0) or (w >= hi1 and gw < 0.0)
        reg = 1e-12 * (1.0 + hvv + hww)
        if fix_v and fix_w:
            break
        if fix_v:
            sv, sw = 0.0, -gw / (hww + reg)
        elif fix_w:
            sv, sw = -gv / (hvv + reg), 0.0
        else:
            det = (hvv + reg) * (hww + reg) - hvw * hvw
            if det <= 0.0:
                sv, sw = -gv / (hvv + reg), -gw / (hww + reg)
            else:
                sv = -((hww + reg) * gv - hvw * gw) / det
                sw = -((hvv + reg) * gw - hvw * gv) / det
        improved = False
        alpha = 1.0
        for _ in range(20):
            vn = min(max(v + alpha * sv, lo0), hi0)
            wn = min(max(w + alpha * sw, lo1), hi1)
            mn = m_of(vn, wn)
            if mn < m:
                improved = True
                break
            alpha *= 0.5
        if not improved:
            # the projected gradient direction once before giving up
            hd = max(hvv, hww, 1e-12)
            alpha = 1.0 / hd
            for _ in range(30):
                vn = min(max(v - alpha * gv, lo0), hi0)
                wn = min(max(w - alpha * gw, lo1), hi1)
                mn = m_of(vn, wn)
                if mn < m:
                    improved = True
                    break
                alpha *= 0.5
        if not improved:
            break
        converged = m - mn <= 1e-14 * (1.0 + m)
        v, w, m = vn, wn, mn
        if converged:
            break
    return v, w, m


# --------------------------------------------------------------------------------------
# SQP


def solve(
    pb: Problem,
    u_start: np.ndarray,
    max_iter: int = 30,
    tol: float = 1e-8,
    newton_exit: float = 1e-3,
    drop_when_infeasible: bool = False,
    max_relaxed_iter: int | None = None,
) -> Solution:
    """Solve (6.15) from ``u_start`` (clipped to the box).  See module docstring.

    SQP with the exact Hessian of the Lagrangian (shifted to positive definite when it is
    not), the QP of :func:`qp_box_one_row` and an ℓ1-merit backtracking line search.
    Termination: a step below ``tol`` (relative ∞-norm), or a *full* Newton step below
    ``newton_exit`` — with the exact Hessian the next step would be O(‖d‖²).
    In the RELAXED case u_0 is fixed at the best-contracting input and the tail
    u_1..u_{H−1} is optimized for the cost within the box (at most ``max_relaxed_iter``
    iterations, default ``max_iter``) — or, with ``drop_when_infeasible``, (6.15) is
    dropped for this step and the plain finite-horizon problem (6.12) is solved from the
    best-contracting start."""
    n = 2 * pb.horizon
    lo, hi = pb.lo, pb.hi
    u = np.clip(np.asarray(u_start, float), lo, hi)
    kappa = pb.kappa
    relaxed = False
    f, z1 = cost_and_z1(pb, u)
    if not math.isfinite(f):
        return Solution(u, SolveStatus.FAILED, f, 0, 0, z1, kappa)
    c = constraint(pb, z1)
    if c > 0.0:
        # feasibility phase on u_0
        target = kappa * (1.0 - 1e-9)
        v, w, m = min_first_state(pb, (float(u[0]), float(u[1])), target)
        u = u.copy()
        u[0], u[1] = v, w
        if m > kappa:
            relaxed = True
            kappa = m
            if max_relaxed_iter is not None:
                max_iter = min(max_iter, max_relaxed_iter)
            if not drop_when_infeasible:
                lo = lo.copy()
                hi = hi.copy()
                lo[:2] = hi[:2] = u[:2]
    if kappa == pb.kappa and c <= 0.0:
        pb_k = pb  # u unchanged: f, z1, c as evaluated
    else:
        pb_k = pb if kappa == pb.kappa else _with_kappa(pb, kappa)
        f, z1 = cost_and_z1(pb_k, u)
        c = -1.0 if relaxed else constraint(pb_k, z1)
    feas_tol = 1e-12 * (1.0 + kappa)
    if c <= feas_tol:
        best_u, best_f, best_z1 = u.copy(), f, z1
    else:
        best_u, best_f, best_z1 = None, math.inf, z1
    mu = 1.0
    lam = 0.0
    qp_total = 0
    converged = False
    it = 0
    eye = np.eye(n)
    zero_n = np.zeros(n)
    for it in range(1, max_iter + 1):  # noqa: B007 (``it`` is reported)
        f, grad, hess, gn, z1a, cgrad, c_hess = derivatives(pb_k, u)
        a = zero_n.copy()
        if relaxed:
            c = -1.0
        else:
            c = constraint(pb_k, z1a)
            a[:2] = cgrad
        hm = hess
        if lam > 0.0:
            hm = hess.copy()
            hm[:2, :2] += lam * np.array(c_hess)
        exact = True
        try:
            np.linalg.cholesky(hm)
        except np.linalg.LinAlgError:
            exact = False
            # Often only directions blocked by active bounds are non-convex: penalize the
            # bounds predicted active (at the bound, gradient outwards) on the diagonal —
            # the step is then exact Newton on the free variables (quadratic convergence)
            ul_, gl_ = u.tolist(), grad.tolist()
            lo_, hi_ = lo.tolist(), hi.tolist()
            act = [
                i
                for i in range(n)
                if (ul_[i] <= lo_[i] and gl_[i] > 0.0) or (ul_[i] >= hi_[i] and gl_[i] < 0.0)
            ]
            if act and len(act) < n:
                h2 = hm.copy()
                h2[act, act] += 10.0 * (1.0 + float(np.max(np.abs(hm))))
                try:
                    np.linalg.cholesky(h2)
                    hm, exact = h2, True
                except np.linalg.LinAlgError:
                    pass
        if not exact:
            # not convex here: keep the positive part of the second-order terms on top of
            # Gauss-Newton (a plain spectral shift is useless when the atan2 curvature of
            # the polar state near l = 0 gives eigenvalues of −1e5)
            ev, vec = np.linalg.eigh(hm - gn)
            hm = gn + (vec * np.maximum(ev, 0.0)) @ vec.T
            hm += (1e-8 * (1.0 + float(np.max(np.diag(hm))))) * eye
        dlo = np.minimum(lo - u, 0.0)
        dhi = np.maximum(hi - u, 0.0)
        b = -c
        x0 = zero_n
        w_lin = False
        if b < 0.0:
            corner = np.where(a > 0.0, dlo, dhi)
            corner[2:] = 0.0
            amin = float(a @ corner)
            if amin >= b:  # linearization infeasible: the best it allows
                b = amin
                x0 = corner
            else:
                x0 = corner * (b / amin)
            w_lin = True
        w_lo = x0 <= dlo
        w_hi = (x0 >= dhi) & ~w_lo
        d, lam_qp, qit, _ = qp_box_one_row(hm, grad, dlo, dhi, a, b, x0, w_lo, w_hi, w_lin)
        qp_total += qit
        lam = max(lam_qp, 0.0)
        dl = d.tolist()
        dinf = max(abs(x) for x in dl)
        if not math.isfinite(dinf):
            break
        scale = 1.0 + max(abs(x) for x in u.tolist())
        if dinf <= tol * scale:
            converged = True
            break
        # ℓ1 merit line search
        mu = max(mu, 1.5 * lam + 1e-6)
        phi0 = f + mu * max(c, 0.0)
        dphi = float(grad @ d) - mu * max(c, 0.0)
        alpha = 1.0
        accepted = False
        for _ in range(14):
            un = np.clip(u + alpha * d, lo, hi)
            fn, z1n = cost_and_z1(pb_k, un)
            cn = -1.0 if relaxed else constraint(pb_k, z1n)
            phin = fn + mu * max(cn, 0.0)
            if phin <= phi0 + 1e-4 * alpha * min(dphi, 0.0):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            converged = dinf <= 1e3 * tol * scale
            break
        u = un
        if cn <= feas_tol and fn <= best_f:
            best_u, best_f, best_z1 = u.copy(), fn, z1n
        # a full Newton step this small leaves a next step of order ‖d‖² < tol
        if alpha * dinf <= tol * scale or (exact and alpha == 1.0 and dinf <= newton_exit * scale):
            converged = True
            break
    if not relaxed and (best_u is None or not np.array_equal(best_u, u)):
        # the last iterate converged onto (6.15) from outside by rounding: restore
        # feasibility with Newton steps on c along ∇c (u_0 only), then prefer it
        ur = u.copy()
        for _ in range(5):
            fr, z1r = cost_and_z1(pb_k, ur)
            cr = constraint(pb_k, z1r)
            if cr <= 0.0:
                if fr <= best_f + 1e-9 * (1.0 + abs(best_f)) or best_u is None:
                    best_u, best_f, best_z1 = ur, fr, z1r
                break
            _, gv, gw, _ = constraint_grad(pb_k, float(ur[0]), float(ur[1]))
            g2 = max(gv * gv + gw * gw, 1e-30)
            k = (cr * 1.5 + 1e-15) / g2
            ur = ur.copy()
            ur[0] = min(max(ur[0] - k * gv, lo[0]), hi[0])
            ur[1] = min(max(ur[1] - k * gw, lo[1]), hi[1])
        u = best_u if best_u is not None else u
    if best_u is None:
        # the start was infeasible only by rounding and no iterate became feasible
        return Solution(u, SolveStatus.FAILED, f, it, qp_total, z1, kappa)
    if relaxed:
        status = SolveStatus.RELAXED
    elif converged and np.array_equal(best_u, u):
        status = SolveStatus.OPTIMAL
    else:
        status = SolveStatus.SUBOPTIMAL
    return Solution(best_u, status, best_f, it, qp_total, best_z1, kappa)


def _with_kappa(pb: Problem, kappa: float) -> Problem:
    return Problem(
        pb.z0,
        pb.ref_inc,
        pb.ref_speeds_mps,
        pb.ref_turn_rates_rad_s,
        pb.error_penalty,
        pb.dt_s,
        pb.lq,
        pb.lr,
        pb.p,
        pb.lo,
        pb.hi,
        kappa,
        pb.polar,
        pb.alpha0,
        pb.phi_shift,
        pb.min_range_m,
    )


# re-exported: the SQP's public surface (fsc_mpc, tests) stays importable from here
__all__ = [
    "Problem",
    "Solution",
    "SolveStatus",
    "constraint",
    "constraint_grad",
    "cost_and_z1",
    "derivatives",
    "first_state",
    "min_first_state",
    "qp_box_one_row",
    "solve",
]
