"""Closed loops of C1-C3 on the design model (§4.3): the error dynamics each control law is
built to produce, checked along simulated runs.

The follower is the dynamically extended unicycle (state x, y, ψ, V; input u_k = [V̇_k, ω_k]
straight from the controller's ``step``; no autopilot lag, no limits) and the leader a
unicycle with smooth, known V_j(t), ω_j(t).  Both are integrated here by a fixed-step RK4 —
no project simulator is used — and e(t) is recomputed from the logged positions by plain
geometry, then differentiated along time by finite differences:

* C1 (4.16):  ë + K ė + e = 0
* C2 (4.27):  ṙ = -φ(r),  r = ė + K e (4.22)
* C3 (4.31):  ṙ + K r + β1 atan(e) = Ω, where — with the dynamic extension — Ω is the
  leader-dependent part of ë.  Ω is computed independently from the exact kinematics:
  ë(u_k = 0, leader moving) - ë(u_k = 0, leader at rest) at each logged state (the
  V_k²-only part of ë is then exactly what the leader-at-rest term removes).

C1 and C2 get the leader's full state and are evaluated at every RK4 stage (a continuous
feedback, so the identities hold to integration accuracy).  C3 sees only the leader's
``Pose`` and differences it (α-β tracker, here a backward difference), so it is run as a
sampled controller (zero-order hold) with a small period: its identity then holds up to
O(δT), which is checked by halving δT.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.linalg

from tests.core.test_derivations import Motion, fd_rates
from uavform.controllers._formation import Switching
from uavform.controllers.base import Event
from uavform.controllers.feedback_linearization import (
    FeedbackLinearizationController,
    FeedbackLinearizationSettings,
)
from uavform.controllers.robust import LeaderTerms, RobustController, RobustSettings
from uavform.controllers.sliding_mode import SlidingModeController, SlidingModeSettings
from uavform.types import FormationSetpoint, Pose, VehicleState

SETPOINT = FormationSetpoint(100.0, 5 * math.pi / 4)


# --------------------------------------------------------------------------------------
# Leader: V_j(t), ω_j(t) smooth and known, with their derivatives.


def leader_speed(t: np.ndarray | float) -> tuple:
    """(V_j, V̇_j, V̈_j) at t."""
    return (17.5 + 2.0 * np.sin(0.7 * t), 1.4 * np.cos(0.7 * t), -0.98 * np.sin(0.7 * t))


def leader_turn(t: np.ndarray | float) -> tuple:
    """(ω_j, ω̇_j, ω̈_j) at t."""
    return (0.05 + 0.08 * np.sin(0.5 * t), 0.04 * np.cos(0.5 * t), -0.02 * np.sin(0.5 * t))


# state z = (x_j, y_j, ψ_j, x_k, y_k, ψ_k, V_k); input u = (V̇_k, ω_k)
def rhs(t: float, z: np.ndarray, u: tuple[float, float]) -> np.ndarray:
    vj, wj = float(leader_speed(t)[0]), float(leader_turn(t)[0])
    return np.array(
        [
            vj * math.cos(z[2]),
            vj * math.sin(z[2]),
            wj,
            z[6] * math.cos(z[5]),
            z[6] * math.sin(z[5]),
            u[1],
            u[0],
        ]
    )


def _wrap(a: float) -> float:
    return math.remainder(a, 2 * math.pi)


def own_state(t: float, z: np.ndarray) -> VehicleState:
    return VehicleState(t, z[3], z[4], 1000.0, _wrap(z[5]), z[6], 0.0)


def leader_state(t: float, z: np.ndarray) -> VehicleState:
    (vj, vj_dot, _), (wj, wj_dot, _) = leader_speed(t), leader_turn(t)
    return VehicleState(
        t, z[0], z[1], 1000.0, _wrap(z[2]), float(vj), float(wj), 0.0, float(vj_dot), float(wj_dot)
    )


@dataclass(frozen=True)
class Run:
    t: np.ndarray
    z: np.ndarray  # (steps + 1, 7)
    outputs: list  # ControllerStep of each sample
    dt: float


def initial_state() -> np.ndarray:
    """Leader at the origin heading π at 17.5 m/s (§4.4); follower off its slot:
    l = 115 (l^d = 100), η = η^d - 0.2, ψ_k = π + 0.15, V_k = 19."""
    psi_j, l0, eta0 = math.pi, 115.0, SETPOINT.bearing_rad - 0.2
    return np.array(
        [
            0.0,
            0.0,
            psi_j,
            l0 * math.cos(psi_j + eta0),
            l0 * math.sin(psi_j + eta0),
            math.pi + 0.15,
            19.0,
        ]
    )


def simulate_continuous(controller, duration_s: float, dt: float) -> Run:
    """RK4 with the (pure, memoryless) controller evaluated at every stage."""

    def u_at(t: float, z: np.ndarray):
        return controller.step(t, own_state(t, z), leader_state(t, z), SETPOINT, None)

    n = round(duration_s / dt)
    z = initial_state()
    zs, outs = [z], []
    for i in range(n):
        t = i * dt
        s1 = u_at(t, z)
        outs.append(s1)
        k1 = rhs(t, z, s1.output.as_tuple())
        z2 = z + dt / 2 * k1
        k2 = rhs(t + dt / 2, z2, u_at(t + dt / 2, z2).output.as_tuple())
        z3 = z + dt / 2 * k2
        k3 = rhs(t + dt / 2, z3, u_at(t + dt / 2, z3).output.as_tuple())
        z4 = z + dt * k3
        k4 = rhs(t + dt, z4, u_at(t + dt, z4).output.as_tuple())
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        zs.append(z)
    return Run(np.arange(n + 1) * dt, np.array(zs), outs, dt)


def simulate_sampled(controller, duration_s: float, dt: float) -> Run:
    """Sampled controller (zero-order hold over dt), fed the leader's Pose only; the
    plant (leader and follower) integrated by RK4 with the input held."""
    n = round(duration_s / dt)
    z = initial_state()
    memory = controller.reset()
    zs, outs = [z], []
    for i in range(n):
        t = i * dt
        out = controller.step(t, own_state(t, z), leader_state(t, z).pose(), SETPOINT, memory)
        memory = out.memory
        outs.append(out)
        u = out.output.as_tuple()
        k1 = rhs(t, z, u)
        k2 = rhs(t + dt / 2, z + dt / 2 * k1, u)
        k3 = rhs(t + dt / 2, z + dt / 2 * k2, u)
        k4 = rhs(t + dt, z + dt * k3, u)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        zs.append(z)
    return Run(np.arange(n + 1) * dt, np.array(zs), outs, dt)


# --------------------------------------------------------------------------------------
# e(t) from the logged positions, and its time derivatives


def formation_error(z: np.ndarray) -> np.ndarray:
    """e = F^d - F (4.10), (steps, 2): l = |a_k - a_j|, η = bearing of the follower in the
    leader's frame, e2 unwrapped along time (it never nears ±π in these runs)."""
    dx, dy = z[:, 3] - z[:, 0], z[:, 4] - z[:, 1]
    l = np.hypot(dx, dy)
    eta = np.arctan2(dy, dx) - z[:, 2]
    e2 = np.angle(np.exp(1j * (SETPOINT.bearing_rad - eta)))
    assert np.all(np.abs(e2) < 3.0)
    return np.stack([SETPOINT.range_m - l, np.unwrap(e2)], axis=1)


def time_derivatives(e: np.ndarray, h: float, order: int = 4) -> tuple[np.ndarray, ...]:
    """(e, ė, ë) at the interior samples: 5-point (order 4) or 3-point (order 2) stencils.
    The 3-point one is a positive averaging kernel, right for a zero-order-hold loop whose
    ë jumps at each sample."""
    if order == 4:
        c = e[2:-2]
        d1 = (-e[4:] + 8 * e[3:-1] - 8 * e[1:-3] + e[:-4]) / (12 * h)
        d2 = (-e[4:] + 16 * e[3:-1] - 30 * c + 16 * e[1:-3] - e[:-4]) / (12 * h**2)
        return c, d1, d2
    c = e[1:-1]
    return c, (e[2:] - e[:-2]) / (2 * h), (e[2:] - 2 * c + e[:-2]) / h**2


def _assert_clean(run: Run) -> None:
    """Outputs finite, no guard/fallback events, and the run stayed non-singular."""
    for out in run.outputs:
        assert math.isfinite(out.output.speed_rate_mps2)
        assert math.isfinite(out.output.turn_rate_rad_s)
        assert not out.events, out.events
    assert run.z[:, 6].min() > 5.0
    assert np.hypot(run.z[:, 3] - run.z[:, 0], run.z[:, 4] - run.z[:, 1]).min() > 20.0


def _worst(residual: np.ndarray, scale: np.ndarray) -> float:
    """Largest residual relative to the size of the terms it sums, with a floor of 1e-3 of
    the channel's largest term (once e has decayed, rounding is all that is left)."""
    return float(np.max(np.abs(residual) / (scale + 1e-3 * scale.max(axis=0))))


# --------------------------------------------------------------------------------------
# C1 (4.15) → (4.16)


K_C1 = (2.0, 3.0)  # distinct gains: a swapped channel would show


@pytest.fixture(scope="module")
def c1_run() -> Run:
    ctrl = FeedbackLinearizationController(FeedbackLinearizationSettings(*K_C1))
    return simulate_continuous(ctrl, 8.0, 0.01)


def test_c1_error_dynamics_4_16(c1_run: Run) -> None:
    _assert_clean(c1_run)
    e, ed, edd = time_derivatives(formation_error(c1_run.z), c1_run.dt)
    k = np.array(K_C1)
    residual = edd + k * ed + e
    scale = np.abs(edd) + np.abs(k * ed) + np.abs(e)
    assert scale[:, 0].max() > 1.0 and scale[:, 1].max() > 0.1  # a real transient
    worst = _worst(residual, scale)
    assert worst < 1e-5, f"(4.16) ë + Kė + e: worst relative residual {worst:.3g}"


def test_c1_error_follows_the_linear_solution(c1_run: Run) -> None:
    """e(t) is the solution of the linear (4.16) from e(0), ė(0) — ė(0) from the initial
    relative velocity, not from the controller."""
    z0 = c1_run.z[0]
    e_log = formation_error(c1_run.z)
    d = z0[3:5] - z0[0:2]
    vj, wj = float(leader_speed(0.0)[0]), float(leader_turn(0.0)[0])
    dd = z0[6] * np.array([math.cos(z0[5]), math.sin(z0[5])]) - vj * np.array(
        [math.cos(z0[2]), math.sin(z0[2])]
    )
    l = math.hypot(*d)
    ldot, etadot = d @ dd / l, (d[0] * dd[1] - d[1] * dd[0]) / l**2 - wj
    for i, (k, e0dot) in enumerate(zip(K_C1, (-ldot, -etadot), strict=True)):
        a = np.array([[0.0, 1.0], [-1.0, -k]])
        step = scipy.linalg.expm(a * c1_run.dt)  # x(t + δt) = e^{Aδt} x(t), exactly
        x = [np.array([e_log[0, i], e0dot])]
        for _ in c1_run.t[1:]:
            x.append(step @ x[-1])
        x0, expected = x[0], np.array(x)[:, 0]
        np.testing.assert_allclose(e_log[:, i], expected, rtol=0, atol=1e-6 * abs(x0).max())


# --------------------------------------------------------------------------------------
# C2 (4.24) → (4.27)


C2_SETTINGS = SlidingModeSettings(
    k1=2.0,
    k2=1.5,
    linear_gain=1.2,
    switching_gain=0.8,
    switching=Switching.ARCTAN,
    switching_width=0.5,
)


def phi_c2(r: np.ndarray) -> np.ndarray:
    """φ(r) = c·r + a·atan(r / width) (the thesis' r + a·sgn(r), arctan per §4.4)."""
    s = C2_SETTINGS
    return s.linear_gain * r + s.switching_gain * np.arctan(r / s.switching_width)


def test_c2_sliding_dynamics_4_27() -> None:
    run = simulate_continuous(SlidingModeController(C2_SETTINGS), 8.0, 0.01)
    _assert_clean(run)
    e, ed, edd = time_derivatives(formation_error(run.z), run.dt)
    k = np.array([C2_SETTINGS.k1, C2_SETTINGS.k2])
    r, rdot = ed + k * e, edd + k * ed
    residual = rdot + phi_c2(r)
    scale = np.abs(rdot) + np.abs(phi_c2(r))
    assert scale[:, 0].max() > 1.0 and scale[:, 1].max() > 0.1
    worst = _worst(residual, scale)
    assert worst < 1e-5, f"(4.27) ṙ + φ(r): worst relative residual {worst:.3g}"
    # r as the controller reports it agrees with r from the logged trajectory
    r_ctrl = np.array([[o.info["r1"], o.info["r2"]] for o in run.outputs])[2:-1]
    np.testing.assert_allclose(r_ctrl, r[: len(r_ctrl)], rtol=1e-6, atol=1e-6)


# --------------------------------------------------------------------------------------
# C3 (4.30) → (4.31)


C3_SETTINGS = RobustSettings(k1=2.0, k2=1.5, beta1=5.0, beta2=4.0, switching=Switching.ARCTAN)
C3_SKIP_S = 0.05  # the tracker needs two leader samples; skip the start


def leader_part_of_e_ddot(
    t: np.ndarray, z: np.ndarray, cancelled: LeaderTerms = LeaderTerms.NONE
) -> np.ndarray:
    """Ω: ë(u_k = 0, true leader motion) - ë(u_k = 0, the leader motion C3 cancels), from
    the exact kinematics (tests/core/test_derivations.py's reference), at logged states;
    (n, 2).  What (4.30) cancels is the leader at rest; with ``leader_terms = estimated``
    the leader at its speed and turn rate, unaccelerated."""
    n = len(t)
    zero = np.zeros(n)
    (vj, vj_dot, vj_ddot), (wj, wj_dot, wj_ddot) = leader_speed(t), leader_turn(t)
    lead = Motion(zero, zero, z[:, 2], vj, vj_dot, vj_ddot, wj, wj_dot, wj_ddot)
    if cancelled is LeaderTerms.NONE:
        rest = Motion(zero, zero, z[:, 2], zero, zero, zero, zero, zero, zero)
    else:  # the leader at its speed and turn rate, unaccelerated
        rest = Motion(zero, zero, z[:, 2], vj, zero, zero, wj, zero, zero)
    fol = Motion(
        z[:, 3] - z[:, 0], z[:, 4] - z[:, 1], z[:, 5], z[:, 6], zero, zero, zero, zero, zero
    )
    return (-fd_rates(lead, fol)[1] + fd_rates(rest, fol)[1]).T


def c3_residual(dt: float, terms: LeaderTerms = LeaderTerms.NONE) -> tuple[float, Run]:
    settings = dataclasses.replace(C3_SETTINGS, leader_terms=terms)
    run = simulate_sampled(RobustController(settings), 3.0, dt)
    _assert_clean(run)
    e, ed, edd = time_derivatives(formation_error(run.z), dt, order=2)
    k = np.array([C3_SETTINGS.k1, C3_SETTINGS.k2])
    beta = np.array([C3_SETTINGS.beta1, C3_SETTINGS.beta2])
    r, rdot = ed + k * e, edd + k * ed
    lhs = rdot + k * r + beta * np.arctan(e / C3_SETTINGS.switching_width)
    idx = np.arange(round(C3_SKIP_S / dt), len(e), max(1, round(0.01 / dt)))
    omega = leader_part_of_e_ddot(run.t[1:-1][idx], run.z[1:-1][idx], terms)
    scale = np.abs(rdot[idx]) + np.abs(k * r[idx]) + np.abs(omega) + 1e-3
    assert np.abs(omega).max() > 0.05  # the leader's motion matters: the check has teeth
    return float(np.max(np.abs(lhs[idx] - omega) / scale)), run


@pytest.mark.parametrize("terms", list(LeaderTerms))
def test_c3_closed_loop_4_31_converges_with_the_sample_period(terms) -> None:
    """ṙ + Kr + β1 atan(e) = Ω up to the zero-order hold and the backward-difference leader
    velocity, both O(δT): small at δT = 1 ms and halving with δT — Ω the leader terms the
    law leaves: all but the leader at rest for (4.30), the leader's accelerations with
    ``leader_terms = estimated``."""
    coarse, _ = c3_residual(2e-3, terms)
    fine, run = c3_residual(1e-3, terms)
    assert fine < 5e-3, f"(4.31) worst relative residual {fine:.3g} at δT = 1 ms"
    assert 1.5 < coarse / fine < 2.7, f"residual {coarse:.3g} → {fine:.3g}: not O(δT)"
    # the tracker's leader-velocity estimate is the truth up to O(δT)
    t = run.t[:-1]
    est = np.array([o.info["leader_speed_est_mps"] for o in run.outputs])
    mask = t > C3_SKIP_S
    np.testing.assert_allclose(est[mask], leader_speed(t[mask])[0], rtol=0, atol=2e-3)


# --------------------------------------------------------------------------------------
# Singularities: l → 0, V_k → 0


CONTROLLERS: dict[str, Callable[[], object]] = {
    "C1": FeedbackLinearizationController,
    "C2": SlidingModeController,
    "C3": RobustController,
}


def _step(name: str, own: VehicleState, leader: VehicleState):
    ctrl = CONTROLLERS[name]()
    memory = ctrl.reset()
    lead_in = leader if name != "C3" else leader.pose()
    if name == "C3":  # give the tracker a previous sample so its velocity is live
        prev = Pose(leader.t_s - 0.1, leader.north_m - 1.75, leader.east_m, 0.0, leader.heading_rad)
        memory = ctrl.step(leader.t_s - 0.1, own, prev, SETPOINT, memory).memory
    return ctrl.step(leader.t_s, own, lead_in, SETPOINT, memory)


LEADER = VehicleState(1.0, 0.0, 0.0, 1000.0, math.pi / 3, 17.5, 0.05, 0.0, 0.3, 0.01)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
@pytest.mark.parametrize(
    ("where", "speed", "expected"),
    [
        ("on_leader", 20.0, {Event.RANGE_GUARD}),
        ("slot", 0.0, {Event.SPEED_GUARD}),
        ("on_leader", 0.0, {Event.RANGE_GUARD, Event.SPEED_GUARD}),
        ("slot", -0.0, {Event.SPEED_GUARD}),
        ("slot", 20.0, set()),
    ],
)
def test_guards_at_zero_range_and_zero_speed(name, where, speed, expected) -> None:
    if where == "on_leader":  # l = 0 exactly
        n, e = LEADER.north_m, LEADER.east_m
    else:
        a = LEADER.heading_rad + SETPOINT.bearing_rad
        n, e = 100.0 * math.cos(a) + 3.0, 100.0 * math.sin(a) - 4.0
    own = VehicleState(1.0, n, e, 1000.0, 0.2, speed, 0.0)
    out = _step(name, own, LEADER)
    assert math.isfinite(out.output.speed_rate_mps2)
    assert math.isfinite(out.output.turn_rate_rad_s)
    assert set(out.events) == expected
    assert Event.NONFINITE_OUTPUT not in out.events


# --------------------------------------------------------------------------------------
# C3's own-heading feedback at its equilibrium (docs/flight.md, "C3 on real ArduPlane")


@pytest.mark.parametrize(("k1", "k2"), [(1.5, 1.0), (1.2, 0.6), (0.5, 2.0)])
@pytest.mark.parametrize("bearing", [5 * math.pi / 4, 1.1 * math.pi, 1.4 * math.pi])
def test_c3_heading_feedback_gain_at_its_equilibrium(k1, k2, bearing) -> None:
    """At C3's equilibrium (leader straight, follower parallel at its speed, u_k = 0: the
    slot offset by the leader terms (4.30) leaves uncancelled), ∂ω_k/∂ψ_k of (4.30) is
    −2(k1 sin²γ + k2 cos²γ) + (2V/l) cos³γ: the damping −2Kė feeds the follower's own
    heading back (the q·V_k² term adds the second part).  Checked against a central
    difference of step() in the follower's heading."""
    from scipy.optimize import fsolve

    sp = FormationSetpoint(100.0, bearing)
    ctrl = RobustController(RobustSettings(k1=k1, k2=k2, beta1=4.0, beta2=4.0,
                                           switching_width=2.5))  # fmt: skip
    v, psi_j = 20.0, 0.3
    mem = ctrl.reset()
    for i in range(6):  # the α-β tracker converges exactly on a constant-velocity leader
        t = 0.1 * i
        mem = ctrl.step(
            t, VehicleState(t, -80.0, -60.0, 100.0, psi_j, v, 0.0),
            Pose(t, v * t * math.cos(psi_j), v * t * math.sin(psi_j), 100.0, psi_j), sp, mem,
        ).memory  # fmt: skip
    lead = Pose(0.5, v * 0.5 * math.cos(psi_j), v * 0.5 * math.sin(psi_j), 100.0, psi_j)

    def u_at(n, e, psi):
        own = VehicleState(lead.t_s, n, e, 100.0, psi, v, 0.0)
        return np.array(ctrl.step(lead.t_s, own, lead, sp, mem).output.as_tuple())

    slot = (lead.north_m + 100.0 * math.cos(psi_j + bearing),
            lead.east_m + 100.0 * math.sin(psi_j + bearing))  # fmt: skip
    (n_eq, e_eq), _, ok, msg = fsolve(
        lambda x: u_at(x[0], x[1], psi_j), slot, full_output=True, xtol=1e-13
    )
    assert ok == 1, msg
    assert np.abs(u_at(n_eq, e_eq, psi_j)).max() < 1e-9
    assert 1e-3 < math.hypot(n_eq - slot[0], e_eq - slot[1]) < 5.0  # C3's offset, bounded
    h = 1e-5
    got = (u_at(n_eq, e_eq, psi_j + h)[1] - u_at(n_eq, e_eq, psi_j - h)[1]) / (2 * h)
    dn, de = lead.north_m - n_eq, lead.east_m - e_eq
    l = math.hypot(dn, de)
    gamma = math.atan2(-de, -dn) - psi_j  # γ = ψ_j + η − ψ_k, ψ_k = ψ_j: η
    sg, cg = math.sin(gamma), math.cos(gamma)
    expected = -2.0 * (k1 * sg * sg + k2 * cg * cg) + 2.0 * v / l * cg**3
    assert got == pytest.approx(expected, rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("terms", list(LeaderTerms))
@pytest.mark.parametrize("bearing", [5 * math.pi / 4, 1.1 * math.pi, 0.6 * math.pi])
def test_c3_leader_terms_put_the_straight_flight_equilibrium_on_the_slot(terms, bearing) -> None:
    """Leader straight at constant speed, the follower in its slot, parallel, at the
    leader's speed, the tracker converged: F̈ = 0, so (4.30)'s uncancelled leader terms
    leave a nonzero command there (its equilibrium is off the slot) while S at the
    tracker's (V̂_j, ω̂_j) cancels exactly what the kinematics have: u = 0."""
    sp = FormationSetpoint(100.0, bearing)
    ctrl = RobustController(RobustSettings(k1=1.2, k2=0.6, beta1=4.0, beta2=4.0,
                                           switching_width=2.5, leader_terms=terms))  # fmt: skip
    v, psi_j = 20.0, 0.3
    mem, out = ctrl.reset(), None
    for i in range(6):  # the α-β tracker converges exactly on a constant-velocity leader
        t = 0.1 * i
        ln, le = v * t * math.cos(psi_j), v * t * math.sin(psi_j)
        a = psi_j + bearing
        own = VehicleState(t, ln + 100 * math.cos(a), le + 100 * math.sin(a), 100.0, psi_j, v, 0.0)
        out = ctrl.step(t, own, Pose(t, ln, le, 100.0, psi_j), sp, mem)
        mem = out.memory
    assert out.info["e1"] == pytest.approx(0.0, abs=1e-9)
    assert out.info["e2_dot"] == pytest.approx(0.0, abs=1e-9)
    u = np.array(out.output.as_tuple())
    if terms is LeaderTerms.NONE:
        assert np.abs(u).max() > 1e-2  # the V_k² term alone: (4.30)'s offset
    else:
        assert np.abs(u).max() < 1e-9
