"""Exact discrete unicycle and tracking-error models for the Chapter 6 MPC (6.11).

Frame: the thesis' (x, y, θ) are this project's (north_m, east_m, heading_rad); with x
north, y east and θ measured from north towards east, (6.1) reads ẋ = v cos θ,
ẏ = v sin θ, θ̇ = ω exactly as printed, so every formula of Chapter 6 applies unchanged.

Discretization: inputs are held over each sampling period δT (zero-order hold, which is
what the robot receives) and (6.1) is integrated *exactly* over the period: the robot
moves on a circular arc,

    Δ(body frame) = v δT [S(a), C(a)],  a = ω δT,  S(a) = sin a / a,  C(a) = (1 − cos a)/a,

so the prediction model has no discretization error at all (Euler would be off by
O(v ω δT²) = 0.8 m per step at |v| = 4, |ω| = 0.8, δT = 0.5).  The error step is the
exact map z_e(k) → z_e(k+1) of (6.3) under that motion of both robots, smooth in (v, ω)
(S, C and their derivatives use Taylor series near a = 0), with analytic Jacobians.
"""

from __future__ import annotations

import math

_SERIES_LIMIT = 0.02  # |a| below which S, C and their derivatives use Taylor series


def arc_terms2(a: float) -> tuple[float, float]:
    """(S''(a), C''(a)), the second derivatives of :func:`arc_terms`' S and C."""
    if abs(a) < _SERIES_LIMIT:
        a2 = a * a
        return (
            -1.0 / 3.0 + a2 / 10.0 - a2 * a2 / 168.0 + a2 * a2 * a2 / 6480.0,
            a * (-0.25 + a2 / 36.0 - a2 * a2 / 960.0 + a2 * a2 * a2 / 67200.0),
        )
    sa, ca = math.sin(a), math.cos(a)
    a2 = a * a
    a3 = a2 * a
    return -sa / a - 2.0 * ca / a2 + 2.0 * sa / a3, ca / a - 2.0 * sa / a2 + 2.0 * (1.0 - ca) / a3


def arc_terms(a: float) -> tuple[float, float, float, float]:
    """(S(a), C(a), S'(a), C'(a)) with S = sin a / a, C = (1 − cos a)/a."""
    if abs(a) < _SERIES_LIMIT:
        a2 = a * a
        s = 1.0 - a2 / 6.0 + a2 * a2 / 120.0 - a2 * a2 * a2 / 5040.0
        c = a * (0.5 - a2 / 24.0 + a2 * a2 / 720.0 - a2 * a2 * a2 / 40320.0)
        ds = a * (-1.0 / 3.0 + a2 / 30.0 - a2 * a2 / 840.0 + a2 * a2 * a2 / 45360.0)
        dc = 0.5 - a2 / 8.0 + a2 * a2 / 144.0 - a2 * a2 * a2 / 5760.0
        return s, c, ds, dc
    sa, ca = math.sin(a), math.cos(a)
    a2 = a * a
    return sa / a, (1.0 - ca) / a, (a * ca - sa) / a2, (a * sa - 1.0 + ca) / a2


def unicycle_step(
    north_m: float, east_m: float, heading_rad: float, v_mps: float, w_rad_s: float, dt_s: float
) -> tuple[float, float, float]:
    """Exact ZOH step of (6.1): the pose after ``dt_s`` at constant (v, ω) (heading unwrapped)."""
    a = w_rad_s * dt_s
    s, c, _, _ = arc_terms(a)
    ch, sh = math.cos(heading_rad), math.sin(heading_rad)
    fx, fy = v_mps * dt_s * s, v_mps * dt_s * c
    return north_m + ch * fx - sh * fy, east_m + sh * fx + ch * fy, heading_rad + a


def reference_increment(
    v_mps: float, w_rad_s: float, forward_m: float, right_m: float, dt_s: float
) -> tuple[float, float, float]:
    """Motion over one ZOH step of a point rigidly attached to a unicycle at (forward_m,
    right_m) of its body frame (the virtual reference robot (7.1) for an offset set point),
    expressed in that point's frame at the start of the step: (Δforward, Δright, Δθ).

    For a zero offset this is the unicycle's own arc v δT [S, C]."""
    a = w_rad_s * dt_s
    s, c, _, _ = arc_terms(a)
    ca, sa = math.cos(a), math.sin(a)
    dx = v_mps * dt_s * s + (ca - 1.0) * forward_m - sa * right_m
    dy = v_mps * dt_s * c + sa * forward_m + (ca - 1.0) * right_m
    return dx, dy, a


def error_step(
    z: tuple[float, float, float],
    v_mps: float,
    w_rad_s: float,
    ref_inc: tuple[float, float, float],
    dt_s: float,
) -> tuple[float, float, float]:
    """z_e(k+1) from z_e(k) = (x_e, y_e, θ_e) of (6.3): the exact discrete error model
    (6.11) of (6.4) with ZOH inputs.  θ_e is not wrapped (smooth over the horizon)."""
    xe, ye, te = z
    dxr, dyr, dtr = ref_inc
    a = w_rad_s * dt_s
    s, c, _, _ = arc_terms(a)
    ct, st = math.cos(te), math.sin(te)
    wx = xe + ct * dxr - st * dyr - v_mps * dt_s * s
    wy = ye + st * dxr + ct * dyr - v_mps * dt_s * c
    ca, sa = math.cos(a), math.sin(a)
    return ca * wx + sa * wy, -sa * wx + ca * wy, te + dtr - a


def error_step_jac(
    z: tuple[float, float, float],
    v_mps: float,
    w_rad_s: float,
    ref_inc: tuple[float, float, float],
    dt_s: float,
) -> tuple[tuple[float, float, float], tuple[float, ...], tuple[float, ...]]:
    """``error_step`` with its Jacobians: (z⁺, A = ∂z⁺/∂z row-major 3×3, B = ∂z⁺/∂u 3×2)."""
    xe, ye, te = z
    dxr, dyr, dtr = ref_inc
    t = dt_s
    a = w_rad_s * t
    s, c, ds, dc = arc_terms(a)
    ct, st = math.cos(te), math.sin(te)
    drx = ct * dxr - st * dyr
    dry = st * dxr + ct * dyr
    wx = xe + drx - v_mps * t * s
    wy = ye + dry - v_mps * t * c
    ca, sa = math.cos(a), math.sin(a)
    xn = ca * wx + sa * wy
    yn = -sa * wx + ca * wy
    # ∂/∂θ_e of Rot(θ_e)·d_r is (−d_ry, d_rx), then rotated by Rot(−a)
    a13 = -ca * dry + sa * drx
    a23 = sa * dry + ca * drx
    A = (ca, sa, a13, -sa, ca, a23, 0.0, 0.0, 1.0)
    b11 = -t * (ca * s + sa * c)
    b21 = -t * (-sa * s + ca * c)
    vt2 = v_mps * t * t
    b12 = t * yn - vt2 * (ca * ds + sa * dc)
    b22 = -t * xn - vt2 * (-sa * ds + ca * dc)
    B = (b11, b12, b21, b22, 0.0, -t)
    return (xn, yn, te + dtr - a), A, B


def error_step_hess(
    z: tuple[float, float, float],
    v_mps: float,
    w_rad_s: float,
    ref_inc: tuple[float, float, float],
    dt_s: float,
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Second derivatives of ``error_step``'s x_e⁺ and y_e⁺ (θ_e⁺ is linear) with respect
    to (x_e, y_e, θ_e, v, ω): two symmetric 5×5 matrices, row-major."""
    xe, ye, te = z
    dxr, dyr, _ = ref_inc
    t = dt_s
    a = w_rad_s * t
    s, c, ds, dc = arc_terms(a)
    dds, ddc = arc_terms2(a)
    ct, st = math.cos(te), math.sin(te)
    drx = ct * dxr - st * dyr
    dry = st * dxr + ct * dyr
    wx = xe + drx - v_mps * t * s
    wy = ye + dry - v_mps * t * c
    ca, sa = math.cos(a), math.sin(a)

    def rot(px: float, py: float) -> tuple[float, float]:  # Rot(−a)
        return ca * px + sa * py, -sa * px + ca * py

    def drot(px: float, py: float) -> tuple[float, float]:  # d Rot(−a) / da
        return -sa * px + ca * py, -ca * px - sa * py

    xn, yn = rot(wx, wy)
    # w's partial derivatives (x_e, y_e enter linearly with unit coefficient)
    wt = (-dry, drx)
    wtt = (-drx, -dry)
    wv = (-t * s, -t * c)
    wa = (-v_mps * t * ds, -v_mps * t * dc)
    waa = (-v_mps * t * dds, -v_mps * t * ddc)
    wva = (-t * ds, -t * dc)
    # second derivatives in (x_e, y_e, θ_e, v, a)
    h_tt = rot(*wtt)
    h_ta = tuple(p + q for p, q in zip(drot(*wt), (0.0, 0.0), strict=True))
    h_va = tuple(p + q for p, q in zip(drot(*wv), rot(*wva), strict=True))
    d_wa = drot(*wa)
    r_waa = rot(*waa)
    h_aa = (-xn + 2.0 * d_wa[0] + r_waa[0], -yn + 2.0 * d_wa[1] + r_waa[1])
    h_xa = drot(1.0, 0.0)
    h_ya = drot(0.0, 1.0)
    out = []
    for m in range(2):
        hm = [0.0] * 25
        hm[2 * 5 + 2] = h_tt[m]
        hm[0 * 5 + 4] = hm[4 * 5 + 0] = h_xa[m] * t
        hm[1 * 5 + 4] = hm[4 * 5 + 1] = h_ya[m] * t
        hm[2 * 5 + 4] = hm[4 * 5 + 2] = h_ta[m] * t
        hm[3 * 5 + 4] = hm[4 * 5 + 3] = h_va[m] * t
        hm[4 * 5 + 4] = h_aa[m] * t * t
        out.append(tuple(hm))
    return out[0], out[1]


def error_step_all(
    z: tuple[float, float, float],
    v_mps: float,
    w_rad_s: float,
    ref_inc: tuple[float, float, float],
    dt_s: float,
) -> tuple[
    tuple[float, float, float],
    tuple[float, ...],
    tuple[float, ...],
    tuple[float, ...],
    tuple[float, ...],
]:
    """``error_step`` with A, B (as :func:`error_step_jac`) and the two 5×5 Hessians of
    :func:`error_step_hess`, fused (one evaluation of the arc terms): the SQP's hot path."""
    xe, ye, te = z
    dxr, dyr, dtr = ref_inc
    t = dt_s
    a = w_rad_s * t
    if abs(a) < _SERIES_LIMIT:
        a2 = a * a
        a4 = a2 * a2
        a6 = a4 * a2
        s = 1.0 - a2 / 6.0 + a4 / 120.0 - a6 / 5040.0
        c = a * (0.5 - a2 / 24.0 + a4 / 720.0 - a6 / 40320.0)
        ds = a * (-1.0 / 3.0 + a2 / 30.0 - a4 / 840.0 + a6 / 45360.0)
        dc = 0.5 - a2 / 8.0 + a4 / 144.0 - a6 / 5760.0
        dds = -1.0 / 3.0 + a2 / 10.0 - a4 / 168.0 + a6 / 6480.0
        ddc = a * (-0.25 + a2 / 36.0 - a4 / 960.0 + a6 / 67200.0)
        sa, ca = math.sin(a), math.cos(a)
    else:
        sa, ca = math.sin(a), math.cos(a)
        a2 = a * a
        a3 = a2 * a
        s, c = sa / a, (1.0 - ca) / a
        ds, dc = (a * ca - sa) / a2, (a * sa - 1.0 + ca) / a2
        dds = -sa / a - 2.0 * ca / a2 + 2.0 * sa / a3
        ddc = ca / a - 2.0 * sa / a2 + 2.0 * (1.0 - ca) / a3
    ct, st = math.cos(te), math.sin(te)
    drx = ct * dxr - st * dyr
    dry = st * dxr + ct * dyr
    vt = v_mps * t
    wx = xe + drx - vt * s
    wy = ye + dry - vt * c
    xn = ca * wx + sa * wy
    yn = -sa * wx + ca * wy
    a13 = -ca * dry + sa * drx
    a23 = sa * dry + ca * drx
    A = (ca, sa, a13, -sa, ca, a23, 0.0, 0.0, 1.0)
    b11 = -t * (ca * s + sa * c)
    b21 = -t * (-sa * s + ca * c)
    vt2 = vt * t
    b12 = t * yn - vt2 * (ca * ds + sa * dc)
    b22 = -t * xn - vt2 * (-sa * ds + ca * dc)
    B = (b11, b12, b21, b22, 0.0, -t)
    # second derivatives (see error_step_hess): Rot(−a) p = (ca p0 + sa p1, −sa p0 + ca p1),
    # d Rot(−a)/da p = (−sa p0 + ca p1, −ca p0 − sa p1)
    htt_x, htt_y = -(ca * drx + sa * dry), sa * drx - ca * dry
    hta_x, hta_y = (sa * dry + ca * drx) * t, (ca * dry - sa * drx) * t
    p0, p1 = -t * s, -t * c
    q0, q1 = -t * ds, -t * dc
    hva_x = (-sa * p0 + ca * p1 + ca * q0 + sa * q1) * t
    hva_y = (-ca * p0 - sa * p1 - sa * q0 + ca * q1) * t
    w0, w1 = -vt * ds, -vt * dc
    r0, r1 = -vt * dds, -vt * ddc
    t2 = t * t
    haa_x = (-xn + 2.0 * (-sa * w0 + ca * w1) + ca * r0 + sa * r1) * t2
    haa_y = (-yn + 2.0 * (-ca * w0 - sa * w1) - sa * r0 + ca * r1) * t2
    hxa_x, hxa_y = -sa * t, -ca * t
    hya_x, hya_y = ca * t, -sa * t
    # fmt: off
    hx = (0.0, 0.0, 0.0, 0.0, hxa_x,
          0.0, 0.0, 0.0, 0.0, hya_x,
          0.0, 0.0, htt_x, 0.0, hta_x,
          0.0, 0.0, 0.0, 0.0, hva_x,
          hxa_x, hya_x, hta_x, hva_x, haa_x)
    hy = (0.0, 0.0, 0.0, 0.0, hxa_y,
          0.0, 0.0, 0.0, 0.0, hya_y,
          0.0, 0.0, htt_y, 0.0, hta_y,
          0.0, 0.0, 0.0, 0.0, hva_y,
          hxa_y, hya_y, hta_y, hva_y, haa_y)
    # fmt: on
    return (xn, yn, te + dtr - a), A, B, hx, hy


_TWO_PI = 2.0 * math.pi


def polar_output(
    z: tuple[float, float, float], alpha_prev: float, phi_shift: float
) -> tuple[float, float, float]:
    """The polar coordinates (6.8) z_q = (l, φ, α) of the goal as seen in a tracking error
    z_e = (x_e, y_e, θ_e) (6.3): l = ‖(x_e, y_e)‖, α = atan2(y_e, x_e) (the bearing of the
    goal from the robot), φ = α − θ_e + ``phi_shift``.  α is lifted to the branch within π
    of ``alpha_prev`` (continuity along a predicted trajectory); ``phi_shift`` (a multiple
    of 2π) makes φ continuous likewise.  Equals (6.8) for the robot's pose in the goal frame:
    φ = atan2(−y, −x), α = φ − θ with θ = −θ_e."""
    xe, ye, te = z
    al = math.atan2(ye, xe)
    d = alpha_prev - al
    if d > math.pi or d < -math.pi:
        al += _TWO_PI * round(d / _TWO_PI)
    return math.hypot(xe, ye), al - te + phi_shift, al


def polar_output_derivs(
    z: tuple[float, float, float], alpha_prev: float, phi_shift: float, min_range_m: float
) -> tuple[tuple[float, float, float], tuple[float, ...], tuple[float, float, float]]:
    """:func:`polar_output` with its Jacobian J = ∂(l, φ, α)/∂z_e (row-major 3×3) and the
    x_e-y_e blocks of the Hessians, (∂²l: h_xx, h_xy, h_yy) and (∂²α = ∂²φ: g_xx, g_xy, g_yy)
    packed as (l_xx, l_xy, l_yy) / (a_xx, a_xy, a_yy) in the second and third returns.

    l is floored at ``min_range_m`` in the derivatives ((6.9) is undefined at l = 0)."""
    xe, ye, _ = z
    y = polar_output(z, alpha_prev, phi_shift)
    l2 = max(xe * xe + ye * ye, min_range_m * min_range_m)
    ln = math.sqrt(l2)
    il, il2 = 1.0 / ln, 1.0 / l2
    il3, il4 = il * il2, il2 * il2
    jac = (xe * il, ye * il, 0.0, -ye * il2, xe * il2, -1.0, -ye * il2, xe * il2, 0.0)
    hl = (ye * ye * il3, -xe * ye * il3, xe * xe * il3)
    ha = (2.0 * xe * ye * il4, (ye * ye - xe * xe) * il4, -2.0 * xe * ye * il4)
    return y, jac, (*hl, *ha)
