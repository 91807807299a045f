"""The scalar formulas the batch kernel (:mod:`uavform.batch.kernel`) is built from, compiled
with numba: each one the arithmetic, in the same order, of the scalar function it names —
so the kernel rounds exactly as the scalar runner does."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True)
def wrap_pi(a):
    x = np.fmod(a + math.pi, TWO_PI)
    if x <= 0.0:
        x += TWO_PI
    return x - math.pi


@njit(cache=True)
def wrap_2pi(a):
    x = np.fmod(a, TWO_PI)
    if x < 0.0:
        x += TWO_PI
    return 0.0 if x >= TWO_PI else x


@njit(cache=True)
def clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@njit(cache=True)
def minmax(x, lo, hi):
    """min(max(x, lo), hi) as Python evaluates it (VehicleLimits.clamp)."""
    y = lo if lo > x else x
    return hi if hi < y else y


@njit(cache=True)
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


@njit(cache=True)
def polar(ln, le, lpsi, n, e, psi):
    """(l, η, γ) of (4.7)-(4.8) (uavform.kinematics.relative_polar)."""
    dn = ln - n
    de = le - e
    eta = wrap_2pi(math.pi + math.atan2(de, dn) - lpsi)
    gamma = wrap_pi(lpsi + eta - psi)
    return math.sqrt(dn * dn + de * de), eta, gamma


@njit(cache=True)
def arc(v, w, psi, dt):
    """uavform.kinematics.arc_displacement."""
    dpsi = w * dt
    if abs(dpsi) < 1e-9:
        return v * dt * math.cos(psi + 0.5 * dpsi), v * dt * math.sin(psi + 0.5 * dpsi)
    r = v / w
    return r * (math.sin(psi + dpsi) - math.sin(psi)), r * (math.cos(psi) - math.cos(psi + dpsi))


@njit(cache=True)
def g_solve(l, gamma, v, w1, w2):
    sg, cg = math.sin(gamma), math.cos(gamma)
    return -cg * w1 + l * sg * w2, (-sg * w1 - l * cg * w2) / v


@njit(cache=True)
def s_terms(l, eta, gamma, v, vj, wj, vj_dot, wj_dot):
    """S of (4.13) (uavform.controllers._formation.s_terms)."""
    sg = math.sin(gamma)
    se, ce = math.sin(eta), math.cos(eta)
    s1 = (
        v * v * sg * sg / l
        + vj * vj * se * se / l
        - vj_dot * ce
        - vj * se * wj
        - 2.0 * vj * v * sg * se / l
    )
    l2 = l * l
    s2 = (
        -2.0 * vj * v * math.sin(gamma + eta) / l2
        + vj * vj * math.sin(2.0 * eta) / l2
        + v * v * math.sin(2.0 * gamma) / l2
        + vj_dot * se / l
        - vj * wj * ce / l
        - wj_dot
    )
    return s1, s2


@njit(cache=True)
def sliding_terms(l, eta, gamma, v, vj, wj, vj_dot, wj_dot):
    """The leader- and V_k-dependent part of (4.21) (_formation.sliding_terms)."""
    sg, cg = math.sin(gamma), math.cos(gamma)
    se, ce = math.sin(eta), math.cos(eta)
    ldot = v * math.cos(gamma) - vj * math.cos(eta)
    etadot = (vj * math.sin(eta) - v * math.sin(gamma)) / l - wj
    d0, d1 = -sg, -cg / l
    l0, l1 = 0.0, sg / (l * l)
    g20, g21 = -ce, se / l
    gd0, gd1 = se * etadot, ce * etadot / l - se * ldot / (l * l)
    g30, g31 = 0.0, -1.0
    t0 = (
        -((d0 * etadot + l0 * ldot) * v)
        + (-gd0 * vj - d0 * v * wj)
        + (-g20 * vj_dot - g30 * wj_dot)
    )
    t1 = (
        -((d1 * etadot + l1 * ldot) * v)
        + (-gd1 * vj - d1 * v * wj)
        + (-g21 * vj_dot - g31 * wj_dot)
    )
    return t0, t1


@njit(cache=True)
def toward(x, target, step):
    if step <= 0.0:
        return target
    return x + min(max(target - x, -step), step)


@njit(cache=True)
def approach(x, rate, target, max_rate, max_accel, dt):
    """uavform.governor.approach: (x, ẋ, ẍ) after ``dt``."""
    d = target - x
    want = math.copysign(min(math.sqrt(2.0 * max_accel * abs(d)), max_rate), d)
    if abs(d) <= max_accel * dt * dt and abs(rate) <= max_accel * dt:
        return target, 0.0, -rate / dt
    acc = clip((want - rate) / dt, -max_accel, max_accel)
    rate1 = rate + acc * dt
    return x + 0.5 * (rate + rate1) * dt, rate1, acc


@njit(cache=True)
def py_mod(a, b):
    """Python's float ``a % b`` (the result takes b's sign)."""
    m = np.fmod(a, b)
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return m
