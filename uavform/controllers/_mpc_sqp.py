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
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from uavform.controllers._mpc_model import (
    error_step,
    error_step_all,
    error_step_jac,
    polar_output,
    polar_output_derivs,
)


class SolveStatus(Enum):
    OPTIMAL = 0  # KKT point to tolerance, (6.15) with the configured ρ holds
    SUBOPTIMAL = 1  # iteration limit: best feasible iterate, (6.15) holds
    RELAXED = 2  # (6.15) infeasible over U at this state; ρ relaxed to the best achievable
    FAILED = 3  # no usable solution (non-finite numbers): caller's fallback


@dataclass(frozen=True, slots=True)
class Problem:
    """One instance of (6.15) along a reference trajectory given one step at a time
    (``ref_inc``, ``ref_speeds_mps``, ``ref_turn_rates_rad_s``: H entries each).
    ``polar``: the state in (6.13)-(6.15) is z_q (6.8) of the error, with α = ``alpha0``
    and φ = α − θ_e + ``phi_shift`` at t_k (see
    :func:`~uavform.controllers._mpc_model.polar_output`)."""

    z0: tuple[float, float, float]  # tracking error z_e (6.3) at t_k
    ref_inc: tuple[tuple[float, float, float], ...]  # per step, see reference_increment
    # v_r,i, ω_r,i per step (i = 0..H−1): the reference's feed-forward for the error-input
    # penalty ū_i = [v_r,i cos θ_e,i, ω_r,i] (unused for the absolute penalty)
    ref_speeds_mps: tuple[float, ...]
    ref_turn_rates_rad_s: tuple[float, ...]
    error_penalty: bool
    dt_s: float
    lq: np.ndarray  # upper Cholesky factors: zᵀQz = ‖L_Q z‖²
    lr: np.ndarray
    p: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    kappa: float  # right-hand side of c(u_0) ≤ 0
    polar: bool = False
    alpha0: float = 0.0
    phi_shift: float = 0.0
    min_range_m: float = 1e-6  # l floor in the polar derivatives
    # python-float copies for the scalar hot path: Q (9), R (4), P (9), L_Q (9), L_R (4)
    _f: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        lq = self.lq
        lr = self.lr
        q = lq.T @ lq
        r = lr.T @ lr
        object.__setattr__(
            self,
            "_f",
            (
                tuple(q.ravel().tolist()),
                tuple(r.ravel().tolist()),
                tuple(np.asarray(self.p, float).ravel().tolist()),
            ),
        )

    @property
    def horizon(self) -> int:
        return len(self.ref_inc)

    def output(self, z: tuple[float, float, float]) -> tuple[float, float, float]:
        """y = z_e, or z_q lifted about ``alpha0``."""
        if self.polar:
            return polar_output(z, self.alpha0, self.phi_shift)
        return z


@dataclass(frozen=True, slots=True)
class Solution:
    u: np.ndarray  # (2H,)
    status: SolveStatus
    cost: float
    iterations: int
    qp_iterations: int
    z1: tuple[float, float, float]  # the state of (6.15) at k+1 (z_e or z_q)
    kappa: float  # the κ finally enforced (> problem.kappa when RELAXED)


def _pnorm2(p: tuple[float, ...], y: tuple[float, float, float]) -> float:
    y0, y1, y2 = y
    return (
        p[0] * y0 * y0
        + p[4] * y1 * y1
        + p[8] * y2 * y2
        + (p[1] + p[3]) * y0 * y1
        + (p[2] + p[6]) * y0 * y2
        + (p[5] + p[7]) * y1 * y2
    )


# --------------------------------------------------------------------------------------
# Model evaluation


def cost_and_z1(pb: Problem, u: np.ndarray) -> tuple[float, tuple[float, float, float]]:
    """f(u) and y_1, the state of (6.15) at k+1 (no derivatives)."""
    z = pb.z0
    q, r, _ = pb._f
    ul = u.tolist()
    dt = pb.dt_s
    polar = pb.polar
    err = pb.error_penalty
    vrs, wrs = pb.ref_speeds_mps, pb.ref_turn_rates_rad_s
    aprev, shift = pb.alpha0, pb.phi_shift
    f = 0.0
    y1 = z
    for i, inc in enumerate(pb.ref_inc):
        v, w = ul[2 * i], ul[2 * i + 1]
        if err:
            e0, e1 = v - vrs[i] * math.cos(z[2]), w - wrs[i]
        else:
            e0, e1 = v, w
        z = error_step(z, v, w, inc, dt)
        if polar:
            y = polar_output(z, aprev, shift)
            aprev = y[2]
        else:
            y = z
        if i == 0:
            y1 = y
        f += _pnorm2(q, y) + r[0] * e0 * e0 + (r[1] + r[2]) * e0 * e1 + r[3] * e1 * e1
    return f, y1


def constraint(pb: Problem, z1: tuple[float, float, float]) -> float:
    """c = ‖y_1‖²_P − κ."""
    return _pnorm2(pb._f[2], z1) - pb.kappa


def first_state(pb: Problem, v: float, w: float) -> tuple[float, float, float]:
    """y_1 for u_0 = (v, ω)."""
    return pb.output(error_step(pb.z0, v, w, pb.ref_inc[0], pb.dt_s))


def constraint_grad(pb: Problem, v: float, w: float) -> tuple[float, float, float, tuple]:
    """(c, ∂c/∂v, ∂c/∂ω, y_1) at u_0 = (v, ω)."""
    z1, _, b = error_step_jac(pb.z0, v, w, pb.ref_inc[0], pb.dt_s)
    p = pb._f[2]
    if pb.polar:
        y, j, _ = polar_output_derivs(z1, pb.alpha0, pb.phi_shift, pb.min_range_m)
    else:
        y, j = z1, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    py = (
        p[0] * y[0] + p[1] * y[1] + p[2] * y[2],
        p[3] * y[0] + p[4] * y[1] + p[5] * y[2],
        p[6] * y[0] + p[7] * y[1] + p[8] * y[2],
    )
    # g = 2 Jᵀ P y, then ∂c/∂u = Bᵀ g
    g0 = 2.0 * (j[0] * py[0] + j[3] * py[1] + j[6] * py[2])
    g1 = 2.0 * (j[1] * py[0] + j[4] * py[1] + j[7] * py[2])
    g2 = 2.0 * (j[2] * py[0] + j[5] * py[1] + j[8] * py[2])
    cv = b[0] * g0 + b[2] * g1 + b[4] * g2
    cw = b[1] * g0 + b[3] * g1 + b[5] * g2
    return _pnorm2(p, y) - pb.kappa, cv, cw, y


_EYE3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
# the entries of error_step_all's 5×5 Hessians that can be non-zero (row-major)
_HNZ = (4, 9, 12, 14, 19, 20, 21, 22, 23, 24)

_IDX_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _idx(h: int) -> tuple[np.ndarray, np.ndarray]:
    got = _IDX_CACHE.get(h)
    if got is None:
        kk = np.arange(h)
        got = (kk, 2 * kk)
        _IDX_CACHE[h] = got
    return got


def derivatives(
    pb: Problem, u: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, tuple, tuple, tuple]:
    """(f, ∇f, ∇²f exact, ∇²f Gauss-Newton, y_1, ∇_{u_0} c, ∇²_{u_0} c); the last two
    as tuples (2, and 2×2).

    The exact Hessian is the Gauss-Newton term 2JᵀJ plus the curvature of the dynamics
    contracted with the adjoint λ_{k+1} = ∂f/∂z_{k+1} (second-order adjoint),
    Σ_k G̃_kᵀ (Σ_m λ_{k+1,m} ∇²F^m_k) G̃_k with G̃_k = ∂(z_k, u_k)/∂u, plus the curvature of
    the output map y(z) (polar: l, atan2) and of the error-input penalty's v_r cos θ_e, both
    contracted with their residuals."""
    h = pb.horizon
    n = 2 * h
    t = pb.dt_s
    ul = u.tolist()
    err = pb.error_penalty
    vrs, wrs = pb.ref_speeds_mps, pb.ref_turn_rates_rad_s
    polar = pb.polar
    q, rm, p = pb._f
    aprev, shift, lmin = pb.alpha0, pb.phi_shift, pb.min_range_m
    a_l: list[tuple[float, ...]] = []
    b_l: list[tuple[float, ...]] = []
    hx_l: list[tuple[float, ...]] = []
    hy_l: list[tuple[float, ...]] = []
    ys: list[tuple[float, float, float]] = []
    jh_l: list[tuple[float, ...]] = []
    hh_l: list[tuple[float, ...]] = []
    e_l: list[tuple[float, float]] = []
    sin_l: list[float] = []  # v_r sin θ_e,i (∂ū_0/∂θ_e = −that)
    re_l: list[float] = []  # (R e_i)_0
    z = pb.z0
    thetas = []
    for i, inc in enumerate(pb.ref_inc):
        v, w = ul[2 * i], ul[2 * i + 1]
        te = z[2]
        thetas.append(te)
        if err:
            vr = vrs[i]
            e0, e1 = v - vr * math.cos(te), w - wrs[i]
            sin_l.append(vr * math.sin(te))
        else:
            e0, e1 = v, w
        e_l.append((e0, e1))
        re_l.append(rm[0] * e0 + rm[1] * e1)
        z, a, b, hx, hy = error_step_all(z, v, w, inc, t)
        a_l.append(a)
        b_l.append(b)
        hx_l.append(hx)
        hy_l.append(hy)
        if polar:
            y, jh, hh = polar_output_derivs(z, aprev, shift, lmin)
            aprev = y[2]
            jh_l.append(jh)
            hh_l.append(hh)
        else:
            y = z
        ys.append(y)
    # adjoint λ_i = ∂f/∂z_i (i = 1..H), backwards, and the 5×5 curvature weights M_k on
    # (z_k, u_k): Σ_m λ_{k+1,m} ∇²F^m_k (k < H) plus the output / penalty curvature C_k
    # on z_k (k ≥ 1); F's Hessians are zero outside _HNZ
    ms: list[list[float]] = [[0.0] * 25 for _ in range(h + 1)]
    l0 = l1 = l2 = 0.0
    for i in range(h, 0, -1):
        y = ys[i - 1]
        w0 = 2.0 * (q[0] * y[0] + q[1] * y[1] + q[2] * y[2])
        w1 = 2.0 * (q[3] * y[0] + q[4] * y[1] + q[5] * y[2])
        w2 = 2.0 * (q[6] * y[0] + q[7] * y[1] + q[8] * y[2])
        mi = ms[i]
        if polar:
            j = jh_l[i - 1]
            g0 = j[0] * w0 + j[3] * w1 + j[6] * w2
            g1 = j[1] * w0 + j[4] * w1 + j[7] * w2
            g2 = j[2] * w0 + j[5] * w1 + j[8] * w2
            hh = hh_l[i - 1]
            wa = w1 + w2
            mi[0] = w0 * hh[0] + wa * hh[3]
            mi[1] = mi[5] = w0 * hh[1] + wa * hh[4]
            mi[6] = w0 * hh[2] + wa * hh[5]
        else:
            g0, g1, g2 = w0, w1, w2
        if i < h:
            a = a_l[i]
            g0 += a[0] * l0 + a[3] * l1
            g1 += a[1] * l0 + a[4] * l1
            g2 += a[2] * l0 + a[5] * l1 + l2
            if err:
                g2 += 2.0 * re_l[i] * sin_l[i]
                mi[12] += 2.0 * re_l[i] * vrs[i] * math.cos(thetas[i])
        l0, l1, l2 = g0, g1, g2
        hx, hy = hx_l[i - 1], hy_l[i - 1]
        mk = ms[i - 1]
        for jj in _HNZ:
            mk[jj] += l0 * hx[jj] + l1 * hy[jj]
    # forward sensitivities G̃_k = ∂(z_k, u_k)/∂u, k = 0..H, in scalar arithmetic (A_k has
    # the structure [[c, s, a13], [−s, c, a23], [0, 0, 1]]); one array at the end
    zero = [0.0] * n
    gx, gy, gth = zero[:], zero[:], zero[:]
    flat: list[float] = []
    for k in range(h + 1):
        ur_v = zero[:]
        ur_w = zero[:]
        if k < h:
            ur_v[2 * k] = 1.0
            ur_w[2 * k + 1] = 1.0
        flat += gx
        flat += gy
        flat += gth
        flat += ur_v
        flat += ur_w
        if k == h:
            break
        a = a_l[k]
        b = b_l[k]
        ca, sa, a13, a23 = a[0], a[1], a[2], a[5]
        m = 2 * k
        nx = [ca * gx[c] + sa * gy[c] + a13 * gth[c] for c in range(m)]
        ny = [-sa * gx[c] + ca * gy[c] + a23 * gth[c] for c in range(m)]
        nx += (b[0], b[1])
        ny += (b[2], b[3])
        pad = zero[m + 2 :]
        gx = nx + pad
        gy = ny + pad
        gth = [*gth[:m], b[4], b[5], *pad]
    gt = np.array(flat).reshape(h + 1, 5, n)
    gz = gt[1:, :3]
    lq, lr = pb.lq, pb.lr
    jz = lq @ np.array(jh_l).reshape(h, 3, 3) @ gz if polar else lq @ gz
    if err:
        d = gt[:h, 3:].copy()
        d[:, 0] += np.array(sin_l)[:, None] * gt[:h, 2]
    else:
        d = gt[:h, 3:]
    ju = lr @ d
    jac = np.concatenate((jz.reshape(3 * h, n), ju.reshape(2 * h, n)))
    res = np.concatenate((np.array(ys) @ lq.T, np.array(e_l) @ lr.T), axis=None)
    f = float(res @ res)
    jt = jac.T
    grad = 2.0 * (jt @ res)
    gn = 2.0 * (jt @ jac)
    g2d = gt.reshape(5 * (h + 1), n)
    hess = gn + g2d.T @ (np.array(ms).reshape(h + 1, 5, 5) @ gt).reshape(5 * (h + 1), n)
    # the constraint c(u_0) = ‖y_1‖²_P − κ: gradient and Hessian in u_0 (scalar)
    y = ys[0]
    b = b_l[0]
    j = jh_l[0] if polar else _EYE3
    py0 = 2.0 * (p[0] * y[0] + p[1] * y[1] + p[2] * y[2])
    py1 = 2.0 * (p[3] * y[0] + p[4] * y[1] + p[5] * y[2])
    py2 = 2.0 * (p[6] * y[0] + p[7] * y[1] + p[8] * y[2])
    g0 = j[0] * py0 + j[3] * py1 + j[6] * py2
    g1 = j[1] * py0 + j[4] * py1 + j[7] * py2
    g2 = j[2] * py0 + j[5] * py1 + j[8] * py2
    cgrad = (b[0] * g0 + b[2] * g1 + b[4] * g2, b[1] * g0 + b[3] * g1 + b[5] * g2)
    # JB = ∂y_1/∂u_0 (3×2), P·JB
    jb = [
        j[3 * r] * b[c] + j[3 * r + 1] * b[2 + c] + j[3 * r + 2] * b[4 + c]
        for r in (0, 1, 2)
        for c in (0, 1)
    ]
    pj = [
        p[3 * r] * jb[c] + p[3 * r + 1] * jb[2 + c] + p[3 * r + 2] * jb[4 + c]
        for r in (0, 1, 2)
        for c in (0, 1)
    ]
    hx0, hy0 = hx_l[0], hy_l[0]
    c00 = 2.0 * (jb[0] * pj[0] + jb[2] * pj[2] + jb[4] * pj[4]) + g0 * hx0[18] + g1 * hy0[18]
    c01 = 2.0 * (jb[0] * pj[1] + jb[2] * pj[3] + jb[4] * pj[5]) + g0 * hx0[19] + g1 * hy0[19]
    c11 = 2.0 * (jb[1] * pj[1] + jb[3] * pj[3] + jb[5] * pj[5]) + g0 * hx0[24] + g1 * hy0[24]
    if polar:
        hh = hh_l[0]
        wa = py1 + py2
        mxx = py0 * hh[0] + wa * hh[3]
        mxy = py0 * hh[1] + wa * hh[4]
        myy = py0 * hh[2] + wa * hh[5]
        # B_xyᵀ C B_xy, B_xy = ((b0, b1), (b2, b3))
        t00 = mxx * b[0] + mxy * b[2]
        t01 = mxx * b[1] + mxy * b[3]
        t10 = mxy * b[0] + myy * b[2]
        t11 = mxy * b[1] + myy * b[3]
        c00 += b[0] * t00 + b[2] * t10
        c01 += b[0] * t01 + b[2] * t11
        c11 += b[1] * t01 + b[3] * t11
    return f, grad, hess, gn, y, cgrad, ((c00, c01), (c01, c11))


# --------------------------------------------------------------------------------------
# QP: min ½ dᵀHd + gᵀd  s.t. lo ≤ d ≤ hi,  aᵀd ≤ b   (primal active set, feasible start)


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
