"""A small tailored SQP for the FSC-MPC problem (6.15).

Problem, for decision u = (u_0, …, u_{H−1}) ∈ R^{2H} (u_i = (v_i, ω_i)):

    min  f(u) = Σ_{i=1..H} ‖z_i‖²_Q + ‖u_{i−1} − ū_{i−1}‖²_R      (6.13)-(6.14)
    s.t. lo ≤ u ≤ hi                                               (u ∈ U)
         c(u_0) = ‖z_1‖²_P − κ ≤ 0,  κ = ρ²‖z_0‖²_P + ε²            (6.15)

with z_{i+1} = F(z_i, u_i) the exact error step (:mod:`._mpc_model`) and ū the input the
penalty is taken about (0, or [v_r cos θ_e, ω_r] for the error input u_e of (6.5)).

Why this method: f is a sum of squares r(u)ᵀr(u) whose Jacobian is cheap to get exactly
from the step Jacobians A_i, B_i (forward sensitivities), so Gauss-Newton gives a good
positive-definite Hessian for free; the constraints are a box plus *one* smooth inequality
that depends only on u_0.  Each SQP iteration therefore needs one 12×12 QP with box
bounds and a single general row, solved by a primal active-set method warm-started from
the bounds active at the current iterate — usually 0-3 active-set changes.  With the
MPC's shifted warm start one or two SQP iterations suffice in steady state.

Feasibility: before the SQP, if the warm start violates (6.15), a feasible u_0 is sought
by minimizing ‖z_1(u_0)‖²_P over the box (a 2-variable problem: coarse grid, then
projected Gauss-Newton).  If even the minimum exceeds κ, (6.15) is infeasible at this
state and κ is relaxed to that minimum (status RELAXED): the controller then contracts
as much as the input bounds allow.  The SQP keeps the best feasible iterate and returns
it, so a returned solution with status OPTIMAL/SUBOPTIMAL always satisfies (6.15).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from uavform.controllers._mpc_model import error_step, error_step_hess, error_step_jac


class SolveStatus(Enum):
    OPTIMAL = 0  # KKT point to tolerance, (6.15) with the configured ρ holds
    SUBOPTIMAL = 1  # iteration limit: best feasible iterate, (6.15) holds
    RELAXED = 2  # (6.15) infeasible over U at this state; ρ relaxed to the best achievable
    FAILED = 3  # no usable solution (non-finite numbers): caller's fallback


@dataclass(frozen=True, slots=True)
class Problem:
    """One instance of (6.15)."""

    z0: tuple[float, float, float]
    ref_inc: tuple[tuple[float, float, float], ...]  # per step, see reference_increment
    ref_speed_mps: float  # v_r, ω_r for the error-input penalty (0, 0 for absolute)
    ref_turn_rate_rad_s: float
    error_penalty: bool
    dt_s: float
    lq: np.ndarray  # upper Cholesky factors: zᵀQz = ‖L_Q z‖²
    lr: np.ndarray
    p: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    kappa: float  # right-hand side of c(u_0) ≤ 0

    @property
    def horizon(self) -> int:
        return len(self.ref_inc)


@dataclass(frozen=True, slots=True)
class Solution:
    u: np.ndarray  # (2H,)
    status: SolveStatus
    cost: float
    iterations: int
    qp_iterations: int
    z1: tuple[float, float, float]
    kappa: float  # the κ finally enforced (> problem.kappa when RELAXED)


# --------------------------------------------------------------------------------------
# Model evaluation


def _ubar(pb: Problem, te: float) -> tuple[float, float]:
    if pb.error_penalty:
        return pb.ref_speed_mps * math.cos(te), pb.ref_turn_rate_rad_s
    return 0.0, 0.0


def cost_and_z1(pb: Problem, u: np.ndarray) -> tuple[float, tuple[float, float, float]]:
    """f(u) and z_1 (no Jacobians)."""
    z = pb.z0
    f = 0.0
    z1 = z
    (q00, q01, q02), (_, q11, q12), (_, _, q22) = pb.lq.tolist()
    (r00, r01), (_, r11) = pb.lr.tolist()
    ul = u.tolist()
    dt = pb.dt_s
    for i, inc in enumerate(pb.ref_inc):
        v, w = ul[2 * i], ul[2 * i + 1]
        ub = _ubar(pb, z[2])
        du0, du1 = v - ub[0], w - ub[1]
        z = error_step(z, v, w, inc, dt)
        if i == 0:
            z1 = z
        a0 = q00 * z[0] + q01 * z[1] + q02 * z[2]
        a1 = q11 * z[1] + q12 * z[2]
        a2 = q22 * z[2]
        b0 = r00 * du0 + r01 * du1
        b1 = r11 * du1
        f += a0 * a0 + a1 * a1 + a2 * a2 + b0 * b0 + b1 * b1
    return f, z1


def constraint(pb: Problem, z1: tuple[float, float, float]) -> float:
    z = np.array(z1)
    return float(z @ pb.p @ z) - pb.kappa


def residual_jacobian(
    pb: Problem, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(r, J = ∂r/∂u, z_1, B_0): f = rᵀr."""
    h = pb.horizon
    n = 2 * h
    t = pb.dt_s
    ul = u.tolist()
    g_prev = np.zeros((3, n))
    jz = np.empty((h, 3, n))
    rz = np.empty((h, 3))
    ju = np.zeros((h, 2, n))
    ru = np.empty((h, 2))
    z = pb.z0
    b0 = None
    z1 = z
    for i, inc in enumerate(pb.ref_inc):
        v, w = ul[2 * i], ul[2 * i + 1]
        te = z[2]
        ub = _ubar(pb, te)
        ru[i] = (v - ub[0], w - ub[1])
        ju[i, 0, 2 * i] = 1.0
        ju[i, 1, 2 * i + 1] = 1.0
        if pb.error_penalty and i > 0:
            # ū_0 = v_r cos θ_e(i): ∂θ_e(i)/∂u is row 2 of the sensitivity of z_i
            ju[i, 0, :] += pb.ref_speed_mps * math.sin(te) * g_prev[2]
        z, a, b = error_step_jac(z, v, w, inc, t)
        am = np.array(a).reshape(3, 3)
        bm = np.array(b).reshape(3, 2)
        gi = am @ g_prev
        gi[:, 2 * i : 2 * i + 2] = bm
        jz[i] = gi
        rz[i] = z
        g_prev = gi
        if i == 0:
            b0 = bm
            z1 = z
    lq, lr = pb.lq, pb.lr
    rzq = rz @ lq.T
    jzq = np.einsum("ab,ibc->iac", lq, jz)
    ruq = ru @ lr.T
    juq = np.einsum("ab,ibc->iac", lr, ju)
    r = np.concatenate((rzq.ravel(), ruq.ravel()))
    jac = np.concatenate((jzq.reshape(3 * h, n), juq.reshape(2 * h, n)))
    assert b0 is not None
    return r, jac, np.array(z1), b0


def derivatives(
    pb: Problem, u: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(f, ∇f, ∇²f exact, ∇²f Gauss-Newton, z_1, B_0, ∇²_{u_0} ‖z_1‖²_P).

    The exact Hessian is the Gauss-Newton term 2JᵀJ plus the curvature of the dynamics
    contracted with the adjoint λ_{k+1} = ∂f/∂z_{k+1} (second-order adjoint):
    Σ_k G̃_kᵀ (Σ_m λ_{k+1,m} ∇²F^m_k) G̃_k, G̃_k = ∂(z_k, u_k)/∂u, plus the curvature of
    the error-input penalty's v_r cos θ_e."""
    h = pb.horizon
    n = 2 * h
    t = pb.dt_s
    ul = u.tolist()
    err = pb.error_penalty
    vr = pb.ref_speed_mps
    zs = [pb.z0]
    a_l: list[tuple[float, ...]] = []
    b_l: list[tuple[float, ...]] = []
    hx_l: list[tuple[float, ...]] = []
    hy_l: list[tuple[float, ...]] = []
    z = pb.z0
    for i, inc in enumerate(pb.ref_inc):
        v, w = ul[2 * i], ul[2 * i + 1]
        zn, a, b = error_step_jac(z, v, w, inc, t)
        hx, hy = error_step_hess(z, v, w, inc, t)
        a_l.append(a)
        b_l.append(b)
        hx_l.append(hx)
        hy_l.append(hy)
        z = zn
        zs.append(z)
    am = np.array(a_l).reshape(h, 3, 3)
    bm = np.array(b_l).reshape(h, 3, 2)
    zarr = np.array(zs)  # (H+1, 3)
    # sensitivities G̃_k = ∂(z_k, u_k)/∂u, k = 0..H (u_H rows unused)
    gt = np.zeros((h + 1, 5, n))
    for k in range(h):
        gt[k + 1, :3] = am[k] @ gt[k, :3]
        gt[k + 1, :3, 2 * k : 2 * k + 2] = bm[k]
    kk = np.arange(h)
    gt[kk, 3, 2 * kk] = 1.0
    gt[kk, 4, 2 * kk + 1] = 1.0
    gz = gt[1:, :3]  # (H, 3, n)
    uarr = u.reshape(h, 2)
    te = zarr[:h, 2]
    ubar = np.zeros((h, 2))
    if err:
        ubar[:, 0] = vr * np.cos(te)
        ubar[:, 1] = pb.ref_turn_rate_rad_s
    e = uarr - ubar
    d = gt[:h, 3:].copy()  # ∂e/∂u (H, 2, n)
    if err:
        d[:, 0] += (vr * np.sin(te))[:, None] * gt[:h, 2]
    lq, lr = pb.lq, pb.lr
    rz = zarr[1:] @ lq.T
    ru = e @ lr.T
    jz = (lq @ gz).reshape(3 * h, n)
    ju = (lr @ d).reshape(2 * h, n)
    f = float(np.sum(rz * rz) + np.sum(ru * ru))
    grad = 2.0 * (jz.T @ rz.ravel() + ju.T @ ru.ravel())
    gn = 2.0 * (jz.T @ jz + ju.T @ ju)
    # adjoints λ_k = ∂f/∂z_k, k = 1..H
    q = lq.T @ lq
    rmat = lr.T @ lr
    re0 = (e @ rmat.T)[:, 0]  # (R e)_0 per step
    dpsi = np.zeros(h + 1)
    psitt = np.zeros(h + 1)
    if err:
        dpsi[:h] = 2.0 * vr * np.sin(te) * re0
        psitt[:h] = 2.0 * vr * np.cos(te) * re0
    qz = 2.0 * (zarr @ q.T)
    lam = np.zeros((h + 1, 3))
    lam[h] = qz[h]
    lam[h, 2] += dpsi[h]
    for k in range(h - 1, 0, -1):
        lam[k] = qz[k] + am[k].T @ lam[k + 1]
        lam[k, 2] += dpsi[k]
    hxm = np.array(hx_l).reshape(h, 5, 5)
    hym = np.array(hy_l).reshape(h, 5, 5)
    wk = lam[1:, 0, None, None] * hxm + lam[1:, 1, None, None] * hym
    g5 = gt[:h]
    tmp = wk @ g5
    hess = gn + g5.reshape(5 * h, n).T @ tmp.reshape(5 * h, n)
    if err:
        gth = gt[:h, 2] * np.sqrt(np.abs(psitt[:h]))[:, None]
        hess += (gth * np.sign(psitt[:h])[:, None]).T @ gth
    z1 = zarr[1]
    b0 = bm[0]
    pz = 2.0 * (pb.p @ z1)
    c_hess = 2.0 * (b0.T @ pb.p @ b0) + (pz[0] * hxm[0] + pz[1] * hym[0])[3:, 3:]
    return f, grad, hess, gn, z1, b0, c_hess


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
    step the multipliers are checked at once.  Returns (x, λ_lin, iterations, converged)."""
    x = x0.copy()
    w_lo = w_lo.copy()
    w_hi = w_hi.copy()
    grad = hm @ x + g
    lam = 0.0
    gscale = 1e-11 * (1.0 + float(np.max(np.abs(grad))))
    for it in range(1, max_iter + 1):
        idx = np.flatnonzero(~(w_lo | w_hi))
        lam = 0.0
        pf = None
        if idx.size:
            hff = hm[idx[:, None], idx]
            af = a[idx]
            if w_lin and float(af @ af) > 1e-24:
                k = idx.size
                kkt = np.empty((k + 1, k + 1))
                kkt[:k, :k] = hff
                kkt[:k, k] = af
                kkt[k, :k] = af
                kkt[k, k] = 0.0
                rhs = np.empty(k + 1)
                rhs[:k] = -grad[idx]
                rhs[k] = 0.0
                sol = np.linalg.solve(kkt, rhs)
                pf = sol[:k]
                lam = float(sol[k])
            else:
                pf = np.linalg.solve(hff, -grad[idx])
        blocked = False
        if pf is not None and float(np.max(np.abs(pf))) > 1e-14 * (1.0 + float(np.max(np.abs(x)))):
            xf = x[idx]
            alpha = 1.0
            block = -1
            kind = 0
            with np.errstate(divide="ignore", invalid="ignore"):
                rat = np.where(pf > 1e-15, (hi[idx] - xf) / pf, np.inf)
                rat = np.minimum(rat, np.where(pf < -1e-15, (lo[idx] - xf) / pf, np.inf))
            j = int(np.argmin(rat))
            if rat[j] < alpha:
                alpha, block = max(float(rat[j]), 0.0), j
                kind = 1 if pf[j] > 0.0 else -1
            if not w_lin:
                ap = float(a[idx] @ pf)
                if ap > 1e-15:
                    r_lin = (b - float(a @ x)) / ap
                    if r_lin < alpha:
                        alpha, kind = max(r_lin, 0.0), 2
            step = alpha * pf
            x[idx] = xf + step
            grad += hm[:, idx] @ step
            if kind == 1:
                x[idx[block]] = hi[idx[block]]
                w_hi[idx[block]] = True
                blocked = True
            elif kind == -1:
                x[idx[block]] = lo[idx[block]]
                w_lo[idx[block]] = True
                blocked = True
            elif kind == 2:
                w_lin = True
                blocked = True
        if blocked:
            continue
        # at the minimizer on the working set: multipliers
        lin = lam if w_lin else 0.0
        rr = grad + lin * a
        worst = -gscale
        drop = None
        if w_hi.any():
            mh = np.where(w_hi, -rr, np.inf)
            j = int(np.argmin(mh))
            if mh[j] < worst:
                worst, drop = float(mh[j]), ("hi", j)
        if w_lo.any():
            ml = np.where(w_lo, rr, np.inf)
            j = int(np.argmin(ml))
            if ml[j] < worst:
                worst, drop = float(ml[j]), ("lo", j)
        if w_lin and lam < worst:
            drop = ("lin", -1)
        if drop is None:
            return x, lin, it, True
        if drop[0] == "hi":
            w_hi[drop[1]] = False
        elif drop[0] == "lo":
            w_lo[drop[1]] = False
        else:
            w_lin = False
    return x, lam if w_lin else 0.0, max_iter, False


# --------------------------------------------------------------------------------------
# Feasibility phase: min ‖z_1(u_0)‖²_P over the box (2 variables)


def _z1_norm2(pb: Problem, v: float, w: float) -> float:
    z = np.array(error_step(pb.z0, v, w, pb.ref_inc[0], pb.dt_s))
    return float(z @ pb.p @ z)


def min_first_state(
    pb: Problem, start: tuple[float, float], target: float
) -> tuple[float, float, float]:
    """(v, ω, ‖z_1‖²_P): a point of the box with ‖z_1‖²_P ≤ target if one is found
    (early exit), else the best local minimum found (grid of 9×9, projected Gauss-Newton)."""
    lo0, lo1, hi0, hi1 = pb.lo[0], pb.lo[1], pb.hi[0], pb.hi[1]
    best = (start[0], start[1], _z1_norm2(pb, *start))
    if best[2] <= target:
        return best
    vs = np.linspace(lo0, hi0, 9)
    ws = np.linspace(lo1, hi1, 9)
    for v in vs.tolist():
        for w in ws.tolist():
            m = _z1_norm2(pb, v, w)
            if m < best[2]:
                best = (v, w, m)
    lp = np.linalg.cholesky(pb.p).T  # ‖z‖²_P = ‖L z‖²
    v, w, m = best
    for _ in range(30):
        if m <= target:
            break
        z, _, bm = error_step_jac(pb.z0, v, w, pb.ref_inc[0], pb.dt_s)
        r = lp @ np.array(z)
        jb = lp @ np.array(bm).reshape(3, 2)
        hm = jb.T @ jb + 1e-12 * np.eye(2)
        gr = jb.T @ r
        step = -np.linalg.solve(hm, gr)
        # projected step with backtracking
        alpha = 1.0
        improved = False
        for _ in range(20):
            vn = min(max(v + alpha * step[0], lo0), hi0)
            wn = min(max(w + alpha * step[1], lo1), hi1)
            mn = _z1_norm2(pb, vn, wn)
            if mn < m - 1e-4 * alpha * float(gr @ gr) / max(float(np.max(np.diag(hm))), 1e-30) or (
                mn < m and alpha < 1e-3
            ):
                improved = True
                break
            alpha *= 0.5
        if not improved:
            # try the projected gradient direction once before giving up
            gn = -gr
            alpha = 1.0 / max(float(np.max(np.diag(hm))), 1e-12)
            for _ in range(30):
                vn = min(max(v + alpha * gn[0], lo0), hi0)
                wn = min(max(w + alpha * gn[1], lo1), hi1)
                mn = _z1_norm2(pb, vn, wn)
                if mn < m:
                    improved = True
                    break
                alpha *= 0.5
        if not improved:
            break
        converged = abs(m - mn) <= 1e-14 * (1.0 + m)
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
    newton_exit: float = 1e-4,
    drop_when_infeasible: bool = False,
) -> Solution:
    """Solve (6.15) from ``u_start`` (clipped to the box).  See module docstring.

    SQP with the exact Hessian of the Lagrangian (Gauss-Newton when that is not positive
    definite), the QP of :func:`qp_box_one_row` and an ℓ1-merit backtracking line search.
    Termination: a step below ``tol`` (relative ∞-norm), or a *full* Newton step below
    ``newton_exit`` — with the exact Hessian the next step would be O(‖d‖²).
    In the RELAXED case u_0 is fixed at the best-contracting input and the tail
    u_1..u_{H−1} is optimized for the cost within the box — or, with
    ``drop_when_infeasible``, (6.15) is dropped for this step and the plain finite-horizon
    problem (6.12) is solved from the best-contracting start."""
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
            if not drop_when_infeasible:
                lo = lo.copy()
                hi = hi.copy()
                lo[:2] = hi[:2] = u[:2]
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
    p_mat = pb.p
    for it in range(1, max_iter + 1):  # noqa: B007 (``it`` is reported)
        f, grad, hess, gn, z1a, b0, c_hess = derivatives(pb_k, u)
        a = np.zeros(n)
        if relaxed:
            c = -1.0
        else:
            c = float(z1a @ p_mat @ z1a) - kappa
            a[:2] = 2.0 * (b0.T @ (p_mat @ z1a))
        hm = hess
        if lam > 0.0:
            hm = hess.copy()
            hm[:2, :2] += lam * c_hess
        try:
            np.linalg.cholesky(hm)
        except np.linalg.LinAlgError:
            # modified Newton: shift the spectrum to make the model convex
            ev = float(np.linalg.eigvalsh(hm)[0])
            gmax = float(np.max(np.diag(gn)))
            hm = hm + (-ev + 1e-6 * (1.0 + gmax)) * np.eye(n)
        dlo = np.minimum(lo - u, 0.0)
        dhi = np.maximum(hi - u, 0.0)
        b = -c
        x0 = np.zeros(n)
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
        dinf = float(np.max(np.abs(d)))
        if not math.isfinite(dinf):
            break
        scale = 1.0 + float(np.max(np.abs(u)))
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
        if alpha * dinf <= tol * scale or (alpha == 1.0 and dinf <= newton_exit * scale):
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
            _, _, bm = error_step_jac(pb_k.z0, ur[0], ur[1], pb_k.ref_inc[0], pb_k.dt_s)
            gc = 2.0 * (np.array(bm).reshape(3, 2).T @ (pb_k.p @ np.array(z1r)))
            ur = ur.copy()
            ur[:2] = np.clip(
                ur[:2] - (cr * 1.5 + 1e-15) * gc / max(float(gc @ gc), 1e-30), lo[:2], hi[:2]
            )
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
        pb.ref_speed_mps,
        pb.ref_turn_rate_rad_s,
        pb.error_penalty,
        pb.dt_s,
        pb.lq,
        pb.lr,
        pb.p,
        pb.lo,
        pb.hi,
        kappa,
    )
