"""Dual-mode distributed MPC for leader-following formations, thesis §5.3 (5.2)-(5.8) and
its algorithm (steps 1(a)-(c), 2(a)-(d)), with the terminal controllers of §5.3.3: the
SBC (5.9)-(5.10) or the robust law (5.11) (= C3 (4.30)).

Each follower j solves its own problem (5.6) over H samples of δT: the error model is the
exact ZOH unicycle (5.1) of both robots, the leader driven by the inputs u_i(·; k) it
transmitted, and the error x^e_j of (5.2) in the leader's frame (see ``_dmpc_model``).

Design choices (the thesis leaves them open; each is tested):

* Stage cost (5.5) is ‖x^e‖²_Q + ‖u_j - u_i‖²_R: the input is penalised as its deviation
  from the leader's transmitted input.  With ‖u_j‖²_R as printed, a formation moving at
  20 m/s would never have zero cost, contradicting "J_H = 0 only when x^e = 0 and u = 0"
  in error coordinates; the deviation form has L(0, 0) = 0 at every formation equilibrium
  of a straight-line leader.
* λ(·) of (5.4) is taken as 1 along the horizon (a 0/1 switch inside the cost makes it
  discontinuous, which a gradient solver cannot use); the terminal constraint
  x^e(k+H) ∈ X_f of (5.8) is imposed as an exact quadratic penalty
  w_f·max(0, ‖x^e(k+H)‖ - r)², so that a start far outside X_f (where the hard constraint
  is infeasible and Assumption 5.2 fails) still yields the best reachable plan; the solve
  status then says ``TERMINAL_UNREACHED``.
* X_f = B_r in the norm ‖x^e‖ = √(e_x² + e_y² + (ρ e_θ)²), ρ = ``heading_scale_m``.  r is
  chosen so that the terminal controller's command stays inside U on B_r: for the robust
  law the speed channel asks about k·e_x of extra speed, so r ≲ (v_i - v_min)/k; with
  the chain's U (15 ≤ v, v_i = 20) and k = 1 that is 5 m, we use r = 3 m.  X_f must be
  positively invariant under the terminal controller; we leave terminal mode only if the
  error grows past ``exit_radius_factor``·r (hysteresis, reported in ``info``).
* Solver: (5.6) is a box-constrained sum of squares; a projected Levenberg-Marquardt
  (``_dmpc_solver``) with the analytic Jacobian of the pose sensitivities, on inputs scaled
  to [0, 1] by U (the bounds are exact).  (scipy's L-BFGS-B with the adjoint gradient
  gave the same optima at ~25 ms per solve, mostly its own overhead.)  Every solve reports a
  :class:`SolveStatus`.  FAILED (exception, non-finite result or a cost above the warm
  start's) applies the shifted warm start of step 2(c) instead — always in U — and reports
  ``Event.SOLVER_FAILED``.  ITERATION_LIMIT applies the (improved) iterate.
* Timing: the controller is called every ``terminal_dt_s`` (≤ δT, δT an integer multiple).
  At MPC instants t_k = t_0 + kδT it runs steps 1(a)-(c); between instants the MPC input
  u_j(k) is held (step 2(a)) while the terminal controller, when active, runs at every
  call.  The robust law's output is a speed *rate* (4.12): its speed is integrated from
  the measured speed over ``terminal_dt_s``.
* The published plan (``ControllerStep.plan``) is u_j(·; k+1) = u_j(k+1..k+H), starting at
  the next instant t_k + δT (``info["plan_start_t_s"]``): step 2(c) (MPC: the shifted
  optimum with u^T at k+H) or 2(b) (terminal: the terminal controller's inputs along the
  prediction).  Predictions of the terminal controller use the SBC law, which needs only
  what a prediction knows (the leader's planned velocities); the robust law's leader-rate
  estimate exists only along measurements.
* A leader plan shorter than H is extended with its last input; an empty one with the
  leader state's own (speed, turn rate) (the thesis' initial step uses 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any, ClassVar

import numpy as np

from uavform.controllers._dmpc_model import (
    CostModel,
    InputBox,
    InputPair,
    PoseTuple,
    formation_error,
    rollout,
    terminal_norm,
    unicycle_step,
)
from uavform.controllers._dmpc_solver import solve_lm
from uavform.controllers.base import (
    ControllerStep,
    Event,
    LeaderPlan,
    OutputKind,
    SettingsController,
    VelocityInput,
)
from uavform.controllers.robust import RobustController, RobustSettings
from uavform.controllers.sbc import sbc_law
from uavform.errors import InvalidValueError
from uavform.types import FormationSetpoint, LeaderFrameOffset, VehicleState, require_finite


class TerminalKind(Enum):
    """The terminal controller u^T_j switched in inside X_f."""

    SBC = "sbc"  # (5.9)-(5.10)
    ROBUST = "robust"  # (5.11) = C3 (4.30)
    NONE = "none"  # conventional MPC: no terminal region, no terminal controller (§5.5.1)


class SolveStatus(Enum):
    """Outcome of one solve of (5.6) (``info["status"]`` carries ``code``)."""

    OK = 0  # converged; x^e(k+H) ∈ X_f (or no terminal constraint)
    TERMINAL_UNREACHED = 1  # converged, but x^e(k+H) ∉ X_f: soft constraint violated
    ITERATION_LIMIT = 2  # iteration budget exhausted; improved iterate applied
    FAILED = 3  # no usable solution: the shifted warm start applied (SOLVER_FAILED)
    NOT_SOLVED = 4  # terminal mode or between instants

    @property
    def code(self) -> float:
        return float(self.value)


class Mode(Enum):
    MPC = "mpc"
    TERMINAL = "terminal"


def diag(*values: float) -> tuple[tuple[float, ...], ...]:
    """A diagonal matrix as a tuple of rows."""
    n = len(values)
    return tuple(tuple(float(values[i]) if i == j else 0.0 for j in range(n)) for i in range(n))


def _check_pd(name: str, m: Any, n: int) -> tuple[tuple[float, ...], ...]:
    try:
        a = np.array(m, dtype=float)
    except (TypeError, ValueError):
        raise InvalidValueError(name, m, f"a {n}x{n} matrix") from None
    if a.shape != (n, n) or not np.all(np.isfinite(a)):
        raise InvalidValueError(name, m, f"a finite {n}x{n} matrix")
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-12):
        raise InvalidValueError(name, m, "a symmetric matrix")
    if np.min(np.linalg.eigvalsh(a)) <= 0.0:
        raise InvalidValueError(name, m, "a positive-definite matrix")
    return tuple(tuple(float(x) for x in row) for row in a)


@dataclass(frozen=True, slots=True)
class SBCGains:
    """Gains of the SBC terminal controller (5.10) and the offset d of its controlled point."""

    k1: float = 1.0
    k2: float = 1.0
    offset_m: float = 5.0  # d: the heading mode (5.20) has rate v_i/d; keep v_i·Δt/d < 1

    def __post_init__(self) -> None:
        require_finite(self)
        for name in ("k1", "k2", "offset_m"):
            if not getattr(self, name) > 0.0:
                raise InvalidValueError(name, getattr(self, name), "> 0")


@dataclass(frozen=True, slots=True)
class DualModeSettings:
    """Settings of one follower's dual-mode MPC (§5.3).  Defaults: the chain of §5.5.3.

    Not given by the thesis, chosen (tuned on §5.5.3/5.5.4, see the tests): Q = diag(1, 1,
    100), R = diag(0.1, 100) on the deviation from the leader's input, r = 3 m, ρ = 10 m/rad,
    exit at 2r, w_f = 1000; robust terminal K = diag(1, 1), β1 = diag(1, 1) with arctan
    (β = 5 saturates U in the chain and makes the tail robots leave X_f); SBC k1 = k2 = 1,
    d = 5 m; terminal controllers at 10 Hz (δT = 0.5 s is too slow for the SBC heading mode
    at d = 5 m: v_i·δT/d = 2).
    """

    dt_s: float = 0.5  # δT
    horizon: int = 6  # H
    q: tuple[tuple[float, ...], ...] = diag(1.0, 1.0, 100.0)  # on (e_x m, e_y m, e_θ rad)
    r: tuple[tuple[float, ...], ...] = diag(0.1, 100.0)  # on (v - v_i, ω - ω_i)
    bounds: InputBox = field(default_factory=lambda: InputBox(15.0, 50.0, 0.3))  # U
    terminal: TerminalKind = TerminalKind.ROBUST
    terminal_radius_m: float = 3.0  # r of X_f = B_r
    heading_scale_m: float = 10.0  # ρ: metres per radian of heading error in ‖·‖ of B_r
    exit_radius_factor: float = 2.0  # leave terminal mode beyond this × r
    terminal_weight: float = 1000.0  # w_f of the terminal penalty
    terminal_dt_s: float | None = 0.1  # call period (terminal controller rate); None: δT
    max_iterations: int = 30
    tolerance: float = 1e-6  # relative decrease / projected-gradient stop
    sbc: SBCGains = field(default_factory=SBCGains)
    robust: RobustSettings = field(
        default_factory=lambda: RobustSettings(k1=1.0, k2=1.0, beta1=1.0, beta2=1.0)
    )

    def __post_init__(self) -> None:
        for name in (
            "dt_s",
            "terminal_radius_m",
            "heading_scale_m",
            "terminal_weight",
            "tolerance",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise InvalidValueError(name, v, "a finite number > 0")
        for name in ("horizon", "max_iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidValueError(name, v, "an integer >= 1")
        if not (math.isfinite(self.exit_radius_factor) and self.exit_radius_factor >= 1.0):
            raise InvalidValueError("exit_radius_factor", self.exit_radius_factor, ">= 1")
        object.__setattr__(self, "q", _check_pd("q", self.q, 3))
        object.__setattr__(self, "r", _check_pd("r", self.r, 2))
        if not isinstance(self.bounds, InputBox):
            raise InvalidValueError("bounds", self.bounds, "an InputBox (the input set U)")
        if not isinstance(self.terminal, TerminalKind):
            raise InvalidValueError("terminal", self.terminal, [k.value for k in TerminalKind])
        if self.terminal_dt_s is not None:
            tdt = self.terminal_dt_s
            if not (math.isfinite(tdt) and 0.0 < tdt <= self.dt_s):
                raise InvalidValueError("terminal_dt_s", tdt, f"within (0, dt_s = {self.dt_s}]")
            ratio = self.dt_s / tdt
            if abs(ratio - round(ratio)) > 1e-9 * ratio:
                raise InvalidValueError(
                    "terminal_dt_s", tdt, f"dt_s / terminal_dt_s an integer (dt_s = {self.dt_s})"
                )

    @property
    def call_dt_s(self) -> float:
        return self.dt_s if self.terminal_dt_s is None else self.terminal_dt_s


@dataclass(frozen=True, slots=True)
class DualModeMemory:
    """What a follower remembers between calls."""

    next_instant_t_s: float | None = None
    mode: Mode = Mode.MPC
    held: InputPair | None = None  # u_j(k), applied over [t_k, t_k+1) in MPC mode
    plan: tuple[InputPair, ...] = ()  # u_j(k+1..k+H): the warm start and the published plan
    terminal_memory: Any = None
    instants: int = 0
    last_status: SolveStatus = SolveStatus.NOT_SOLVED


@dataclass(frozen=True, slots=True)
class SolveResult:
    inputs: tuple[InputPair, ...]
    status: SolveStatus
    cost: float
    iterations: int
    terminal_error: float


def leader_inputs_for(plan: LeaderPlan, t_s: float, dt_s: float, horizon: int) -> list[InputPair]:
    """u_i(k..k+H-1) sampled from the transmitted plan at the middle of each interval."""
    st = plan.state
    if not plan.inputs:
        return [(st.speed_mps, st.turn_rate_rad_s)] * horizon
    out = []
    n_in = len(plan.inputs)
    pdt = plan.dt_s if plan.dt_s > 0.0 else dt_s
    for m in range(horizon):
        idx = math.floor((t_s + (m + 0.5) * dt_s - st.t_s) / pdt)
        out.append(plan.inputs[min(max(idx, 0), n_in - 1)])
    return out


def solve(
    model: CostModel, warm: list[InputPair], bounds: InputBox, settings: DualModeSettings
) -> SolveResult:
    """One solve of (5.6) (projected Levenberg-Marquardt, ``_dmpc_solver``) from the warm
    start; FAILED if the result is not finite or not better than the warm start."""
    hz = model.horizon
    u_warm = [c for pair in warm for c in bounds.clip(*pair)[:2]]
    j_warm = model.value_and_grad(u_warm)[0]
    try:
        res = solve_lm(model, u_warm, bounds, settings.max_iterations, settings.tolerance)
        ok = res.finite and math.isfinite(res.cost) and res.cost <= j_warm
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        ok = False
    if ok:
        u, j, nit = list(res.u), res.cost, res.iterations
        status = SolveStatus.OK if res.converged else SolveStatus.ITERATION_LIMIT
    else:
        u, j, nit, status = u_warm, j_warm, 0, SolveStatus.FAILED
    if not math.isfinite(j):
        j = 0.0 if not math.isfinite(j_warm) else j_warm
    pairs = tuple((u[2 * m], u[2 * m + 1]) for m in range(hz))
    term = model.terminal_error(u) if model.terminal_weight > 0.0 else 0.0
    limit = model.terminal_radius_m * (1.0 + 1e-3)
    if status is SolveStatus.OK and model.terminal_weight > 0.0 and term > limit:
        status = SolveStatus.TERMINAL_UNREACHED
    return SolveResult(pairs, status, j, nit, term)


class DualModeMPC(SettingsController):
    """One follower's dual-mode MPC (§5.3); ``leader`` is a :class:`LeaderPlan`, the set
    point a :class:`LeaderFrameOffset` F^d_ij = [Δx, Δy] (a ``FormationSetpoint`` [l, η]
    is converted).  Output: ``VelocityInput`` in U."""

    leader_input: ClassVar[type] = LeaderPlan
    output_kind: ClassVar[OutputKind] = OutputKind.VELOCITY
    name: ClassVar[str] = "DMPC"

    settings_type = DualModeSettings
    settings: DualModeSettings

    def __init__(self, settings: DualModeSettings | None = None) -> None:
        super().__init__(settings)
        self._robust = RobustController(self.settings.robust)

    def reset(self) -> DualModeMemory:
        return DualModeMemory()

    # -- helpers ------------------------------------------------------------------------
    def _predict_leader(
        self, plan: LeaderPlan, t_s: float
    ) -> tuple[list[PoseTuple], list[InputPair]]:
        st = self.settings
        ui = leader_inputs_for(plan, t_s, st.dt_s, st.horizon)
        s = plan.state
        p0: PoseTuple = (s.north_m, s.east_m, s.heading_rad)
        lag = t_s - s.t_s
        if lag > 1e-9:  # a stale leader state: bring it to our sample time
            p0 = unicycle_step(p0, *leader_inputs_for(plan, s.t_s, lag, 1)[0], lag)
        return rollout(p0, ui, st.dt_s), ui

    def _sbc_command(
        self, leader: PoseTuple, ui: InputPair, own: PoseTuple, offset: LeaderFrameOffset
    ) -> tuple[float, float]:
        g = self.settings.sbc
        fwd = offset.forward_m + g.offset_m  # the controlled point P_j is d ahead of p_j
        terms = sbc_law(
            leader,
            ui[0],
            ui[1],
            own,
            math.hypot(fwd, offset.right_m),
            math.atan2(offset.right_m, fwd) % (2.0 * math.pi),
            g.k1,
            g.k2,
            g.offset_m,
        )
        v, w, _ = self.settings.bounds.clip(terms.speed_mps, terms.turn_rate_rad_s)
        return v, w

    def _terminal_plan(
        self,
        own: PoseTuple,
        leader_poses: list[PoseTuple],
        ui: list[InputPair],
        offset: LeaderFrameOffset,
        first: InputPair,
    ) -> tuple[InputPair, ...]:
        """u^T_j(k+1..k+H) along the prediction (step 2(b))."""
        dt = self.settings.dt_s
        p = unicycle_step(own, *first, dt)
        out = []
        for m in range(1, self.settings.horizon + 1):
            li = leader_poses[min(m, len(leader_poses) - 1)]
            u = self._sbc_command(li, ui[min(m, len(ui) - 1)], p, offset)
            out.append(u)
            p = unicycle_step(p, *u, dt)
        return tuple(out)

    def _terminal_step(
        self,
        t_s: float,
        own: VehicleState,
        plan: LeaderPlan,
        offset: LeaderFrameOffset,
        memory: Any,
    ) -> tuple[InputPair, Any, frozenset[Event]]:
        st = self.settings
        lead = plan.state
        if st.terminal is TerminalKind.SBC:
            u = self._sbc_command(
                (lead.north_m, lead.east_m, lead.heading_rad),
                (lead.speed_mps, lead.turn_rate_rad_s),
                (own.north_m, own.east_m, own.heading_rad),
                offset,
            )
            return u, None, frozenset()
        res = self._robust.step(t_s, own, lead.pose(), offset.to_setpoint(), memory)
        vdot, w = res.output.as_tuple()
        v, w, _ = st.bounds.clip(own.speed_mps + vdot * st.call_dt_s, w)
        return (v, w), res.memory, res.events

    # -- the contract -------------------------------------------------------------------
    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: LeaderPlan,
        setpoint: LeaderFrameOffset | FormationSetpoint,
        memory: DualModeMemory | None = None,
    ) -> ControllerStep:
        st = self.settings
        mem = memory if memory is not None else DualModeMemory()
        if not isinstance(leader, LeaderPlan):
            raise InvalidValueError("leader", type(leader).__name__, "a LeaderPlan")
        offset = setpoint.to_offset() if isinstance(setpoint, FormationSetpoint) else setpoint
        own_p: PoseTuple = (own.north_m, own.east_m, own.heading_rad)
        eps = 1e-6 * st.call_dt_s
        at_instant = mem.next_instant_t_s is None or t_s >= mem.next_instant_t_s - eps
        if not at_instant:  # inside [t_k, t_k+1)
            info = {"plan_start_t_s": mem.next_instant_t_s, "status": SolveStatus.NOT_SOLVED.code}
            if mem.mode is Mode.MPC and mem.held is not None:
                info["terminal_mode"] = 0.0
                return ControllerStep(VelocityInput(*mem.held), mem, frozenset(), info, mem.plan)
            u, tmem, ev = self._terminal_step(t_s, own, leader, offset, mem.terminal_memory)
            info["terminal_mode"] = 1.0
            return ControllerStep(
                VelocityInput(*u),
                replace(mem, terminal_memory=tmem),
                ev | {Event.TERMINAL_MODE},
                info,
                mem.plan,
            )
        # -- step 1(a): measure own state, receive the leader's
        next_t = t_s + st.dt_s
        leader_poses, ui = self._predict_leader(leader, t_s)
        e = formation_error(leader_poses[0], own_p, offset)
        err = terminal_norm(e, st.heading_scale_m)
        info = {
            "plan_start_t_s": next_t,
            "error_norm_m": err,
            "e_x_m": e[0],
            "e_y_m": e[1],
            "e_heading_rad": e[2],
        }
        use_terminal = st.terminal is not TerminalKind.NONE
        radius = st.terminal_radius_m
        if mem.mode is Mode.TERMINAL:
            radius *= st.exit_radius_factor
        if use_terminal and err <= radius:
            # -- step 1(b): x^e ∈ X_f: the terminal controller
            tmem = mem.terminal_memory if mem.mode is Mode.TERMINAL else None
            u, tmem, ev = self._terminal_step(t_s, own, leader, offset, tmem)
            plan = self._terminal_plan(own_p, leader_poses, ui, offset, u)  # step 2(b)
            info.update(terminal_mode=1.0, status=SolveStatus.NOT_SOLVED.code)
            new = DualModeMemory(
                next_t, Mode.TERMINAL, u, plan, tmem, mem.instants + 1, SolveStatus.NOT_SOLVED
            )
            return ControllerStep(VelocityInput(*u), new, ev | {Event.TERMINAL_MODE}, info, plan)
        # -- step 1(c): solve (5.6) from the warm start u_j(·; k)
        if len(mem.plan) == st.horizon:
            warm = list(mem.plan)
        else:  # initial step (the thesis starts from 0; the leader's inputs are better)
            warm = [st.bounds.clip(v, w)[:2] for v, w in ui]
        model = CostModel(
            own_p,
            tuple(leader_poses),
            tuple(ui),
            offset,
            st.dt_s,
            st.q,  # type: ignore[arg-type]
            st.r,  # type: ignore[arg-type]
            st.terminal_radius_m,
            st.heading_scale_m,
            st.terminal_weight if use_terminal else 0.0,
        )
        res = solve(model, warm, st.bounds, st)
        events: frozenset[Event] = frozenset()
        if res.status is SolveStatus.FAILED:
            events = frozenset({Event.SOLVER_FAILED})
        u0 = res.inputs[0]
        # -- step 2(c): shift, append u^T at k+H (or repeat the last input)
        if use_terminal:
            poses = rollout(own_p, res.inputs, st.dt_s)
            tail = self._sbc_command(leader_poses[-1], ui[-1], poses[-1], offset)
        else:
            tail = res.inputs[-1]
        plan = (*res.inputs[1:], tail)
        info.update(
            terminal_mode=0.0,
            status=res.status.code,
            cost=res.cost,
            iterations=float(res.iterations),
            predicted_terminal_error_m=res.terminal_error,
        )
        new = DualModeMemory(next_t, Mode.MPC, u0, plan, None, mem.instants + 1, res.status)
        return ControllerStep(VelocityInput(*u0), new, events, info, plan)
