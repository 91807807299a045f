"""The FSC-MPC problem (6.13)-(6.15) for the SQP of :mod:`._mpc_sqp`: its data
(:class:`Problem`), cost, constraint and their exact derivatives (forward sensitivities and
the second-order adjoint)."""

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
