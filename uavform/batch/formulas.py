"""The scalar formulas the batch kernel (:mod:`uavform.batch.kernel`) is built from, compiled
with numba: the scalar functions themselves where numba takes them as written, otherwise
the arithmetic, in the same order, of the scalar function each names (wraps with
``np.fmod``: numba has no ``math.fmod``) — so the kernel rounds exactly as the scalar
runner does (tests/batch/test_formulas.py)."""

from __future__ import annotations

import math

import numpy as np

from uavform.batch._jit import jit
from uavform.controllers._formation import g_solve_sc as _g_solve_sc
from uavform.controllers._formation import s_terms_sc as _s_terms_sc
from uavform.controllers._formation import sliding_terms_sc as _sliding_terms_sc
from uavform.controllers._formation import vk_squared_term_sc as _vk_squared_term_sc
from uavform.kinematics import arc_displacement
from uavform.tecs import tecs_up_rate_mps2 as _tecs_up_rate_mps2

TWO_PI = 2.0 * math.pi

# the scalar functions themselves where numba compiles them as they are (plain float
# arithmetic and math calls): one source for both engines
arc = jit(arc_displacement)  # (4.2)
# (of sin γ, cos γ, sin η, cos η computed once, as the controllers' error_state does)
g_solve_sc = jit(_g_solve_sc)  # u = g⁻¹(·) w of (4.12)
s_terms_sc = jit(_s_terms_sc)  # S of (4.13)
sliding_terms_sc = jit(_sliding_terms_sc)  # T of (4.21)
vk_squared_term_sc = jit(_vk_squared_term_sc)  # the V_k² term of (4.30)
tecs_up_rate_mps2 = jit(_tecs_up_rate_mps2)  # the hold mapping's TECS up-rate clip


@jit
def wrap_pi(a):
    x = np.fmod(a + math.pi, TWO_PI)
    if x <= 0.0:
        x += TWO_PI
    return x - math.pi


@jit
def wrap_2pi(a):
    x = np.fmod(a, TWO_PI)
    if x < 0.0:
        x += TWO_PI
    return 0.0 if x >= TWO_PI else x


@jit
def clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@jit
def minmax(x, lo, hi):
    """min(max(x, lo), hi) as Python evaluates it (VehicleLimits.clamp)."""
    y = lo if lo > x else x
    return hi if hi < y else y


@jit
def switch(kind, x, width):
    if kind == 1:
        return math.atan(x / width)
    if kind == 2:
        return min(max(x / width, -1.0), 1.0)
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@jit
def polar(ln, le, lpsi, n, e, psi):
    """(l, η, γ) of (4.7)-(4.8) (uavform.kinematics.relative_polar)."""
    dn = ln - n
    de = le - e
    eta = wrap_2pi(math.pi + math.atan2(de, dn) - lpsi)
    gamma = wrap_pi(lpsi + eta - psi)
    return math.sqrt(dn * dn + de * de), eta, gamma


@jit
def toward(x, target, step):
    if step <= 0.0:
        return target
    return x + min(max(target - x, -step), step)


@jit
def approach(x, rate, target, max_rate, max_accel, dt):
    """uavform.governor.approach: (x, ẋ, ẍ) after ``dt``."""
    d = target - x
    want = math.copysign(min(math.sqrt(2.0 * max_accel * abs(d)), max_rate), d)
    if abs(d) <= max_accel * dt * dt and abs(rate) <= max_accel * dt:
        return target, 0.0, -rate / dt
    acc = clip((want - rate) / dt, -max_accel, max_accel)
    rate1 = rate + acc * dt
    return x + 0.5 * (rate + rate1) * dt, rate1, acc


@jit
def py_mod(a, b):
    """Python's float ``a % b`` (the result takes b's sign)."""
    m = np.fmod(a, b)
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return m


@jit
def step_position(n, e, psi, v_cmd, w_cmd, dv, dw, nodes, count):
    """HoldingStep.step's position integral ∫ V [cos ψ, sin ψ] ds by its quadrature nodes
    (w·h, s, a(s), b(s)): the vehicle's step and the dead-time predictor's (4.2)-(4.3)."""
    for q in range(count):
        wh, s, a, b = nodes[q, 0], nodes[q, 1], nodes[q, 2], nodes[q, 3]
        vs = wh * (v_cmd + dv * a)
        ps = psi + w_cmd * s + dw * b
        n += vs * math.cos(ps)
        e += vs * math.sin(ps)
    return n, e
