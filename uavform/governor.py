"""A reference governor on the formation set point: what a follower whose autopilot changes
speed slowly is asked to close, and how fast.

C1-C3 are designed for the extended kinematics (4.12), whose speed channel has no rate
limit.  On an airframe that accelerates at a fraction of a m/s² (ArduPlane's TECS, a J3Cub
at idle drag) a large formation error makes them ask for speed rates it cannot fly; the
speed lags, the along-track error overshoots and the turn channel takes over (circles,
lost slots: docs/jsbsim.md, docs/hold_mapping.md).  The governor keeps the errors the
controller *sees* small, so its demands stay within what the vehicle can do:

* a virtual set point (l_v, η_v) starts at the formation the follower is in and moves to
  the desired (l^d, η^d) on a time-optimal profile with bounded rate and acceleration:
  the rate toward the target is clip(sign(d)·√(2·a·|d|), ±r_max) (the closing speed a
  vehicle with deceleration a can still stop from), reached at ≤ a;
* the virtual set point never parts from the actual formation by more than
  ``max_range_error_m`` / ``max_bearing_error_rad``: when the follower falls behind (a
  leader turn, a gust) the reference waits for it;
* it hands the controller l_v, η_v and their rates and accelerations (the F^d, Ḟ^d, F̈^d
  of (4.14)), so C1-C3 track the moving reference exactly as they track a fixed one (a
  desired set point's own rates are not followed: the governor approaches where it is).

Once the follower is in its slot the virtual set point is the desired one and the governor
is transparent.  Off (the thesis reproductions) when ``max_range_error_m`` is 0.  Pure.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from uavform.errors import InvalidValueError
from uavform.types import (
    FormationSetpoint,
    all_finite,
    require_finite,
    trusted_constructor,
    wrap_pi,
)

#: the bearings a FormationSetpoint admits (4.5): abeam of or behind the leader
_ETA_MIN, _ETA_MAX = 0.5 * math.pi, 1.5 * math.pi


@dataclass(frozen=True, slots=True)
class GovernorSettings:
    """Bounds of the reference governor (module doc); ``max_range_error_m = 0``: off."""

    max_range_error_m: float = 0.0
    max_bearing_error_rad: float = 0.1
    range_rate_mps: float = 3.0
    range_accel_mps2: float = 0.3
    bearing_rate_rad_s: float = 0.03
    bearing_accel_rad_s2: float = 0.003

    def __post_init__(self) -> None:
        require_finite(self)
        if self.max_range_error_m < 0.0:
            raise InvalidValueError(
                "max_range_error_m", self.max_range_error_m, ">= 0 (0: the governor is off)"
            )
        for name in (
            "max_bearing_error_rad",
            "range_rate_mps",
            "range_accel_mps2",
            "bearing_rate_rad_s",
            "bearing_accel_rad_s2",
        ):
            if not getattr(self, name) > 0.0:
                raise InvalidValueError(name, getattr(self, name), "> 0")

    @property
    def enabled(self) -> bool:
        return self.max_range_error_m > 0.0


@dataclass(frozen=True, slots=True)
class GovernorMemory:
    """The virtual set point and its rates (None: not started)."""

    range_m: float
    range_rate_mps: float
    bearing_rad: float
    bearing_rate_rad_s: float
    #: GovernorMemory(...) unchecked (uavform.types.trusted_constructor)
    _trusted: ClassVar[Callable[..., GovernorMemory]]


GovernorMemory._trusted = staticmethod(trusted_constructor(GovernorMemory))


def _setpoint(
    l_v: float, e_v: float, alt_offset_m: float, l_dot: float, e_dot: float, l_acc: float,
    e_acc: float,
) -> FormationSetpoint:  # fmt: skip
    """FormationSetpoint(l_v, e_v, ...) for l_v ≥ 1, e_v ∈ [π/2, 3π/2] (govern's clips),
    unchecked (issue 11); a non-finite value (an overflow) goes through the validating
    constructor, which names it."""
    if not all_finite(l_v, e_v, alt_offset_m, l_dot, e_dot, l_acc, e_acc):
        return FormationSetpoint(l_v, e_v, alt_offset_m, l_dot, e_dot, l_acc, e_acc)
    return FormationSetpoint._trusted(l_v, e_v, alt_offset_m, l_dot, e_dot, l_acc, e_acc)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def approach(
    x: float, rate: float, target: float, max_rate: float, max_accel: float, dt_s: float
) -> tuple[float, float, float]:
    """One step of a time-optimal approach of ``target`` under |ẋ| ≤ max_rate,
    |ẍ| ≤ max_accel: returns (x, ẋ, ẍ) after ``dt_s``.  The wanted rate is the closing
    speed that can still stop at the target, √(2·a·|d|), capped at ``max_rate``."""
    d = target - x
    want = math.copysign(min(math.sqrt(2.0 * max_accel * abs(d)), max_rate), d)
    if abs(d) <= max_accel * dt_s * dt_s and abs(rate) <= max_accel * dt_s:
        return target, 0.0, -rate / dt_s  # arrived: stop on it
    acc = _clip((want - rate) / dt_s, -max_accel, max_accel)
    rate1 = rate + acc * dt_s
    return x + 0.5 * (rate + rate1) * dt_s, rate1, acc


def govern(
    range_m: float,
    bearing_rad: float,
    desired: FormationSetpoint,
    memory: GovernorMemory | None,
    settings: GovernorSettings,
    dt_s: float,
) -> tuple[FormationSetpoint, GovernorMemory]:
    """The set point handed to the controller this step, given the actual formation
    (l, η) (4.7)-(4.8) and the desired one (module doc)."""
    eta_now = _clip(bearing_rad, _ETA_MIN, _ETA_MAX)
    if memory is None:
        memory = GovernorMemory(max(range_m, 1.0), 0.0, eta_now, 0.0)
    s = settings
    l_v, l_dot, l_acc = approach(
        memory.range_m, memory.range_rate_mps, desired.range_m,
        s.range_rate_mps, s.range_accel_mps2, dt_s,
    )  # fmt: skip
    # bearings: approach along the short way round
    eta_target = memory.bearing_rad + wrap_pi(desired.bearing_rad - memory.bearing_rad)
    e_v, e_dot, e_acc = approach(
        memory.bearing_rad, memory.bearing_rate_rad_s, eta_target,
        s.bearing_rate_rad_s, s.bearing_accel_rad_s2, dt_s,
    )  # fmt: skip
    # never farther from the actual formation than the bounds: the reference waits
    lo, hi = range_m - s.max_range_error_m, range_m + s.max_range_error_m
    if not lo <= l_v <= hi:
        l_v, l_dot, l_acc = _clip(l_v, lo, hi), 0.0, 0.0
    d_eta = wrap_pi(e_v - bearing_rad)
    if abs(d_eta) > s.max_bearing_error_rad:
        e_v = bearing_rad + math.copysign(s.max_bearing_error_rad, d_eta)
        e_dot = e_acc = 0.0
    l_v = max(l_v, 1.0)
    e_v = _clip(e_v % (2.0 * math.pi), _ETA_MIN, _ETA_MAX)
    sp = _setpoint(l_v, e_v, desired.alt_offset_m, l_dot, e_dot, l_acc, e_acc)
    return sp, GovernorMemory._trusted(l_v, l_dot, e_v, e_dot)
