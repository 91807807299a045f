"""Box-constrained least squares for problem (5.6): a projected Levenberg-Marquardt.

J_H(u) = ‖ρ(u)‖² (``CostModel.residuals``), u in the box U^H.  Variables are scaled to
z ∈ [0, 1]^2H by the box.  Each iteration: the active set (variables on a bound whose
gradient pushes outwards) is frozen, the damped Gauss-Newton step
(JᵀJ + μ diag(JᵀJ) + μI) d = -Jᵀρ is taken on the free variables and projected back onto
the box; a step that does not lower J is rejected and μ raised.  Stops when the relative
decrease or the projected gradient falls below the tolerances.  A dozen iterations of
12 variables: far cheaper than scipy's general-purpose minimisers (whose per-iteration
overhead alone is ~0.4 ms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uavform.controllers._dmpc_model import CostModel, InputBox


@dataclass(frozen=True, slots=True)
class LMResult:
    u: tuple[float, ...]
    cost: float
    iterations: int
    converged: bool
    finite: bool


def solve_lm(
    model: CostModel,
    u0: Sequence[float],
    bounds: InputBox,
    max_iterations: int,
    tolerance: float,
) -> LMResult:
    """Minimise J_H over the box from ``u0`` (clipped into the box first)."""
    hz = model.horizon
    lo = np.tile([bounds.min_speed_mps, -bounds.max_turn_rate_rad_s], hz)
    span = np.tile(
        [bounds.max_speed_mps - bounds.min_speed_mps, 2.0 * bounds.max_turn_rate_rad_s], hz
    )
    z = np.clip((np.asarray(u0, dtype=float) - lo) / span, 0.0, 1.0)

    def evaluate(zz: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        r, jac = model.residuals((lo + span * zz).tolist())
        rr = np.asarray(r)
        return float(rr @ rr), rr, np.asarray(jac) * span

    f, r, jz = evaluate(z)
    if not math.isfinite(f):
        return LMResult(tuple((lo + span * z).tolist()), f, 0, False, False)
    mu = 1e-3
    converged = False
    it = 0
    eye = np.eye(2 * hz)
    while it < max_iterations:
        it += 1
        g = jz.T @ r
        at_lo = (z <= 1e-12) & (g > 0.0)
        at_hi = (z >= 1.0 - 1e-12) & (g < 0.0)
        free = ~(at_lo | at_hi)
        pg = np.where(free, g, 0.0)
        if float(np.max(np.abs(pg), initial=0.0)) <= tolerance * max(1.0, f):
            converged = True
            break
        jtj = jz.T @ jz
        accepted = False
        while mu < 1e12:
            a = jtj[np.ix_(free, free)]
            a = a + mu * (np.diag(np.diag(a)) + eye[: a.shape[0], : a.shape[0]])
            try:
                d_free = -np.linalg.solve(a, g[free])
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            d = np.zeros_like(z)
            d[free] = d_free
            z_new = np.clip(z + d, 0.0, 1.0)
            f_new, r_new, j_new = evaluate(z_new)
            if math.isfinite(f_new) and f_new < f:
                decrease = f - f_new
                z, f, r, jz = z_new, f_new, r_new, j_new
                mu = max(mu / 5.0, 1e-9)
                accepted = True
                if decrease <= tolerance * max(f, 1e-12) or decrease <= 1e-14:
                    converged = True
                break
            mu *= 5.0
        if not accepted:
            converged = True  # no descent possible at this precision: a stationary point
            break
        if converged:
            break
    u = lo + span * z
    return LMResult(tuple(u.tolist()), f, it, converged, bool(np.all(np.isfinite(u))))
