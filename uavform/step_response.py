"""Exact step responses of the holding-mode channels (4.3) with the non-idealities of real
autopilots — dead time, gain, rate limits, an altitude reference slewing at the climb/sink
limits — simulated piecewise in closed form on any time grid (the command a zero-order
hold, the dead time a continuous shift of its switch times).  What the identification
(:mod:`uavform.identification`) fits and what its plots draw.  Pure computation."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from uavform.tecs import tecs_up_rate_mps2


def _switches(t: np.ndarray, u: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Start times and values of the delayed zero-order-hold command u(t - d)."""
    change = np.flatnonzero(u[1:] != u[:-1]) + 1
    return np.concatenate(([t[0]], t[change] + d)), np.concatenate(([u[0]], u[change]))


def _fo_segment(z0: float, r: float, tau: float, up: float, down: float, s: np.ndarray):
    """z(s) of ż = clip((r - z)/τ, -down, up), z(0) = z0: a ramp, then the exponential."""
    e = r - z0
    sign, rate = (1.0, up) if e > 0.0 else (-1.0, down)
    if abs(e) <= tau * rate:
        return r - e * np.exp(-s / tau)
    t_r = (abs(e) - tau * rate) / rate  # the end of the ramp
    tail = r - sign * tau * rate * np.exp(-np.maximum(s - t_r, 0.0) / tau)
    return np.where(s < t_r, z0 + sign * rate * s, tail)


def _evaluate(t: np.ndarray, starts: Sequence[float], piece: Callable, state):
    """Evaluate ``piece(i, state, s) -> (values, state_at_end)`` on the samples of each
    piece [starts[i], starts[i+1]) (s from the piece's start, the end appended)."""
    out = np.empty_like(t)
    first = np.searchsorted(t, starts)
    n = len(starts)
    for i in range(n):
        if starts[i] > t[-1]:
            break
        lo, hi = first[i], first[i + 1] if i + 1 < n else t.size
        s = t[lo:hi] - starts[i]
        last = i + 1 == n
        vals, state = piece(i, state, s if last else np.append(s, starts[i + 1] - starts[i]))
        out[lo:hi] = vals if last else vals[:-1]
    return out


def simulate_first_order(t, u, d, tau, k, rate_up=math.inf, rate_down=math.inf) -> np.ndarray:
    """y(t) of ẏ = clip((k·u(t-d) - y)/τ, -rate_down, rate_up), y(t0) = k·u(t0), u a
    zero-order hold on the grid ``t`` and u(t < t0) = u(t0): exact."""
    starts, values = _switches(np.asarray(t, float), np.asarray(u, float), d)
    targets = k * values

    def piece(i, z, s):
        zs = _fo_segment(z, targets[i], tau, rate_up, rate_down, s)
        return zs, zs[-1]

    return _evaluate(np.asarray(t, float), starts, piece, targets[0])


def _hom(s: np.ndarray, alpha: float, beta2: float) -> tuple[np.ndarray, np.ndarray]:
    """e^{-αs}·C(s), e^{-αs}·S(s): exp(A s) = e^{-αs}(C I + S (A + αI)) for the
    second-order A with ω0² - α² = β² (cos/sin, s, or cosh/sinh: any damping)."""
    if beta2 >= 0.0:
        b = math.sqrt(beta2)
        ex = np.exp(-alpha * s)
        return ex * np.cos(b * s), ex * s * np.sinc(b * s / math.pi)
    g = math.sqrt(-beta2)
    ep, em = np.exp((g - alpha) * s), np.exp(-(g + alpha) * s)
    x = g * s
    with np.errstate(invalid="ignore"):
        sf = np.where(x < 1e-4, s * np.exp(-alpha * s) * (1.0 + x * x / 6.0), 0.5 * (ep - em) / g)
    return 0.5 * (ep + em), sf


def simulate_altitude(t, h_c, d, tau_a, tau_b, climb=math.inf, sink=math.inf) -> np.ndarray:
    """h(t) of the altitude channel of (4.3) following h_ref, which slews toward h_c(t - d)
    at ≤ climb/sink m/s; starts settled at h_c(t0): exact, piecewise (ramps of h_ref)."""
    t = np.asarray(t, float)
    starts, targets = _switches(t, np.asarray(h_c, float), d)
    pieces: list[tuple[float, float, float]] = []  # (start, h_ref at start, h_ref rate)
    ref = targets[0]
    for i, s0 in enumerate(starts):
        if s0 > t[-1]:
            break
        s1 = starts[i + 1] if i + 1 < len(starts) else math.inf
        goal = targets[i]
        if goal == ref:
            pieces.append((s0, ref, 0.0))
            continue
        rate = climb if goal > ref else sink
        t_reach = s0 + abs(goal - ref) / rate
        if t_reach < s1:
            if t_reach > s0:
                pieces.append((s0, ref, math.copysign(rate, goal - ref)))
            pieces.append((t_reach, goal, 0.0))
            ref = goal
        else:
            pieces.append((s0, ref, math.copysign(rate, goal - ref)))
            ref += math.copysign(rate, goal - ref) * (s1 - s0)
    alpha, w2 = 0.5 / tau_a, 1.0 / tau_b

    def piece(i, state, s):
        _, r0, rho = pieces[i]
        h, hd = state
        lag = rho * tau_b / tau_a  # steady lag behind a ramp
        e0, ed0 = h - (r0 - lag), hd - rho
        c, sf = _hom(s, alpha, w2 - alpha * alpha)
        e = c * e0 + sf * (alpha * e0 + ed0)
        ed = c * ed0 - sf * (w2 * e0 + alpha * ed0)
        hs = r0 + rho * s - lag + e
        return hs, (hs[-1], rho + ed[-1])

    return _evaluate(t, [p[0] for p in pieces], piece, (targets[0], 0.0))


def energy_mode_tf(tau, freq, damping, zero_gain) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (descending powers of s) of the TECS-like speed channel's
    linear part G = (k s²/ω² + 1) / ((τ s + 1)(s²/ω² + 2ζ s/ω + 1)) (k = ``zero_gain``,
    ω = ``freq``, ζ = ``damping``; :func:`simulate_energy_mode`)."""
    num = np.array([zero_gain / freq**2, 0.0, 1.0])
    den = np.polymul([tau, 1.0], [1.0 / freq**2, 2.0 * damping / freq, 1.0])
    return num, den


def simulate_energy_mode(
    t, u, rate_up, rate_down, tau, freq, damping, zero_gain, *, rate_ref_mps: float = 0.0
) -> np.ndarray:
    """y(t) of a TECS-like speed channel: the command u (a zero-order hold on the grid
    ``t``: u[i] from t[i] on) slews at ≤ rate_up / rate_down into the demand d (with
    ``rate_ref_mps`` > 0: rate_up at that speed, ∝ 1/y as TECS's, :mod:`uavform.tecs`;
    rate_down constant, TECS's below its cruise airspeed), and y = G(s)·d with
    G = (k s²/ω² + 1) / ((τ s + 1)(s²/ω² + 2ζ s/ω + 1)) (k = ``zero_gain``, ω = ``freq``,
    ζ = ``damping``): most of a step at once, a dip as the energy is traded back, a slow
    rest (ArduPlane's TECS; sim/sitl PlantParams).  y(t0) = u(t0), settled; d is exact at
    the samples and linear in between (as the SITL plant takes it), G exact for that on
    any grid (a first-order hold: one matrix exponential per distinct sample interval)."""
    from scipy import linalg, signal

    t = np.asarray(t, float)
    u = np.asarray(u, float)
    a, b, c, _ = signal.tf2ss(*energy_mode_tf(tau, freq, damping, zero_gain))
    n = a.shape[0]
    m = np.zeros((n + 2, n + 2))
    m[:n, :n], m[:n, n], m[n, n + 1] = a, b[:, 0], 1.0
    steps: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    x = np.zeros(n)
    y = np.empty_like(t)
    y[0] = u[0]
    dem = 0.0  # d − u(t0)
    for i in range(1, t.size):
        h = float(t[i] - t[i - 1])
        # the command held over the interval is its value at the interval's start
        up = tecs_up_rate_mps2(float(y[i - 1]), rate_up, rate_ref_mps)
        nxt = dem + min(max(u[i - 1] - u[0] - dem, -rate_down * h), up * h)
        key = round(h, 9)
        if key not in steps:
            e = linalg.expm(m * h)
            steps[key] = (e[:n, :n], e[:n, n], e[:n, n + 1] / h)
        phi, g0, g1 = steps[key]
        x = phi @ x + g0 * dem + g1 * (nxt - dem)
        dem = nxt
        y[i] = float(c[0] @ x) + u[0]
    return y
