"""The kinematics every layer shares, one function per equation (issue 10): the relative
position of a follower about its leader (4.7)-(4.8), its rate (4.9), and the exact arc of a
vehicle flying at constant speed and turn rate (4.2).  Controllers, the agent, the predictor
and the fleet clocks import these; tests/core/test_derivations.py checks them against finite
differences."""

from __future__ import annotations

import math
from math import atan2, cos, fmod, pi, sin, sqrt

from uavform.types import TWO_PI


def relative_polar(
    leader_north_m: float,
    leader_east_m: float,
    leader_heading_rad: float,
    north_m: float,
    east_m: float,
    heading_rad: float,
) -> tuple[float, float, float]:
    """(l, η, γ) of a follower at (north, east, ψ_k) about its leader (4.7)-(4.8): l the
    range, η ∈ [0, 2π) the bearing from the leader's heading to the follower, and
    γ = ψ_j + η − ψ_k ∈ (−π, π].  l is √(Δn² + Δe²), not ``math.hypot``: hypot's rounding
    differs between Python versions and C libraries, and the batch kernel (uavform.batch)
    must round it exactly as this does (formation distances cannot overflow)."""
    dn = leader_north_m - north_m
    de = leader_east_m - east_m
    # η = wrap_2pi(π + atan2(Δe, Δn) − ψ_j), γ = wrap_pi(ψ_j + η − ψ_k): the two wraps
    # written out (their arithmetic exactly; this runs on every controller step)
    eta = fmod(pi + atan2(de, dn) - leader_heading_rad, TWO_PI)
    if eta < 0.0:
        eta += TWO_PI
    if eta >= TWO_PI:
        eta = 0.0
    gamma = fmod(leader_heading_rad + eta - heading_rad + pi, TWO_PI)
    if gamma <= 0.0:
        gamma += TWO_PI
    return sqrt(dn * dn + de * de), eta, gamma - pi


def formation_rates(
    l: float, eta: float, gamma: float, v: float, vj: float, wj: float
) -> tuple[float, float]:
    """Ḟ = [l̇, η̇] of (4.9): l̇ = V_k cos γ − V_j cos η,
    η̇ = (V_j sin η − V_k sin γ) / l − ω_j."""
    return formation_rates_sc(l, sin(gamma), cos(gamma), sin(eta), cos(eta), v, vj, wj)


def formation_rates_sc(
    l: float, sg: float, cg: float, se: float, ce: float, v: float, vj: float, wj: float
) -> tuple[float, float]:
    """:func:`formation_rates` (4.9) of sin γ, cos γ, sin η, cos η computed once (a
    controller step shares them with S (4.13) and g⁻¹)."""
    return (v * cg - vj * ce, (vj * se - v * sg) / l - wj)


def sinc(z: float) -> float:
    """sin z / z (its series below 1e-4: 1 at 0, never 0/0)."""
    if abs(z) < 1e-4:
        return 1.0 - z * z / 6.0
    return math.sin(z) / z


def sinc_prime(z: float) -> float:
    """d/dz (sin z / z)."""
    if abs(z) < 1e-4:
        return -z / 3.0
    return (z * math.cos(z) - math.sin(z)) / (z * z)


def arc_displacement(
    speed_mps: float, turn_rate_rad_s: float, heading_rad: float, dt_s: float
) -> tuple[float, float]:
    """(Δnorth, Δeast) over ``dt_s`` at constant V and ω from heading ψ — the exact arc of
    (4.2): V/ω·(sin(ψ+ωΔt) − sin ψ, cos ψ − cos(ψ+ωΔt)); a straight line below |ωΔt| 1e-9."""
    v, w, psi = speed_mps, turn_rate_rad_s, heading_rad
    dpsi = w * dt_s
    if abs(dpsi) < 1e-9:
        return v * dt_s * math.cos(psi + 0.5 * dpsi), v * dt_s * math.sin(psi + 0.5 * dpsi)
    r = v / w
    return r * (math.sin(psi + dpsi) - math.sin(psi)), r * (math.cos(psi) - math.cos(psi + dpsi))


__all__ = [
    "arc_displacement",
    "formation_rates",
    "formation_rates_sc",
    "relative_polar",
    "sinc",
    "sinc_prime",
]
