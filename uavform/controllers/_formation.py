"""Shared error dynamics of the leader-following controllers C1-C3 (thesis §4.3).

With F = [l, η], γ = ψ_j + η - ψ_k and the dynamic extension u_k = [V̇_k, ω_k]
(the extraction's ``uk , [Vk ωk]`` lost a dot on V: differentiating (4.9) twice, ω_k
appears but ω̇_k never does), the error e = F^d - F obeys (4.12)/(4.14)

    ë = g(·) u_k + F̈^d - S,   g = [[-cos γ, -V_k sin γ], [sin γ / l, -V_k cos γ / l]],

with S = [s1, s2] of (4.13).  det g = V_k / l, so g is invertible for V_k ≠ 0, l > 0:

    g⁻¹ = [[-cos γ, l sin γ], [-sin γ / V_k, -l cos γ / V_k]].

Everything here is scalar ``math`` (a controller step is a few hundred flops; numpy's
per-call overhead would dominate), and plain enough for numba to compile as it is written:
C3's step runs these functions compiled (:mod:`uavform.controllers._robust_jit`), C1 and C2
run them in CPython.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from math import atan, cos, fmod, pi, sin
from typing import Any, NamedTuple

from uavform.controllers.base import Event
from uavform.errors import InvalidValueError
from uavform.kinematics import formation_rates_sc, relative_polar
from uavform.types import TWO_PI, FormationSetpoint, Pose, VehicleState, require_finite


class Switching(Enum):
    """Replacement for sgn(·) in (4.24) and (4.30); §4.4 uses arctan to reduce chattering."""

    SIGN = "sign"
    ARCTAN = "arctan"  # arctan(x / width)
    SATURATION = "saturation"  # clip(x / width, -1, 1): a boundary layer of half-width ``width``

    def function(self, width: float) -> Callable[[float], float]:
        """s(·) of this kind at ``width`` as a one-argument function (:meth:`closure`)."""
        return self.closure(width, "x", "S(x)")

    def closure(
        self, width: float, params: str, expr: str, **constants: float
    ) -> Callable[..., Any]:
        """``def f(params): return expr`` with each ``S(name)`` in ``expr`` written out as
        this kind's s(name) at ``width`` (:data:`_S_SOURCE`, the one definition of each
        kind) and ``constants`` bound: what C2 and C3 build once at construction for the
        terms of their law that apply s(·) to a 2-vector — φ(r) of (4.22)-(4.24), β1 s(e)
        of (4.30) — so that a step makes one call for them instead of one per component
        and one more per s (issue 11).  ``expr`` comes from the controllers' source, never
        from data.

        A constant (or ``width``) equal to 1 is folded where ``expr`` multiplies by it
        (``k * x``) or s divides by it (``x / width``): x·1 and x/1 are x exactly in IEEE
        arithmetic, so the closure returns the same numbers with fewer operations (the
        defaults c = a = 1, width 1 of §4.4)."""
        form = _S_SOURCE[self.value]
        body = _S_CALL.sub(lambda m: "(" + form.format(x=m.group(1)) + ")", expr)
        for name, value in {"width": width, **constants}.items():
            if value == 1.0:
                body = re.sub(rf"\b{name} \* ", "", body)
                body = re.sub(rf" / {name}\b", "", body)
        ns: dict[str, Any] = {"atan": atan, "width": width, **constants}
        exec(f"def f({params}):\n    return {body}\n", ns)  # our own source (see above)
        fn = ns["f"]
        fn.__qualname__ = fn.__name__ = f"{self.value}_closure"
        fn.__doc__ = f"{expr} with s = {form.format(x='x')}, width = {width!r}, {constants!r}"
        return fn

    def apply(self, x: float, width: float) -> float:
        """s(x) at ``width`` (:meth:`function`)."""
        return self.function(width)(x)

    @property
    def code(self) -> int:
        """This kind as the integer :func:`switching` takes (compiled code has no Enum)."""
        return _S_CODES[self.value]


#: s(x) of each :class:`Switching` kind at ``width``, as the Python expression every
#: closure of :meth:`Switching.closure` writes out (``sign``: ``(x > 0) - (x < 0)``, 0 at 0)
_S_SOURCE = {
    "arctan": "atan({x} / width)",
    "saturation": "min(max({x} / width, -1.0), 1.0)",
    "sign": "({x} > 0.0) - ({x} < 0.0)",
}
_S_CALL = re.compile(r"\bS\((\w+)\)")


def _s_of(kind: str) -> Callable[[float, float], float]:
    """``s(x, width)`` of one kind, written out from :data:`_S_SOURCE` with nothing bound."""
    ns: dict[str, Any] = {"atan": atan, "__name__": __name__}
    exec(f"def s_{kind}(x, width):\n    return {_S_SOURCE[kind].format(x='x')}\n", ns)
    return ns[f"s_{kind}"]  # type: ignore[no-any-return]


#: :class:`Switching` kinds as the integers of :func:`switching` (``Switching.code``)
_S_CODES = {"sign": 0, "arctan": 1, "saturation": 2}
_s_sign, _s_arctan, _s_saturation = (_s_of(k) for k in _S_CODES)


def switching(code: int, x: float, width: float) -> float:
    """s(x) at ``width`` of the kind :attr:`Switching.code` names, each kind's s written
    out from :data:`_S_SOURCE` as the closures are: for compiled code, which takes the kind
    as a number and the width as an argument (C3's kernel, one compilation for all
    settings)."""
    if code == 1:
        return _s_arctan(x, width)
    if code == 2:
        return _s_saturation(x, width)
    return _s_sign(x, width)


@dataclass(frozen=True, slots=True)
class Guards:
    """Singularity guards: below these, g(·) and S use the guard value (and report it)."""

    range_guard_m: float = 1.0
    speed_guard_mps: float = 0.5

    def __post_init__(self) -> None:
        require_finite(self)
        if not self.range_guard_m > 0.0:
            raise InvalidValueError("range_guard_m", self.range_guard_m, "> 0")
        if not self.speed_guard_mps > 0.0:
            raise InvalidValueError("speed_guard_mps", self.speed_guard_mps, "> 0")


def check_gains(**gains: float) -> None:
    for name, value in gains.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
            raise InvalidValueError(name, value, "a finite number > 0")


#: the events of C1-C3 as bits of one integer (``error_state`` sets the guards', ``finish``
#: the non-finite output's): compiled code carries a number, :data:`EVENTS` maps it
RANGE_GUARDED, SPEED_GUARDED, NONFINITE = 1, 2, 4
_BITS = ((RANGE_GUARDED, Event.RANGE_GUARD), (SPEED_GUARDED, Event.SPEED_GUARD),
         (NONFINITE, Event.NONFINITE_OUTPUT))  # fmt: skip
#: ``EVENTS[flags]``: the frozenset of :class:`Event` of those bits (one object per value)
EVENTS: tuple[frozenset[Event], ...] = tuple(
    frozenset(ev for bit, ev in _BITS if flags & bit) for flags in range(8)
)


class Measurement(NamedTuple):
    """F, γ and e = F^d − F (4.6)-(4.10), guarded (:func:`measure`)."""

    l: float
    eta: float
    gamma: float
    v: float
    e1: float
    e2: float
    events: frozenset[Event]


#: :class:`Measurement` plus the error rates ė = Ḟ^d − Ḟ, the rates Ḟ = [l̇, η̇] of (4.9) and
#: sin γ, cos γ, sin η, cos η, as a plain tuple ``(l, η, γ, V_k, e1, e2, ė1, ė2, l̇, η̇,
#: flags, sin γ, cos γ, sin η, cos η)`` — what every Chapter 4 law (C1, C2, C3) starts
#: from (:func:`error_state`; a tuple, not a NamedTuple: it is built on every step; the
#: four trigonometric values computed once for (4.9), S (4.13) and g⁻¹; ``flags`` the
#: guards' bits of :data:`EVENTS`)
ErrorState = tuple[
    float, float, float, float, float, float, float, float, float, float, int,
    float, float, float, float,
]  # fmt: skip


def measure(
    own: VehicleState, leader: Pose | VehicleState, sp: FormationSetpoint, guards: Guards
) -> Measurement:
    """F, γ and e = F^d - F (4.6)-(4.10) with the singularity guards applied:
    ``(l, η, γ, V_k, e1, e2, events)`` — l and V_k guarded (``events`` says so), η in
    [0, 2π), γ in (-π, π], e1 = l^d - l (true l), e2 = η^d - η wrapped to (-π, π]."""
    l, eta, gamma, v, e1, e2, _, _, _, _, flags, *_ = error_state(
        own, leader.north_m, leader.east_m, leader.heading_rad, sp, guards, 0.0, 0.0
    )
    return Measurement(l, eta, gamma, v, e1, e2, EVENTS[flags])


def error_state(
    own: VehicleState,
    leader_north_m: float,
    leader_east_m: float,
    leader_heading_rad: float,
    sp: FormationSetpoint,
    guards: Guards,
    leader_speed_mps: float,
    leader_turn_rate_rad_s: float,
) -> ErrorState:
    """The shared preamble of C1 (4.15), C2 (4.24) and C3 (4.30): :func:`measure`, then
    Ḟ of (4.9) with the leader's (V_j, ω_j) — its own for C1/C2, the tracker's estimate
    for C3 — and ė = Ḟ^d − Ḟ (Ḟ too: C2's (4.21) uses it).  The leader's pose comes as
    numbers: C3 extrapolates its tracker's, without building a Pose each step.  ``own``,
    ``sp`` and ``guards`` are read for their fields only (C3's compiled kernel passes
    NamedTuples of them); the guards' events come as the bits ``flags`` (:data:`EVENTS`)."""
    l_true, eta, gamma = relative_polar(
        leader_north_m, leader_east_m, leader_heading_rad,
        own.north_m, own.east_m, own.heading_rad,
    )  # fmt: skip
    l = l_true
    v = own.speed_mps
    flags = 0
    range_guard, speed_guard = guards.range_guard_m, guards.speed_guard_mps
    if l < range_guard:
        l = range_guard
        flags = RANGE_GUARDED
    if abs(v) < speed_guard:
        v = speed_guard if v >= 0.0 else -speed_guard
        flags |= SPEED_GUARDED
    sg, cg, se, ce = sin(gamma), cos(gamma), sin(eta), cos(eta)
    ldot, etadot = formation_rates_sc(
        l, sg, cg, se, ce, v, leader_speed_mps, leader_turn_rate_rad_s
    )
    # e2 = wrap_pi(η^d − η), the wrap written out (its arithmetic exactly, as relative_polar
    # writes out its two: a call less on every step of C1-C3)
    e2 = fmod(sp.bearing_rad - eta + pi, TWO_PI)
    if e2 <= 0.0:
        e2 += TWO_PI
    return (
        l, eta, gamma, v, sp.range_m - l_true, e2 - pi,
        sp.range_rate_mps - ldot, sp.bearing_rate_rad_s - etadot, ldot, etadot, flags,
        sg, cg, se, ce,
    )  # fmt: skip


def s_terms(
    l: float, eta: float, gamma: float, v: float, vj: float, wj: float, vj_dot: float, wj_dot: float
) -> tuple[float, float]:
    """S = [s1, s2] of (4.13).  The thesis prints

        s1 = V_k² sin²γ / l + V_j² sin²η / l − V̇_j cos η − V_j sin η ω_j − 2 V_j V_k sin γ sin η / l
        s2 = (−2 V_j V_k sin(γ + η) + V_j² sin 2η + V_k² sin 2γ) / l² + V̇_j sin η / l
             − V_j ω_j cos η / l − ω̇_j

    which, with d = V_k sin γ − V_j sin η (= −l (η̇ + ω_j)) and l̇ = V_k cos γ − V_j cos η
    of (4.9), is computed here as s1 = d² / l − V̇_j cos η − V_j ω_j sin η and
    s2 = 2 d l̇ / l² + (V̇_j sin η − V_j ω_j cos η) / l − ω̇_j: four trigonometric calls
    instead of seven and half the flops, without the printed form's cancellation of
    large terms (tests/core/test_derivations.py holds the two forms together)."""
    return s_terms_sc(l, sin(gamma), cos(gamma), sin(eta), cos(eta), v, vj, wj, vj_dot, wj_dot)


def s_terms_sc(
    l: float, sg: float, cg: float, se: float, ce: float,
    v: float, vj: float, wj: float, vj_dot: float, wj_dot: float,
) -> tuple[float, float]:  # fmt: skip
    """:func:`s_terms` (4.13) of sin γ, cos γ, sin η, cos η (:func:`error_state`'s)."""
    d = v * sg - vj * se
    ldot = v * cg - vj * ce
    s1 = d * d / l - vj_dot * ce - vj * wj * se
    s2 = 2.0 * d * ldot / (l * l) + (vj_dot * se - vj * wj * ce) / l - wj_dot
    return s1, s2


def g_matrix(l: float, gamma: float, v: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The input matrix g(·) of (4.12)/(4.14)."""
    sg, cg = sin(gamma), cos(gamma)
    return ((-cg, -v * sg), (sg / l, -v * cg / l))


def g_solve(l: float, gamma: float, v: float, w1: float, w2: float) -> tuple[float, float]:
    """u = g⁻¹(·) w, using the closed-form inverse (det g = V_k / l)."""
    return g_solve_sc(l, sin(gamma), cos(gamma), v, w1, w2)


def g_solve_sc(
    l: float, sg: float, cg: float, v: float, w1: float, w2: float
) -> tuple[float, float]:
    """:func:`g_solve` of sin γ, cos γ (:func:`error_state`'s)."""
    return (-cg * w1 + l * sg * w2, (-sg * w1 - l * cg * w2) / v)


def vk_squared_term(l: float, gamma: float) -> tuple[float, float]:
    """The coefficient of V_k² in (4.29)/(4.30): [sin²γ / l, 2 cos γ sin γ / l²]."""
    return vk_squared_term_sc(l, sin(gamma), cos(gamma))


def vk_squared_term_sc(l: float, sg: float, cg: float) -> tuple[float, float]:
    """:func:`vk_squared_term` of sin γ, cos γ (:func:`error_state`'s)."""
    return (sg * sg / l, 2.0 * cg * sg / (l * l))


def sliding_terms(
    l: float,
    eta: float,
    gamma: float,
    v: float,
    vj: float,
    wj: float,
    vj_dot: float,
    wj_dot: float,
    ldot: float,
    etadot: float,
) -> tuple[float, float]:
    """The leader- and V_k-dependent part of (4.21) in the thesis' decomposition:

        -[∂g1/∂γ η̇ + ∂g1/∂l l̇] V_k + f1(·) ϖ_j + f2(·) ϖ̇_j     (= -S of (4.14))

    with g1 = [cos γ, -sin γ / l] (4.18), g2 = [-cos η, sin η / l] (4.19), g3 = [0, -1] (4.20),
    f1 = [-ġ2, -∂g1/∂γ V_k], f2 = [-g2, -g3], ϖ_j = [V_j, ω_j]; ``ldot``, ``etadot``: Ḟ of
    (4.9) at these arguments (:func:`error_state` has them).  Row by row, the three terms
    are [sin γ η̇ V_k, (cos γ η̇ / l − sin γ l̇ / l²) V_k], [−sin η η̇ V_j + sin γ V_k ω_j,
    −(cos η η̇ / l − sin η l̇ / l²) V_j + cos γ V_k ω_j / l] and [cos η V̇_j,
    −sin η V̇_j / l + ω̇_j]; summed, with the 1/l and 1/l² of the second row taken out."""
    return sliding_terms_sc(
        l, sin(gamma), cos(gamma), sin(eta), cos(eta), v, vj, wj, vj_dot, wj_dot, ldot, etadot
    )


def sliding_terms_sc(
    l: float, sg: float, cg: float, se: float, ce: float, v: float, vj: float, wj: float,
    vj_dot: float, wj_dot: float, ldot: float, etadot: float,
) -> tuple[float, float]:  # fmt: skip
    """:func:`sliding_terms` (4.21) of sin γ, cos γ, sin η, cos η (:func:`error_state`'s)."""
    t1 = sg * etadot * v - se * etadot * vj + sg * v * wj + ce * vj_dot
    row2 = cg * etadot * v - ce * etadot * vj + cg * v * wj - se * vj_dot
    t2 = (row2 + (se * vj - sg * v) * ldot / l) / l + wj_dot
    return t1, t2
