"""FSC-MPC: first-state contractive model predictive control, thesis §6.3 (6.10)-(6.15).

At each sample t_k the controller solves

    min_u  J_H = Σ_{i=1..H} ‖z(k+i)‖²_Q + ‖u(k+i−1)‖²_R                (6.13)-(6.14)
    s.t.   z(k+1) = f(z(k), u(k)),  u ∈ U,  ‖z(k+1)‖_P ≤ ρ ‖z(k)‖_P       (6.15)

with z the tracking error (6.3) of the robot with respect to the (virtual) reference
robot, and applies u*(1; k).  One formulation does tracking, point stabilization (a
reference at rest) and both at once (a reference that stops and reverses).

Reconstruction choices (see docs/thesis_tables.md):

* Prediction model f: the exact ZOH discretization of the error kinematics (6.4) —
  both robots move on arcs over δT (:mod:`._mpc_model`); the reference keeps its current
  [v_r, ω_r] over the horizon (the controller knows nothing of its future inputs).
* The input penalty ‖u‖_R: (6.14) penalizes the input of the error system, which for
  (6.6) is u_e = [−v + v_r cos θ_e, ω_r − ω] (6.5) — ``InputPenalty.ERROR`` (default);
  ``InputPenalty.ABSOLUTE`` penalizes [v, ω] itself.  They coincide for stabilization.
* ‖z(k)‖_P = 0 would force z(k+1) = 0 exactly; the constraint is implemented as
  ‖z(k+1)‖²_P ≤ ρ²‖z(k)‖²_P + ε² with ε = ``contraction_abs_tol``.
* Warm start (algorithm Step 0 and 3): u = 0 initially; afterwards the previous optimal
  sequence shifted by one with its last element repeated — kept in the controller's
  memory (:class:`FscMpcMemory`), so ``step`` stays pure.

When (6.15) is infeasible — the input bounds cannot shrink ‖z‖_P by ρ in one δT, e.g.
right after a jump of the reference (§6.5.1's perturbations), or for a pure lateral
offset from a reference at rest, where y_e can be reduced only to second order (with
P = I an aligned lateral offset below 2 m can never be contracted in one step) — the
controller relaxes ρ for this step to the best contraction achievable within U (found by
minimizing ‖z(k+1)‖_P over U) and reports ``Event.CONTRACTION_RELAXED``.  If the solver
produces no usable solution (non-finite numbers) it applies the best-contracting input of
the feasibility search, or zero velocity, and reports ``Event.SOLVER_FAILED``.  ``info``
carries ``status`` (a :class:`SolveStatus` value), ``cost``, ``iterations``,
``qp_iterations``, ``contraction_ratio`` (‖z(k+1)‖_P/‖z(k)‖_P predicted), ``rho_used``
and the error ``x_e_m``, ``y_e_m``, ``theta_e_rad``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import ClassVar

import numpy as np
from scipy.optimize import minimize

from uavform.controllers._mpc_model import reference_increment
from uavform.controllers._mpc_sqp import (
    Problem,
    Solution,
    SolveStatus,
    cost_and_z1,
    min_first_state,
    residual_jacobian,
    solve,
)
from uavform.controllers._mpc_sqp import constraint as _constraint
from uavform.controllers.base import ControllerStep, Event, OutputKind, VelocityInput
from uavform.controllers.tracking import tracking_error, virtual_reference
from uavform.errors import InvalidValueError
from uavform.types import LeaderFrameOffset, VehicleState

__all__ = [
    "FscMpcController",
    "FscMpcMemory",
    "FscMpcSettings",
    "InputPenalty",
    "Relaxation",
    "SolveStatus",
    "diag",
]

Matrix = tuple[tuple[float, ...], ...]


def diag(*values: float) -> Matrix:
    """A diagonal matrix as the nested tuple the settings take."""
    n = len(values)
    return tuple(tuple(float(values[i]) if i == j else 0.0 for j in range(n)) for i in range(n))


_Q651 = diag(5.0, 5.0, 1.0)
_R651 = diag(1.0, 1.0)
_P651 = diag(1.0, 1.0, 1.0)


class Relaxation(Enum):
    """What the controller does when (6.15) is infeasible at the current state."""

    # drop (6.15) for this step: solve the plain finite-horizon problem (6.12)
    DROP = "drop"
    # apply the input that contracts ‖z‖_P most (ρ relaxed to the best achievable)
    BEST_CONTRACTION = "best_contraction"


class InputPenalty(Enum):
    """Which input (6.14)'s ‖u‖²_R penalizes."""

    ERROR = "error"  # u_e of (6.5): deviation from the reference's feed-forward
    ABSOLUTE = "absolute"  # [v, ω]


def _spd(name: str, m: Matrix, n: int) -> np.ndarray:
    try:
        a = np.array(m, dtype=float)
    except (TypeError, ValueError):
        raise InvalidValueError(name, m, f"a {n}×{n} symmetric positive-definite matrix") from None
    if a.shape != (n, n) or not np.all(np.isfinite(a)):
        raise InvalidValueError(name, m, f"a finite {n}×{n} matrix")
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-12 * (1.0 + float(np.max(np.abs(a))))):
        raise InvalidValueError(name, m, "a symmetric matrix")
    if float(np.min(np.linalg.eigvalsh(a))) <= 0.0:
        raise InvalidValueError(name, m, "a positive-definite matrix (all eigenvalues > 0)")
    return a


@dataclass(frozen=True, slots=True)
class FscMpcSettings:
    """FSC-MPC data of §6.3 (defaults: thesis §6.5.1)."""

    horizon: int = 6  # H
    dt_s: float = 0.5  # δT
    rho: float = 0.95  # contractive parameter ρ ∈ (0, 1)
    q: Matrix = _Q651
    r: Matrix = _R651
    p: Matrix = _P651
    min_speed_mps: float = -4.0
    max_speed_mps: float = 4.0
    min_turn_rate_rad_s: float = -0.8
    max_turn_rate_rad_s: float = 0.8
    input_penalty: InputPenalty = InputPenalty.ERROR
    relaxation: Relaxation = Relaxation.BEST_CONTRACTION
    contraction_abs_tol: float = 1e-6  # ε of ‖z⁺‖² ≤ ρ²‖z‖² + ε²
    max_iterations: int = 30  # SQP iterations per solve
    tolerance: float = 1e-8  # SQP step tolerance (relative, ∞-norm)
    _mats: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and not isinstance(self.horizon, bool)):
            raise InvalidValueError("horizon", self.horizon, "an integer >= 1")
        if self.horizon < 1:
            raise InvalidValueError("horizon", self.horizon, "an integer >= 1")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise InvalidValueError("dt_s", self.dt_s, "a finite number > 0")
        if not (0.0 < self.rho < 1.0):
            raise InvalidValueError("rho", self.rho, "within (0, 1)")
        q = _spd("q", self.q, 3)
        r = _spd("r", self.r, 2)
        p = _spd("p", self.p, 3)
        for lo_name, hi_name in (
            ("min_speed_mps", "max_speed_mps"),
            ("min_turn_rate_rad_s", "max_turn_rate_rad_s"),
        ):
            lo, hi = getattr(self, lo_name), getattr(self, hi_name)
            for name, v in ((lo_name, lo), (hi_name, hi)):
                if not math.isfinite(v):
                    raise InvalidValueError(name, v, "a finite number")
            if not lo < hi:
                raise InvalidValueError(hi_name, hi, f"> {lo_name} ({lo}): U must not be empty")
        if not isinstance(self.input_penalty, InputPenalty):
            raise InvalidValueError(
                "input_penalty", self.input_penalty, f"one of {[m.value for m in InputPenalty]}"
            )
        if not isinstance(self.relaxation, Relaxation):
            raise InvalidValueError(
                "relaxation", self.relaxation, f"one of {[m.value for m in Relaxation]}"
            )
        if not (math.isfinite(self.contraction_abs_tol) and self.contraction_abs_tol >= 0.0):
            raise InvalidValueError("contraction_abs_tol", self.contraction_abs_tol, ">= 0")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise InvalidValueError("max_iterations", self.max_iterations, "an integer >= 1")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0.0):
            raise InvalidValueError("tolerance", self.tolerance, "> 0")
        lq = np.linalg.cholesky(q).T
        lr = np.linalg.cholesky(r).T
        h = self.horizon
        lo = np.tile([self.min_speed_mps, self.min_turn_rate_rad_s], h)
        hi = np.tile([self.max_speed_mps, self.max_turn_rate_rad_s], h)
        for arr in (lq, lr, p, lo, hi):
            arr.setflags(write=False)
        object.__setattr__(self, "_mats", (lq, lr, p, lo, hi))


@dataclass(frozen=True, slots=True)
class FscMpcMemory:
    """The warm start u(i; k) of the algorithm (Step 0 / Step 3), flattened (v, ω) pairs."""

    warm: tuple[float, ...]


class FscMpcController:
    """FSC-MPC (6.15) for a unicycle tracking (or stabilizing at) a reference robot.

    ``leader`` is the reference robot's state ([v_r, ω_r] = speed_mps, turn_rate_rad_s);
    ``setpoint`` an offset in its frame ((0, 0): the reference itself; otherwise the
    virtual reference robot (7.1)).  Output: :class:`VelocityInput` within the bounds.
    """

    leader_input: ClassVar[type[VehicleState]] = VehicleState
    output_kind: ClassVar[OutputKind] = OutputKind.VELOCITY

    def __init__(self, settings: FscMpcSettings | None = None) -> None:
        self.settings = settings or FscMpcSettings()

    def reset(self) -> FscMpcMemory:
        """Step 0: u(i; 0) = 0."""
        return FscMpcMemory((0.0,) * (2 * self.settings.horizon))

    def problem(
        self, own: VehicleState, leader: VehicleState, setpoint: LeaderFrameOffset
    ) -> Problem:
        """The instance of (6.15) at this state."""
        g = self.settings
        lq, lr, p, lo, hi = g._mats
        ref, vr, wr = virtual_reference(leader, setpoint)
        z0 = tracking_error(ref, (own.north_m, own.east_m, own.heading_rad))
        inc = reference_increment(
            leader.speed_mps, leader.turn_rate_rad_s, setpoint.forward_m, setpoint.right_m, g.dt_s
        )
        zv = np.array(z0)
        kappa = g.rho**2 * float(zv @ p @ zv) + g.contraction_abs_tol**2
        err = g.input_penalty is InputPenalty.ERROR
        return Problem(z0, (inc,) * g.horizon, vr, wr, err, g.dt_s, lq, lr, p, lo, hi, kappa)

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: VehicleState,
        setpoint: LeaderFrameOffset,
        memory: FscMpcMemory | None,
    ) -> ControllerStep:
        g = self.settings
        pb = self.problem(own, leader, setpoint)
        warm = self._warm(memory)
        sol = solve(
            pb,
            warm,
            g.max_iterations,
            g.tolerance,
            drop_when_infeasible=g.relaxation is Relaxation.DROP,
        )
        return self._result(pb, sol)

    # -- helpers -----------------------------------------------------------------
    def _warm(self, memory: FscMpcMemory | None) -> np.ndarray:
        n = 2 * self.settings.horizon
        if memory is None or len(memory.warm) != n:
            return np.zeros(n)
        return np.array(memory.warm, dtype=float)

    def _result(self, pb: Problem, sol: Solution) -> ControllerStep:
        g = self.settings
        events: set[Event] = set()
        u = sol.u
        if sol.status is SolveStatus.FAILED or not np.all(np.isfinite(u)):
            events.add(Event.SOLVER_FAILED)
            v, w, _ = min_first_state(pb, (0.0, 0.0), -math.inf)
            if not (math.isfinite(v) and math.isfinite(w)):
                v, w = 0.0, 0.0
            u = np.zeros(2 * g.horizon)
            u[0], u[1] = v, w
        if sol.status is SolveStatus.RELAXED:
            events.add(Event.CONTRACTION_RELAXED)
        _, _, p, lo, hi = g._mats
        u = np.clip(u, lo, hi)
        _, z1 = cost_and_z1(pb, u)
        z0 = np.array(pb.z0)
        n0 = math.sqrt(float(z0 @ p @ z0))
        n1 = math.sqrt(max(_constraint(pb, z1) + pb.kappa, 0.0))
        shifted = np.concatenate((u[2:], u[-2:]))
        info = {
            "status": float(sol.status.value),
            "cost": float(sol.cost),
            "iterations": float(sol.iterations),
            "qp_iterations": float(sol.qp_iterations),
            "contraction_ratio": n1 / n0 if n0 > 0.0 else 0.0,
            "rho_used": math.sqrt(max(sol.kappa - g.contraction_abs_tol**2, 0.0)) / n0
            if n0 > 0.0
            else g.rho,
            "x_e_m": pb.z0[0],
            "y_e_m": pb.z0[1],
            "theta_e_rad": pb.z0[2],
        }
        plan = tuple((float(u[2 * i]), float(u[2 * i + 1])) for i in range(1, g.horizon))
        return ControllerStep(
            VelocityInput(float(u[0]), float(u[1])),
            FscMpcMemory(tuple(shifted.tolist())),
            frozenset(events),
            info,
            plan,
        )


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
    from uavform.controllers._mpc_sqp import _with_kappa

    pk = _with_kappa(pb, kappa)

    def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
        r, jac, _, _ = residual_jacobian(pk, u)
        return float(r @ r), 2.0 * (jac.T @ r)

    def cfun(u: np.ndarray) -> float:
        _, z = cost_and_z1(pk, u)
        return -_constraint(pk, z)

    def cjac(u: np.ndarray) -> np.ndarray:
        _, _, z1a, b0 = residual_jacobian(pk, u)
        gr = np.zeros(u.size)
        gr[:2] = -2.0 * (b0.T @ (pk.p @ z1a))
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
