"""An independent accurate solve of an FSC-MPC (6.15) instance (scipy SLSQP): the yardstick
the tailored SQP of :mod:`uavform.controllers._mpc_sqp` is tested and benchmarked
against (tests/core/test_fsc_mpc.py, bench/bench_fsc_mpc.py)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from uavform.controllers._mpc_sqp import (
    Problem,
    Solution,
    SolveStatus,
    _with_kappa,
    constraint_grad,
    cost_and_z1,
    derivatives,
    min_first_state,
)
from uavform.controllers._mpc_sqp import constraint as _constraint


def reference_solve(pb: Problem, u_start: np.ndarray, ftol: float = 1e-13) -> Solution:
    """An independent accurate solve of the same (6.15) instance with scipy SLSQP (tight
    tolerance, analytic gradients, same feasibility/relaxation rule): the yardstick the
    tailored SQP is tested against.  Slow (~10-50 ms); for tests and benchmarks only."""
    lo, hi = pb.lo, pb.hi
    u0 = np.clip(np.asarray(u_start, float), lo, hi)
    kappa = pb.kappa
    relaxed = False
    _, z1 = cost_and_z1(pb, u0)
    if _constraint(pb, z1) > 0.0:
        v, w, m = min_first_state(pb, (float(u0[0]), float(u0[1])), kappa * (1.0 - 1e-9))
        u0 = u0.copy()
        u0[0], u0[1] = v, w
        if m > kappa:
            relaxed = True
            kappa = m
            lo, hi = lo.copy(), hi.copy()
            lo[:2] = hi[:2] = u0[:2]
    pk = _with_kappa(pb, kappa)

    def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
        f, grad, *_ = derivatives(pk, u)
        return f, grad

    def cfun(u: np.ndarray) -> float:
        _, z = cost_and_z1(pk, u)
        return -_constraint(pk, z)

    def cjac(u: np.ndarray) -> np.ndarray:
        _, cv, cw, _ = constraint_grad(pk, float(u[0]), float(u[1]))
        gr = np.zeros(u.size)
        gr[0], gr[1] = -cv, -cw
        return gr

    res = minimize(
        fun,
        u0,
        jac=True,
        method="SLSQP",
        bounds=list(zip(lo, hi, strict=True)),
        constraints=[] if relaxed else [{"type": "ineq", "fun": cfun, "jac": cjac}],
        options={"ftol": ftol, "maxiter": 500},
    )
    u = np.clip(res.x, lo, hi)
    f, z1 = cost_and_z1(pk, u)
    ok = res.success and _constraint(pk, z1) <= 1e-10 * (1.0 + kappa)
    if relaxed:
        status = SolveStatus.RELAXED
    else:
        status = SolveStatus.OPTIMAL if ok else SolveStatus.SUBOPTIMAL
    return Solution(u, status, f, int(res.nit), 0, z1, kappa)
