"""Independent numerical verification of the reconstructed Chapter 4 equations (§4.2.2-4.3.3).

The reference is built here from the exact kinematics only — leader j and follower k are
unicycles ẋ = V cos ψ, ẏ = V sin ψ, ψ̇ = ω with V(s), ω(s) smooth (quadratic/cubic) in
time — and F(t) = [l, η](t) is differentiated numerically (Richardson-extrapolated central
differences).  None of the implementation's functions is used to build the reference;
they are only the things under test:

* (4.9)          Ḟ = [V_k cos γ - V_j cos η, (V_j sin η - V_k sin γ)/l - ω_j]
* (4.12)-(4.14)  ë = g(·)[V̇_k, ω_k] + F̈^d - S,  with (4.13) for S, det g = V_k / l
* (4.21)         ë = F̈^d + T + g(·)u_k, T = -[∂g1/∂γ η̇ + ∂g1/∂l l̇]V_k + f1 ϖ_j + f2 ϖ̇_j
* (4.29)/(4.30)  the V_k² part of ë is -[sin²γ/l, 2 cos γ sin γ/l²] V_k²
* (4.7)-(4.10)   l, η, γ and the wrapped bearing error

The random states are drawn from a seeded RNG (reproducible); the follower's ω̇_k, V̈_k and
the leader's V̈_j, ω̈_j are drawn too, so that a formula that wrongly depended on them
(e.g. the misreading u_k = [V_k, ω̇_k] of the extraction) would fail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from uavform import geometry
from uavform.controllers._formation import (
    Guards,
    g_matrix,
    g_solve,
    measure,
    s_terms,
    sliding_terms,
    vk_squared_term,
)
from uavform.kinematics import formation_rates
from uavform.types import FormationSetpoint, Pose, VehicleState

N_STATES = 300
SEED = 20070512
FD_STEP_FRACTION = 0.01
# FD noise measured at ~1e-9 relative; any algebraic slip in a formula is O(1) relative.
RTOL = 1e-6

_GL_X, _GL_W = np.polynomial.legendre.leggauss(10)


# --------------------------------------------------------------------------------------
# Reference: exact unicycle kinematics about t0 = 0, vectorised over N states.


@dataclass(frozen=True)
class Motion:
    """A unicycle's motion near s = 0 (arrays of shape (N,)):

    ψ(s) = ψ0 + ω s + ω̇ s²/2 + ω̈ s³/6,   V(s) = V + V̇ s + V̈ s²/2,
    position(s) = position(0) + ∫_0^s V [cos ψ, sin ψ] (10-point Gauss-Legendre: exact to
    rounding for the |s| ≤ 0.01 s used here).  Positions are kept relative to the leader's
    start (precision).
    """

    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    v: np.ndarray
    v_dot: np.ndarray
    v_ddot: np.ndarray
    w: np.ndarray
    w_dot: np.ndarray
    w_ddot: np.ndarray

    def l_scale(self, other: Motion) -> np.ndarray:
        return np.hypot(self.x - other.x, self.y - other.y)

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        return self.psi + self.w * s + self.w_dot * s**2 / 2 + self.w_ddot * s**3 / 6

    def speed(self, s: np.ndarray | float) -> np.ndarray:
        return self.v + self.v_dot * s + self.v_ddot * s**2 / 2

    def displacement(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """∫_0^τ V(s)[cos ψ(s), sin ψ(s)] ds, τ of shape (N,) (may be negative)."""
        s = (_GL_X[:, None] + 1.0) / 2.0 * tau  # (nodes, N) on [0, τ]
        ps, vs = self.heading(s), self.speed(s)
        wgt = _GL_W[:, None] * (tau / 2.0)
        return (wgt * vs * np.cos(ps)).sum(axis=0), (wgt * vs * np.sin(ps)).sum(axis=0)


def formation_at(leader: Motion, follower: Motion, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """F(τ) = [l, η] from the two positions: l = |a_j - a_k| (4.7),
    η = π + atan2(y_j - y_k, x_j - x_k) - ψ_j (4.8), unwrapped about η(0)."""
    djx, djy = leader.displacement(tau)
    dkx, dky = follower.displacement(tau)
    dx = (leader.x - follower.x) + (djx - dkx)  # x_j - x_k
    dy = (leader.y - follower.y) + (djy - dky)
    l = np.hypot(dx, dy)
    eta = math.pi + np.arctan2(dy, dx) - leader.heading(tau)
    eta0 = math.pi + np.arctan2(leader.y - follower.y, leader.x - follower.x) - leader.psi
    return l, eta0 + np.angle(np.exp(1j * (eta - eta0)))


def fd_step(leader: Motion, follower: Motion) -> np.ndarray:
    """A step of FD_STEP_FRACTION of the time scale of F (l over the speeds, and 1 s for
    the turn rates and accelerations): truncation and rounding errors then both stay
    ~1e-8 relative to the terms of F̈, whatever l and the speeds are."""
    speeds = np.abs(leader.v) + np.abs(follower.v) + 1.0
    return FD_STEP_FRACTION * np.minimum(1.0, follower.l_scale(leader) / speeds)


def fd_rates(
    leader: Motion, follower: Motion, h: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(Ḟ, F̈) at τ = 0 by Richardson-extrapolated central differences; arrays (2, N)."""
    if h is None:
        h = fd_step(leader, follower)
    return richardson(lambda tau: np.array(formation_at(leader, follower, tau)), h)


def richardson(f, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives of f at 0: central differences with steps h and h/2,
    Richardson-extrapolated (error O(h⁴))."""
    v = {k: f(k * h) for k in (-1.0, -0.5, 0.0, 0.5, 1.0)}
    d1_h = (v[1.0] - v[-1.0]) / (2 * h)
    d1_h2 = (v[0.5] - v[-0.5]) / h
    d2_h = (v[1.0] - 2 * v[0.0] + v[-1.0]) / h**2
    d2_h2 = (v[0.5] - 2 * v[0.0] + v[-0.5]) / (h / 2) ** 2
    return (4 * d1_h2 - d1_h) / 3, (4 * d2_h2 - d2_h) / 3


@dataclass(frozen=True)
class States:
    """N random leader/follower pairs with the true l, η, γ at s = 0."""

    leader: Motion
    follower: Motion
    l: np.ndarray
    eta: np.ndarray
    gamma: np.ndarray

    def __len__(self) -> int:
        return len(self.l)

    def args(self, i: int) -> dict[str, float]:
        """Scalars of state i in the implementation's argument names."""
        j, k = self.leader, self.follower
        return {
            "l": float(self.l[i]),
            "eta": float(self.eta[i]),
            "gamma": float(self.gamma[i]),
            "v": float(k.v[i]),
            "vj": float(j.v[i]),
            "wj": float(j.w[i]),
            "vj_dot": float(j.v_dot[i]),
            "wj_dot": float(j.w_dot[i]),
        }


def random_states(n: int = N_STATES, seed: int = SEED) -> States:
    rng = np.random.default_rng(seed)

    def u(lo: float, hi: float) -> np.ndarray:
        return rng.uniform(lo, hi, n)

    l = u(5.0, 300.0)
    eta = u(0.0, 2 * math.pi)  # the whole circle, not only abreast/behind
    psi_j = u(-math.pi, math.pi)
    vk = u(1.0, 40.0) * rng.choice([-1.0, 1.0], n)  # |V_k| ≥ 1; reversing UGVs too
    leader = Motion(
        x=np.zeros(n),
        y=np.zeros(n),
        psi=psi_j,
        v=u(-40.0, 40.0),
        v_dot=u(-5.0, 5.0),
        v_ddot=u(-2.0, 2.0),
        w=u(-1.0, 1.0),
        w_dot=u(-1.0, 1.0),
        w_ddot=u(-1.0, 1.0),
    )
    follower = Motion(
        x=l * np.cos(psi_j + eta),  # the follower sits at leader + l·[cos, sin](ψ_j + η)
        y=l * np.sin(psi_j + eta),
        psi=u(-math.pi, math.pi),
        v=vk,
        v_dot=u(-5.0, 5.0),
        v_ddot=u(-2.0, 2.0),
        w=u(-1.0, 1.0),
        w_dot=u(-1.0, 1.0),
        w_ddot=u(-1.0, 1.0),
    )
    gamma = np.angle(np.exp(1j * (psi_j + eta - follower.psi)))
    return States(leader, follower, l, eta, gamma)


def at_rest(m: Motion) -> Motion:
    z = np.zeros_like(m.v)
    return replace(m, v=z, v_dot=z, v_ddot=z, w=z, w_dot=z, w_ddot=z)


@pytest.fixture(scope="module")
def states() -> States:
    return random_states()


@pytest.fixture(scope="module")
def fd(states: States) -> tuple[np.ndarray, np.ndarray]:
    return fd_rates(states.leader, states.follower)


def _close(actual: np.ndarray, expected: np.ndarray, scale: np.ndarray, what: str) -> None:
    err = np.abs(np.asarray(actual) - np.asarray(expected))
    bound = RTOL * (1.0 + np.abs(scale))
    bad = np.argwhere(err > bound)
    if bad.size:
        i = tuple(bad[0])
        got, want = np.asarray(actual)[i], np.asarray(expected)[i]
        pytest.fail(f"{what}: {len(bad)} mismatches; first at {i}: {got!r} != {want!r}")


# --------------------------------------------------------------------------------------
# The reference itself


def test_reference_reproduces_its_own_kinematics(states: States) -> None:
    """Sanity of the reference: FD of the integrated positions gives back V[cos ψ, sin ψ]
    and FD of the heading gives back ω (otherwise every check below would be void)."""
    m, h = states.follower, fd_step(states.leader, states.follower)
    vel, acc = richardson(lambda tau: np.array(m.displacement(tau)), h)
    c, s = np.cos(m.psi), np.sin(m.psi)
    np.testing.assert_allclose(vel, [m.v * c, m.v * s], rtol=0, atol=1e-8)
    # ẍ = V̇ cos ψ - V ω sin ψ, ÿ = V̇ sin ψ + V ω cos ψ
    acc_exact = [m.v_dot * c - m.v * m.w * s, m.v_dot * s + m.v * m.w * c]
    np.testing.assert_allclose(acc, acc_exact, rtol=0, atol=1e-6)
    w, w_dot = richardson(m.heading, h)
    np.testing.assert_allclose(w, m.w, rtol=0, atol=1e-10)
    np.testing.assert_allclose(w_dot, m.w_dot, rtol=0, atol=1e-8)
    l0, eta0 = formation_at(states.leader, states.follower, 0.0 * h)
    np.testing.assert_allclose(l0, states.l, rtol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (eta0 - states.eta))), 0.0, atol=1e-12)


# --------------------------------------------------------------------------------------
# 1. (4.9)


def test_formation_rate_4_9(states: States, fd: tuple[np.ndarray, np.ndarray]) -> None:
    fdot, _ = fd
    got = np.array([formation_rates(**_rate_args(states, i)) for i in range(len(states))]).T
    got_geo = np.array(
        [
            geometry.formation_rate(
                states.l[i],
                states.eta[i],
                states.gamma[i],
                states.follower.v[i],
                states.leader.v[i],
                states.leader.w[i],
            )
            for i in range(len(states))
        ]
    ).T
    scale = np.abs(states.follower.v) + np.abs(states.leader.v) + np.abs(states.leader.w)
    for row, name in ((0, "l̇"), (1, "η̇")):
        s = scale if row == 0 else scale / states.l + np.abs(states.leader.w)
        _close(got[row], fdot[row], s, f"(4.9) {name} formation_rates")
        _close(got_geo[row], fdot[row], s, f"(4.9) {name} geometry.formation_rate")


def _rate_args(states: States, i: int) -> dict[str, float]:
    a = states.args(i)
    return {k: a[k] for k in ("l", "eta", "gamma", "v", "vj", "wj")}


# --------------------------------------------------------------------------------------
# 2. (4.12)-(4.14): ë = g(·)[V̇_k, ω_k] + F̈^d - S   (F^d constant: ë = -F̈)


def _scale2(states: States) -> np.ndarray:
    """Magnitude of the terms of ë, row-wise (2, N): what the tolerance is relative to."""
    vk, vj, l = np.abs(states.follower.v), np.abs(states.leader.v), states.l
    q = (vk + vj) ** 2 / l + np.abs(states.leader.v_dot) + vj * np.abs(states.leader.w)
    u = np.abs(states.follower.v_dot) + vk * np.abs(states.follower.w)
    return np.array([q + u, q / l + u / l + np.abs(states.leader.w_dot)])


def _g_times_u(states: States, i: int) -> np.ndarray:
    (a, b), (c, d) = g_matrix(states.l[i], states.gamma[i], states.follower.v[i])
    u1, u2 = states.follower.v_dot[i], states.follower.w[i]  # u_k = [V̇_k, ω_k]
    return np.array([a * u1 + b * u2, c * u1 + d * u2])


def test_error_dynamics_4_12_to_4_14(states: States, fd: tuple[np.ndarray, np.ndarray]) -> None:
    _, fddot = fd
    e_ddot = -fddot
    model = np.array(
        [_g_times_u(states, i) - np.array(s_terms(**states.args(i))) for i in range(len(states))]
    ).T
    scale = _scale2(states)
    _close(model[0], e_ddot[0], scale[0], "(4.12) ë1 = g u - s1")
    _close(model[1], e_ddot[1], scale[1], "(4.12) ë2 = g u - s2")


def _named_rates(states: States, i: int) -> dict[str, float]:
    """Ḟ = (l̇, η̇) of state i as sliding_terms takes them ((4.9), checked above)."""
    ldot, etadot = formation_rates(**_rate_args(states, i))
    return {"ldot": ldot, "etadot": etadot}


def _s_terms_as_printed(l, eta, gamma, v, vj, wj, vj_dot, wj_dot):
    """(4.13) term by term as the thesis prints it (s_terms computes it factored)."""
    sg, se, ce = math.sin(gamma), math.sin(eta), math.cos(eta)
    s1 = (
        v * v * sg * sg / l
        + vj * vj * se * se / l
        - vj_dot * ce
        - vj * se * wj
        - 2.0 * vj * v * sg * se / l
    )
    s2 = (
        -2.0 * vj * v * math.sin(gamma + eta) / l**2
        + vj * vj * math.sin(2.0 * eta) / l**2
        + v * v * math.sin(2.0 * gamma) / l**2
        + vj_dot * se / l
        - vj * wj * ce / l
        - wj_dot
    )
    return s1, s2


def test_s_terms_factored_form_is_the_printed_4_13(states: States) -> None:
    """The factored S (d = V_k sin γ − V_j sin η, l̇) equals the thesis' printed (4.13) to
    rounding, relative to the size of the printed form's terms."""
    got = np.array([s_terms(**states.args(i)) for i in range(len(states))]).T
    printed = np.array([_s_terms_as_printed(**states.args(i)) for i in range(len(states))]).T
    scale = _scale2(states)
    for row in range(2):
        assert np.all(np.abs(got[row] - printed[row]) <= 1e-12 * scale[row]), f"s{row + 1}"
    assert (np.abs(printed) > 1e-9 * scale).mean() > 0.5  # not comparing zeros


def test_new_input_is_speed_rate_and_turn_rate(states: States) -> None:
    """ë is affine in (V̇_k, ω_k) with coefficient columns g(·)[:, 0], g(·)[:, 1], and does
    not depend on ω̇_k at all: the dynamic extension's input is [V̇_k, ω_k] (a dot on V)."""
    base = fd_rates(states.leader, states.follower)[1]
    dv, dw = 0.7, 0.3
    col_v = (fd_rates(states.leader, _bump(states.follower, v_dot=dv))[1] - base) / -dv
    col_w = (fd_rates(states.leader, _bump(states.follower, w=dw))[1] - base) / -dw
    d_wdot = fd_rates(states.leader, _bump(states.follower, w_dot=0.9))[1] - base
    g = np.array(
        [g_matrix(states.l[i], states.gamma[i], states.follower.v[i]) for i in range(len(states))]
    )
    scale = _scale2(states)
    for row in range(2):
        _close(col_v[row], g[:, row, 0], scale[row], f"∂ë{row + 1}/∂V̇_k = g[{row}, 0]")
        _close(col_w[row], g[:, row, 1], scale[row], f"∂ë{row + 1}/∂ω_k = g[{row}, 1]")
        _close(d_wdot[row], 0.0 * d_wdot[row], scale[row], f"ë{row + 1} independent of ω̇_k")
    assert np.all(np.abs(col_w) + np.abs(col_v) > 1e-3), "the input must act on ë"


def _bump(m: Motion, **delta: float) -> Motion:
    return replace(m, **{k: getattr(m, k) + d for k, d in delta.items()})


def test_g_solve_inverts_g_and_det(states: States) -> None:
    rng = np.random.default_rng(SEED + 1)
    for i in range(len(states)):
        l, gam, v = float(states.l[i]), float(states.gamma[i]), float(states.follower.v[i])
        g = np.array(g_matrix(l, gam, v))
        assert np.linalg.det(g) == pytest.approx(v / l, rel=1e-12, abs=1e-14)
        w = rng.uniform(-50.0, 50.0, 2)
        u = np.array(g_solve(l, gam, v, w[0], w[1]))
        np.testing.assert_allclose(g @ u, w, rtol=1e-11, atol=1e-11 * (1 + np.abs(w).max()))
        np.testing.assert_allclose(u, np.linalg.solve(g, w), rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------------------
# 3. (4.21): ë = F̈^d + T + g(·)u_k with T = sliding_terms (the g1, g2, g3, f1, f2 form)


def test_sliding_decomposition_4_21(states: States, fd: tuple[np.ndarray, np.ndarray]) -> None:
    _, fddot = fd
    t_terms = np.array(
        [sliding_terms(**states.args(i), **_named_rates(states, i)) for i in range(len(states))]
    ).T
    s = np.array([s_terms(**states.args(i)) for i in range(len(states))]).T
    model = t_terms + np.array([_g_times_u(states, i) for i in range(len(states))]).T
    scale = _scale2(states)
    for row in range(2):
        _close(model[row], -fddot[row], scale[row], f"(4.21) ë{row + 1} = T + g u")
        _close(t_terms[row], -s[row], scale[row], f"(4.21) T{row + 1} = -s{row + 1}")


# --------------------------------------------------------------------------------------
# 4. The V_k² term of (4.29)/(4.30)


def test_vk_squared_term_leader_at_rest(states: States) -> None:
    """Leader at rest and V̇_k = ω_k = 0 (ω̇_k ≠ 0 allowed): ë = -[sin²γ/l, 2cγsγ/l²]V_k²,
    for two values of V_k with everything else fixed."""
    lead = at_rest(states.leader)
    q = np.array([vk_squared_term(states.l[i], states.gamma[i]) for i in range(len(states))]).T
    for factor in (1.0, 1.7):
        v = states.follower.v * factor
        fol = replace(states.follower, v=v, v_dot=0.0 * v, w=0.0 * v)
        e_ddot = -fd_rates(lead, fol)[1]
        scale = v**2 / states.l
        _close(e_ddot[0], -q[0] * v**2, scale, f"V_k² term row 1 (V_k × {factor})")
        _close(e_ddot[1], -q[1] * v**2, scale / states.l, f"V_k² term row 2 (V_k × {factor})")


def test_vk_squared_term_is_the_curvature_in_vk(states: States) -> None:
    """With a moving, accelerating leader and arbitrary u_k: ë is quadratic in V_k (g u is
    linear in V_k), and its second difference in V_k is -2·[sin²γ/l, 2cγsγ/l²]."""
    dv = 2.0
    e = [-fd_rates(states.leader, _bump(states.follower, v=k * dv))[1] for k in (-1, 0, 1)]
    curvature = (e[2] - 2 * e[1] + e[0]) / (2 * dv**2)
    q = np.array([vk_squared_term(states.l[i], states.gamma[i]) for i in range(len(states))]).T
    # the second difference divides FD noise of ë (~1e-8·scale) by dv²: compare to 1/l terms
    scale = _scale2(states)
    err = np.abs(curvature + q)
    assert np.all(err[0] <= 1e-6 * (1 + scale[0])), err[0].max()
    assert np.all(err[1] <= 1e-6 * (1 + scale[1])), err[1].max()
    assert np.abs(q).max() > 1e-3  # the check has teeth


# --------------------------------------------------------------------------------------
# 5. measure / geometry.relative: l, η, γ and the wrapped bearing error


def _direct_relative(
    nj: float, ej: float, psij: float, nk: float, ek: float, psik: float
) -> tuple[float, float, float]:
    """l, η, γ from the follower's offset in the leader's and in its own body frame."""
    dn, de = nk - nj, ek - ej  # leader → follower
    fwd_j, right_j = (
        dn * math.cos(psij) + de * math.sin(psij),
        -dn * math.sin(psij) + de * math.cos(psij),
    )
    fwd_k, right_k = (
        dn * math.cos(psik) + de * math.sin(psik),
        -dn * math.sin(psik) + de * math.cos(psik),
    )
    return (
        math.hypot(dn, de),
        math.atan2(right_j, fwd_j) % (2 * math.pi),
        math.atan2(right_k, fwd_k),  # γ: the leader→follower direction seen from ψ_k
    )


def _ang_diff(a: float, b: float) -> float:
    """|a - b| on the circle, in [0, π]."""
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


def test_measure_and_relative_against_direct_geometry() -> None:
    rng = np.random.default_rng(SEED + 2)
    guards = Guards()
    for _ in range(400):
        nj, ej, nk, ek = rng.uniform(-500, 500, 4)
        psij, psik = rng.uniform(-math.pi, math.pi, 2)
        vk = rng.uniform(1.0, 40.0) * rng.choice([-1.0, 1.0])
        sp = FormationSetpoint(rng.uniform(5, 300), rng.uniform(math.pi / 2, 1.5 * math.pi))
        l, eta, gam = _direct_relative(nj, ej, psij, nk, ek, psik)
        if l < guards.range_guard_m:
            continue
        lp, fp = Pose(0.0, nj, ej, 0.0, psij), Pose(0.0, nk, ek, 0.0, psik)
        rel = geometry.relative(lp, fp)
        own = VehicleState(0.0, nk, ek, 0.0, psik, vk, 0.0)
        ml, meta, mgam, mv, e1, e2, events = measure(own, lp, sp, guards)
        for got_l, got_eta, got_gam in (
            (rel.range_m, rel.bearing_rad, rel.gamma_rad),
            (ml, meta, mgam),
        ):
            assert got_l == pytest.approx(l, rel=1e-12)
            assert 0.0 <= got_eta < 2 * math.pi
            assert -math.pi < got_gam <= math.pi
            assert _ang_diff(got_eta, eta) < 1e-9
            assert _ang_diff(got_gam, gam) < 1e-9
        assert mv == vk and not events
        assert e1 == pytest.approx(sp.range_m - l, abs=1e-9)
        e2_direct = np.angle(np.exp(1j * (sp.bearing_rad - eta)))
        assert -math.pi < e2 <= math.pi
        assert _ang_diff(e2, e2_direct) < 1e-9
        fe = geometry.formation_error(sp, rel)
        assert fe[0] == pytest.approx(e1, abs=1e-9) and _ang_diff(fe[1], e2) < 1e-12


@pytest.mark.parametrize("eta_d", [5 * math.pi / 4, 3 * math.pi / 4, math.pi / 2, 1.5 * math.pi])
def test_bearing_error_is_continuous_across_the_seam(eta_d: float) -> None:
    """The follower crosses the leader's nose (η: 2π-δ → 0+δ, the [0, 2π) seam); e2 must
    move by 2δ, not jump by 2π, whenever the seam is not e2's own ±π cut (η = η^d ± π)."""
    sp = FormationSetpoint(100.0, eta_d)
    leader = Pose(0.0, 0.0, 0.0, 0.0, 0.3)
    values = []
    for eta in np.linspace(-0.05, 0.05, 11):
        a = leader.heading_rad + eta
        own = VehicleState(0.0, 80.0 * math.cos(a), 80.0 * math.sin(a), 0.0, 0.0, 20.0, 0.0)
        _, meta, _, _, _, e2, _ = measure(own, leader, sp, Guards())
        assert meta == pytest.approx(eta % (2 * math.pi), abs=1e-9)
        values.append(e2)
    steps = np.diff(values)
    np.testing.assert_allclose(steps, -0.01, atol=1e-9)
    assert values[0] == pytest.approx(float(np.angle(np.exp(1j * (eta_d + 0.05)))), abs=1e-9)
