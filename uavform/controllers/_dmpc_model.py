"""Prediction model of the dual-mode MPC, thesis §5.2-5.3: the exact discrete unicycle
(5.1), the leader-frame formation error (5.2) and the cost (5.4)-(5.7) of problem (5.6)
with its analytic gradient.

Poses are ``(x, y, θ)`` = ``(north_m, east_m, heading_rad)``: with ẋ = v cos θ,
ẏ = v sin θ, θ̇ = ω the thesis' (5.1) and our NED (north, east, heading) are the same
equations.

Discretisation: over one sample δT the input is held (zero-order hold) and the unicycle
moves along an exact circular arc, written without the ω → 0 singularity as

    θ⁺ = θ + ωδT,   [x⁺, y⁺] = [x, y] + vδT·sinc(ωδT/2)·[cos, sin](θ + ωδT/2),

sinc(z) = sin z / z.  Everything is scalar ``math``: for H = 6 a numpy array per step
costs more than the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from uavform.controllers._mpc_model import unicycle_step as exact_unicycle_step
from uavform.errors import InvalidValueError
from uavform.kinematics import sinc, sinc_prime
from uavform.types import LeaderFrameOffset, require_finite, wrap_pi

PoseTuple = tuple[float, float, float]
InputPair = tuple[float, float]


@dataclass(frozen=True, slots=True)
class InputBox:
    """The input set U = {min_speed ≤ v ≤ max_speed, |ω| ≤ max_turn_rate} of (5.3)."""

    min_speed_mps: float
    max_speed_mps: float
    max_turn_rate_rad_s: float

    def __post_init__(self) -> None:
        require_finite(self)
        if not self.max_speed_mps > self.min_speed_mps:
            raise InvalidValueError(
                "max_speed_mps",
                self.max_speed_mps,
                f"> min_speed_mps ({self.min_speed_mps}) so that U is not empty",
            )
        if not self.max_turn_rate_rad_s > 0.0:
            raise InvalidValueError("max_turn_rate_rad_s", self.max_turn_rate_rad_s, "> 0")

    def clip(self, v: float, w: float) -> tuple[float, float, bool]:
        """(v, ω) projected onto U, and whether anything was clipped.  NaN maps to the
        nearest-to-zero admissible value (never emitted)."""
        vc = min(max(v, self.min_speed_mps), self.max_speed_mps)
        wc = min(max(w, -self.max_turn_rate_rad_s), self.max_turn_rate_rad_s)
        if not math.isfinite(vc):
            vc = min(max(0.0, self.min_speed_mps), self.max_speed_mps)
        if not math.isfinite(wc):
            wc = 0.0
        return vc, wc, (vc != v or wc != w)

    def contains(self, v: float, w: float, tol: float = 1e-9) -> bool:
        return (
            self.min_speed_mps - tol <= v <= self.max_speed_mps + tol
            and abs(w) <= self.max_turn_rate_rad_s + tol
        )


def unicycle_step(p: PoseTuple, v: float, w: float, dt_s: float) -> PoseTuple:
    """Exact ZOH step of (5.1) over ``dt_s`` (:func:`uavform.controllers._mpc_model.
    unicycle_step`, the one implementation), the heading wrapped to (-π, π]."""
    x, y, th = exact_unicycle_step(p[0], p[1], p[2], v, w, dt_s)
    return x, y, wrap_pi(th)


def formation_error(
    leader: PoseTuple, follower: PoseTuple, offset: LeaderFrameOffset
) -> tuple[float, float, float]:
    """x^e_j of (5.2): [Δx^d - Δx, Δy^d - Δy, θ_i - θ_j], (Δx, Δy) the follower's position
    in the leader's frame (forward, right); the heading error wrapped to (-π, π]."""
    xi, yi, thi = leader
    dx, dy = follower[0] - xi, follower[1] - yi
    ci, si = math.cos(thi), math.sin(thi)
    return (
        offset.forward_m - (ci * dx + si * dy),
        offset.right_m - (-si * dx + ci * dy),
        wrap_pi(thi - follower[2]),
    )


def rollout(p0: PoseTuple, inputs: Sequence[InputPair], dt_s: float) -> list[PoseTuple]:
    """Poses p(k), p(k+1), ..., p(k+len(inputs)) under the held inputs."""
    out = [p0]
    p = p0
    for v, w in inputs:
        p = unicycle_step(p, v, w, dt_s)
        out.append(p)
    return out


def terminal_norm(e: Sequence[float], heading_scale_m: float) -> float:
    """‖x^e‖ of the terminal ball B_r: √(e_x² + e_y² + (ρ e_θ)²), ρ a length per radian."""
    return math.sqrt(e[0] * e[0] + e[1] * e[1] + (heading_scale_m * e[2]) ** 2)


@dataclass(frozen=True, slots=True)
class CostModel:
    """The data of one instance of problem (5.6) for follower j at time k.

    ``leader_poses`` are p_i(k..k+H) predicted from the leader's transmitted inputs
    ``leader_inputs`` u_i(k..k+H-1).  Stage cost (5.5) is ‖x^e‖²_Q + ‖u_j - u_i‖²_R
    (input deviation from the leader's: see dual_mode_mpc for why), the terminal
    constraint x^e(k+H) ∈ B_r is imposed as the exact penalty
    w_f · max(0, ‖x^e(k+H)‖ - r)² (``terminal_weight`` = 0: conventional MPC).
    """

    follower0: PoseTuple
    leader_poses: tuple[PoseTuple, ...]
    leader_inputs: tuple[InputPair, ...]
    offset: LeaderFrameOffset
    dt_s: float
    q: tuple[tuple[float, float, float], ...]
    r: tuple[tuple[float, float], ...]
    terminal_radius_m: float
    heading_scale_m: float
    terminal_weight: float

    @property
    def horizon(self) -> int:
        return len(self.leader_inputs)

    def errors(self, u: Sequence[float]) -> list[tuple[float, float, float]]:
        """Predicted x^e(k+1..k+H) for the flat input vector u = [v0, ω0, v1, ω1, ...]."""
        pairs = [(u[2 * m], u[2 * m + 1]) for m in range(self.horizon)]
        poses = rollout(self.follower0, pairs, self.dt_s)
        return [
            formation_error(self.leader_poses[m], poses[m], self.offset)
            for m in range(1, self.horizon + 1)
        ]

    def value_and_grad(self, u: Sequence[float]) -> tuple[float, list[float]]:
        """J_H(u) and ∂J/∂u by one forward pass and one adjoint (backward) pass."""
        hz = self.horizon
        dt = self.dt_s
        q, r = self.q, self.r
        # forward: follower poses and the step partials
        x, y, th = self.follower0
        steps = []  # per step: (dx+/dθ, dy+/dθ, dx+/dv, dy+/dv, dx+/dω, dy+/dω)
        poses = []
        for m in range(hz):
            v, w = u[2 * m], u[2 * m + 1]
            z = 0.5 * w * dt
            s = sinc(z)
            c = v * dt * s
            a = th + z
            ca, sa = math.cos(a), math.sin(a)
            dc_dw = v * dt * sinc_prime(z) * 0.5 * dt
            steps.append(
                (
                    -c * sa,
                    c * ca,
                    dt * s * ca,
                    dt * s * sa,
                    dc_dw * ca - c * sa * 0.5 * dt,
                    dc_dw * sa + c * ca * 0.5 * dt,
                )
            )
            x, y, th = x + c * ca, y + c * sa, th + 2.0 * z
            poses.append((x, y, th))
        # costs and the gradient of each stage cost w.r.t. the follower pose at k+m
        cost = 0.0
        g_pose = []
        for m in range(hz):
            xi, yi, thi = self.leader_poses[m + 1]
            ci, si = math.cos(thi), math.sin(thi)
            px, py, pth = poses[m]
            dx, dy = px - xi, py - yi
            e = (
                self.offset.forward_m - (ci * dx + si * dy),
                self.offset.right_m - (-si * dx + ci * dy),
                wrap_pi(thi - pth),
            )
            qe = [q[i][0] * e[0] + q[i][1] * e[1] + q[i][2] * e[2] for i in range(3)]
            cost += e[0] * qe[0] + e[1] * qe[1] + e[2] * qe[2]
            ge = [2.0 * qe[0], 2.0 * qe[1], 2.0 * qe[2]]  # ∂L/∂e
            if m == hz - 1 and self.terminal_weight > 0.0:
                rho = self.heading_scale_m
                nrm = math.sqrt(e[0] * e[0] + e[1] * e[1] + (rho * e[2]) ** 2)
                excess = nrm - self.terminal_radius_m
                if excess > 0.0:
                    cost += self.terminal_weight * excess * excess
                    f = 2.0 * self.terminal_weight * excess / nrm
                    ge[0] += f * e[0]
                    ge[1] += f * e[1]
                    ge[2] += f * rho * rho * e[2]
            # e1 = Δx^d - (ci dx + si dy), e2 = Δy^d - (-si dx + ci dy), e3 = θi - θj
            g_pose.append(
                (
                    -ci * ge[0] + si * ge[1],
                    -si * ge[0] - ci * ge[1],
                    -ge[2],
                )
            )
        grad = [0.0] * (2 * hz)
        for m in range(hz):
            du_v = u[2 * m] - self.leader_inputs[m][0]
            du_w = u[2 * m + 1] - self.leader_inputs[m][1]
            rv = r[0][0] * du_v + r[0][1] * du_w
            rw = r[1][0] * du_v + r[1][1] * du_w
            cost += du_v * rv + du_w * rw
            grad[2 * m] = 2.0 * rv
            grad[2 * m + 1] = 2.0 * rw
        # adjoint: lam = ∂J/∂(pose at k+m+1), propagated backwards
        lx = ly = lth = 0.0
        for m in range(hz - 1, -1, -1):
            gx, gy, gth = g_pose[m]
            lx += gx
            ly += gy
            lth += gth
            dxdth, dydth, dxdv, dydv, dxdw, dydw = steps[m]
            grad[2 * m] += lx * dxdv + ly * dydv
            grad[2 * m + 1] += lx * dxdw + ly * dydw + lth * dt
            # pose(m+1) = pose(m) + ...: ∂/∂x = I plus the θ column
            lth = lth + lx * dxdth + ly * dydth
        return cost, grad

    def terminal_error(self, u: Sequence[float]) -> float:
        """‖x^e(k+H)‖ in the terminal-ball norm."""
        return terminal_norm(self.errors(u)[-1], self.heading_scale_m)

    def residuals(self, u: Sequence[float]) -> tuple[list[float], list[list[float]]]:
        """J_H(u) = ‖ρ(u)‖² as a sum of squares, with the Jacobian ∂ρ/∂u (forward
        sensitivities of the poses).  Rows: for each m, Lᵀ x^e(k+m) (Q = L Lᵀ); for each m,
        Mᵀ (u_j - u_i)(k+m) (R = M Mᵀ); last, the terminal hinge √w_f max(0, ‖x^e‖ - r)."""
        hz = self.horizon
        dt = self.dt_s
        lq, lr = _chol(self.q), _chol(self.r)
        nu = 2 * hz
        # sensitivities of the follower pose w.r.t. u: 3 rows x nu columns
        sx = [0.0] * nu
        sy = [0.0] * nu
        sth = [0.0] * nu
        x, y, th = self.follower0
        res: list[float] = []
        jac: list[list[float]] = []
        e_last = (0.0, 0.0, 0.0)
        de_last: list[list[float]] = []
        for m in range(hz):
            v, w = u[2 * m], u[2 * m + 1]
            z = 0.5 * w * dt
            s = sinc(z)
            c = v * dt * s
            a = th + z
            ca, sa = math.cos(a), math.sin(a)
            dc_dw = v * dt * sinc_prime(z) * 0.5 * dt
            dxdth, dydth = -c * sa, c * ca
            # propagate: new = old + θ-column * sθ_old, plus the direct input terms
            for col in range(2 * m):
                sx[col] += dxdth * sth[col]
                sy[col] += dydth * sth[col]
            sx[2 * m] = dt * s * ca
            sy[2 * m] = dt * s * sa
            sx[2 * m + 1] = dc_dw * ca - c * sa * 0.5 * dt
            sy[2 * m + 1] = dc_dw * sa + c * ca * 0.5 * dt
            sth[2 * m + 1] = dt
            x, y, th = x + c * ca, y + c * sa, th + 2.0 * z
            xi, yi, thi = self.leader_poses[m + 1]
            ci, si = math.cos(thi), math.sin(thi)
            dx, dy = x - xi, y - yi
            e = (
                self.offset.forward_m - (ci * dx + si * dy),
                self.offset.right_m - (-si * dx + ci * dy),
                wrap_pi(thi - th),
            )
            de = [
                [-ci * sx[k] - si * sy[k] for k in range(nu)],
                [si * sx[k] - ci * sy[k] for k in range(nu)],
                [-sth[k] for k in range(nu)],
            ]
            for i in range(3):  # rows of Lᵀ e
                res.append(sum(lq[j][i] * e[j] for j in range(i, 3)))
                jac.append([sum(lq[j][i] * de[j][k] for j in range(i, 3)) for k in range(nu)])
            e_last, de_last = e, de
        for m in range(hz):
            du = (u[2 * m] - self.leader_inputs[m][0], u[2 * m + 1] - self.leader_inputs[m][1])
            for i in range(2):
                res.append(sum(lr[j][i] * du[j] for j in range(i, 2)))
                row = [0.0] * nu
                for j in range(i, 2):
                    row[2 * m + j] = lr[j][i]
                jac.append(row)
        if self.terminal_weight > 0.0:
            rho = self.heading_scale_m
            e = e_last
            nrm = math.sqrt(e[0] * e[0] + e[1] * e[1] + (rho * e[2]) ** 2)
            excess = nrm - self.terminal_radius_m
            sw = math.sqrt(self.terminal_weight)
            if excess > 0.0:
                res.append(sw * excess)
                f = sw / nrm
                jac.append(
                    [
                        f
                        * (
                            e[0] * de_last[0][k]
                            + e[1] * de_last[1][k]
                            + rho * rho * e[2] * de_last[2][k]
                        )
                        for k in range(nu)
                    ]
                )
            else:
                res.append(0.0)
                jac.append([0.0] * nu)
        return res, jac


def _chol(m: Sequence[Sequence[float]]) -> list[list[float]]:
    """Lower Cholesky factor L (m = L Lᵀ) of a small positive-definite matrix."""
    n = len(m)
    lo = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = m[i][j] - sum(lo[i][k] * lo[j][k] for k in range(j))
            lo[i][j] = math.sqrt(s) if i == j else s / lo[j][j]
    return lo
