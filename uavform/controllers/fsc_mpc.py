"""FSC-MPC: first-state contractive model predictive control, thesis §6.3 (6.10)-(6.15).

At each sample t_k the controller solves

    min_u  J_H = Σ_{i=1..H} ‖z(k+i)‖²_Q + ‖u(k+i−1)‖²_R                (6.13)-(6.14)
    s.t.   z(k+1) = f(z(k), u(k)),  u ∈ U,  ‖z(k+1)‖_P ≤ ρ ‖z(k)‖_P       (6.15)

and applies u*(1; k).  The state z (``FscMpcSettings.state``, :class:`MpcState`) is the
tracking error z_e (6.3) of the robot with respect to the (virtual) reference robot for
tracking, or its polar coordinates z_q = [l, φ, α] (6.8) for point stabilization (§6.3:
"systems like (6.4) and (6.9)"): with z_e a lateral offset beside a goal at rest can never
be contracted (docs/thesis_tables.md), with z_q it can.  ``AUTO`` uses z_q while the
reference is at rest over the whole horizon and z_e otherwise, so one controller does
tracking, point stabilization and both at once (a reference that stops and reverses,
§6.5.3); it is the default (with a moving reference it is ``CARTESIAN``).

Reconstruction choices (see docs/thesis_tables.md):

* Prediction model f: the exact ZOH discretization of the error kinematics (6.4) —
  both robots move on arcs over δT (:mod:`._mpc_model`).  The reference trajectory is
  built one step per horizon step from the leader's transmitted plan (§7.2 Step 1,
  ``leader_input = LeaderPlan``): the virtual reference (7.1) moves by the rigid-point arc
  of the leader's planned input of that step, and that step's feed-forward enters the
  error-input penalty.  Given a bare ``VehicleState`` (or an empty plan) the leader's
  current [v_r, ω_r] is held over the horizon; a plan shorter than H has its last entry
  held.  z_q
  is an output map of the predicted z_e (exact (6.9) under ZOH), α and φ lifted
  continuously along the horizon; at t_k they are (6.8) as printed, wrapped to (−π, π].
  Within ``polar_min_range_m`` of the goal z_e is used ((6.9) is singular at l = 0).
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

from uavform.controllers._mpc_model import reference_increment, unicycle_step
from uavform.controllers._mpc_sqp import (
    Problem,
    Solution,
    SolveStatus,
    first_state,
    min_first_state,
    solve,
)
from uavform.controllers._mpc_sqp import constraint as _constraint
from uavform.controllers.base import (
    ControllerStep,
    Event,
    LeaderPlan,
    OutputKind,
    SettingsController,
    VelocityInput,
)
from uavform.controllers.tracking import (
    polar_coordinates,
    relative_pose,
    tracking_error,
    virtual_reference,
)
from uavform.errors import InvalidValueError
from uavform.types import LeaderFrameOffset, VehicleState, wrap_pi

__all__ = [
    "FscMpcController",
    "FscMpcMemory",
    "FscMpcSettings",
    "InputPenalty",
    "MpcState",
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


class MpcState(Enum):
    """Which state z the cost (6.13) and the contraction (6.15) are written in."""

    # the tracking error z_e (6.3) — tracking (§6.5.1); cannot stabilize at a goal at rest
    CARTESIAN = "cartesian"
    # the polar coordinates z_q = [l, φ, α] (6.8) of the goal — point stabilization (§6.5.2)
    POLAR = "polar"
    # z_q while the reference is at rest, z_e while it moves (§6.5.3: tracking and
    # stabilization at once); z_e within ``polar_min_range_m`` of the goal
    AUTO = "auto"


class InputPenalty(Enum):
    """Which input (6.14)'s ‖u‖²_R penalizes."""

    ERROR = "error"  # u_e of (6.5): deviation from the reference's feed-forward
    ABSOLUTE = "absolute"  # [v, ω]


def _spd(name: str, m: Matrix, n: int, semi: bool = False) -> np.ndarray:
    try:
        a = np.array(m, dtype=float)
    except (TypeError, ValueError):
        raise InvalidValueError(name, m, f"a {n}×{n} symmetric positive-definite matrix") from None
    if a.shape != (n, n) or not np.all(np.isfinite(a)):
        raise InvalidValueError(name, m, f"a finite {n}×{n} matrix")
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-12 * (1.0 + float(np.max(np.abs(a))))):
        raise InvalidValueError(name, m, "a symmetric matrix")
    ev = np.linalg.eigvalsh(a)
    if semi:
        if float(ev[0]) < -1e-12 * (1.0 + float(ev[-1])) or float(ev[-1]) <= 0.0:
            raise InvalidValueError(
                name, m, "a positive-semidefinite, non-zero matrix (eigenvalues >= 0)"
            )
    elif float(ev[0]) <= 0.0:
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
    state: MpcState = MpcState.AUTO
    # z_e instead of z_q within this distance of the goal (z_q is singular at l = 0)
    polar_min_range_m: float = 1e-3
    # the reference counts as at rest (AUTO) when |v_r| and |ω_r| are at most these
    rest_speed_mps: float = 1e-9
    rest_turn_rate_rad_s: float = 1e-9
    # SQP iterations when (6.15) is infeasible (u_0 is then fixed; only the tail moves)
    max_relaxed_iterations: int = 6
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
        # the thesis asks P > 0; §7.3.2 uses P = diag(1, 1, 0), so P ⪰ 0 (non-zero) is allowed
        p = _spd("p", self.p, 3, semi=True)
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
        if not isinstance(self.state, MpcState):
            raise InvalidValueError("state", self.state, f"one of {[m.value for m in MpcState]}")
        for name in ("polar_min_range_m", "rest_speed_mps", "rest_turn_rate_rad_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise InvalidValueError(name, v, "a finite number >= 0")
        if not (isinstance(self.max_relaxed_iterations, int) and self.max_relaxed_iterations >= 1):
            raise InvalidValueError(
                "max_relaxed_iterations", self.max_relaxed_iterations, "an integer >= 1"
            )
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


class FscMpcController(SettingsController):
    """FSC-MPC (6.15) for a unicycle tracking (or stabilizing at) a reference robot.

    ``leader`` is the reference robot's :class:`LeaderPlan` (its state and planned inputs,
    §7.2 Step 1) or just its state ([v_r, ω_r] = speed_mps, turn_rate_rad_s, then held over
    the horizon); ``setpoint`` an offset in its frame ((0, 0): the reference itself; otherwise the
    virtual reference robot (7.1)).  Output: :class:`VelocityInput` within the bounds.
    """

    leader_input: ClassVar[type] = LeaderPlan
    setpoint_input: ClassVar[type] = LeaderFrameOffset  # (l, η) converted by the agent
    output_kind: ClassVar[OutputKind] = OutputKind.VELOCITY

    settings_type = FscMpcSettings
    settings: FscMpcSettings

    def reset(self) -> FscMpcMemory:
        """Step 0: u(i; 0) = 0."""
        return FscMpcMemory((0.0,) * (2 * self.settings.horizon))

    def leader_inputs(
        self, leader: VehicleState | LeaderPlan, t_s: float
    ) -> tuple[VehicleState, list[tuple[float, float]]]:
        """The leader's state at ``t_s`` and its inputs [v_i, ω_i](k+m), m = 0..H−1 (§7.2
        Step 1): from a :class:`LeaderPlan` sampled at the middle of each δT (its last entry
        held beyond its end; the state's own input when the plan is empty), or the current
        input of a bare :class:`VehicleState` held over the horizon.  A plan whose state is
        older than ``t_s`` is rolled forward along the plan to ``t_s``."""
        g = self.settings
        if not isinstance(leader, LeaderPlan):
            return leader, [(leader.speed_mps, leader.turn_rate_rad_s)] * g.horizon
        st = leader.state
        plan = leader.inputs
        if not plan:
            return st, [(st.speed_mps, st.turn_rate_rad_s)] * g.horizon
        pdt = leader.dt_s if leader.dt_s > 0.0 else g.dt_s
        last = len(plan) - 1
        t0 = st.t_s  # the plan's inputs apply from the state's time on

        def at(t: float) -> tuple[float, float]:
            return plan[min(max(math.floor((t - t0) / pdt + 1e-9), 0), last)]

        lag = t_s - st.t_s
        if lag > 1e-9:  # a stale leader state: bring it to our sample time along its plan
            v, w = at(st.t_s + 0.5 * lag)
            n, e, h = unicycle_step(st.north_m, st.east_m, st.heading_rad, v, w, lag)
            st = VehicleState(t_s, n, e, st.alt_m, wrap_pi(h), v, w)
        return st, [at(t_s + (m + 0.5) * g.dt_s) for m in range(g.horizon)]

    def uses_polar(
        self,
        z_e: tuple[float, float, float],
        vr: float | tuple[float, ...],
        wr: float | tuple[float, ...],
    ) -> bool:
        """Whether this sample's (6.15) is written in z_q (6.8) rather than z_e (6.3).
        ``vr``, ``wr``: the reference's feed-forward, one value or one per horizon step;
        AUTO takes z_q only when the reference is at rest over the whole horizon."""
        g = self.settings
        if g.state is MpcState.CARTESIAN:
            return False
        if math.hypot(z_e[0], z_e[1]) <= g.polar_min_range_m:
            return False
        if g.state is MpcState.POLAR:
            return True
        vs = vr if isinstance(vr, tuple) else (vr,)
        ws = wr if isinstance(wr, tuple) else (wr,)
        return all(abs(v) <= g.rest_speed_mps for v in vs) and all(
            abs(w) <= g.rest_turn_rate_rad_s for w in ws
        )

    def problem(
        self,
        own: VehicleState,
        leader: VehicleState | LeaderPlan,
        setpoint: LeaderFrameOffset,
        t_s: float | None = None,
    ) -> Problem:
        """The instance of (6.15) at this state: the virtual reference (7.1) of the leader's
        pose, moved one step per horizon step by the leader's (planned) inputs."""
        g = self.settings
        lq, lr, p, lo, hi = g._mats
        lead, inputs = self.leader_inputs(leader, own.t_s if t_s is None else t_s)
        ref, _, _ = virtual_reference(lead, setpoint)
        fwd, right = setpoint.forward_m, setpoint.right_m
        pose = (own.north_m, own.east_m, own.heading_rad)
        z0 = tracking_error(ref, pose)
        if all(u == inputs[0] for u in inputs):  # one arc repeated (no plan, or a steady one)
            incs = (reference_increment(inputs[0][0], inputs[0][1], fwd, right, g.dt_s),)
            incs *= g.horizon
        else:
            incs = tuple(reference_increment(v, w, fwd, right, g.dt_s) for v, w in inputs)
        # the virtual reference's feed-forward [v_r, ω_r] (7.1): v_i − ω_i Δy, ω_i
        vrs = tuple(v - w * right for v, w in inputs)
        wrs = tuple(w for _, w in inputs)
        polar = self.uses_polar(z0, vrs, wrs)
        if polar:
            # (6.8) as printed, of the robot's pose in the goal frame: φ = atan2(−y, −x) and
            # α = φ − θ, both in (−π, π]; φ = α − θ_e + shift along the prediction
            _, phi, alpha = polar_coordinates(relative_pose(ref, pose))
            shift = phi - alpha + z0[2]
            y0 = (math.hypot(z0[0], z0[1]), phi, alpha)
        else:
            alpha = shift = 0.0
            y0 = z0
        yv = np.array(y0)
        kappa = g.rho**2 * float(yv @ p @ yv) + g.contraction_abs_tol**2
        err = g.input_penalty is InputPenalty.ERROR
        return Problem(
            z0,
            incs,
            vrs,
            wrs,
            err,
            g.dt_s,
            lq,
            lr,
            p,
            lo,
            hi,
            kappa,
            polar,
            alpha,
            shift,
            min(g.polar_min_range_m, 1e-6) if g.polar_min_range_m > 0 else 1e-9,
        )

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: VehicleState | LeaderPlan,
        setpoint: LeaderFrameOffset,
        memory: FscMpcMemory | None,
    ) -> ControllerStep:
        g = self.settings
        pb = self.problem(own, leader, setpoint, t_s)
        warm = self._warm(memory)
        sol = solve(
            pb,
            warm,
            g.max_iterations,
            g.tolerance,
            drop_when_infeasible=g.relaxation is Relaxation.DROP,
            max_relaxed_iter=g.max_relaxed_iterations,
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
        _, _, _, lo, hi = g._mats
        ul = np.clip(u, lo, hi).tolist()
        z1 = sol.z1 if ul == sol.u.tolist() else first_state(pb, ul[0], ul[1])
        n0 = math.sqrt(max(_constraint(pb, pb.output(pb.z0)) + pb.kappa, 0.0))
        n1 = math.sqrt(max(_constraint(pb, z1) + pb.kappa, 0.0))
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
            "polar": float(pb.polar),
        }
        plan = tuple((ul[2 * i], ul[2 * i + 1]) for i in range(1, g.horizon))
        shifted = tuple(ul[2:] + ul[-2:])
        return ControllerStep(
            VelocityInput(float(u[0]), float(u[1])),
            FscMpcMemory(shifted),
            frozenset(events),
            info,
            plan,
        )
