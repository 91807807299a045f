"""C3: robust formation controller, thesis §4.3.3 (4.29)-(4.48); also the robust terminal
controller (5.11) of Chapter 5.

C3 may only know its leader's *pose* (position and heading): its ``leader`` argument is a
:class:`~uavform.types.Pose`, which has no velocity fields.  The ė it needs is computed
from (4.9) with the follower's own (measured) speed and an estimate of the leader's
velocity obtained by an α-β tracker on the leader's pose samples — the controller's memory.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from math import cos, sin
from typing import ClassVar

from uavform.controllers._formation import (
    Guards,
    Switching,
    check_gains,
    error_state,
    g_solve_sc,
    s_terms_sc,
    vk_squared_term_sc,
)
from uavform.controllers.base import ControllerStep, OutputKind, SettingsController, StepInfo
from uavform.controllers.feedback_linearization import finish
from uavform.errors import InvalidValueError
from uavform.types import (
    FormationSetpoint,
    Pose,
    VehicleState,
    fill_class,
    trusted_constructor,
    wrap_pi,
)


@dataclass(frozen=True, slots=True)
class LeaderTrackerSettings:
    """α-β tracker on the leader's pose.  α = β = 1 is the exact backward difference
    (right for noise-free lockstep simulation); lower values filter noisy telemetry."""

    alpha: float = 1.0
    beta: float = 1.0

    def __post_init__(self) -> None:
        for name in ("alpha", "beta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 1.0):
                raise InvalidValueError(name, v, "within (0, 1]")


@dataclass(frozen=True, slots=True)
class LeaderTrack:
    """C3's memory: the leader's filtered pose and velocity at ``t_s``."""

    t_s: float
    north_m: float
    east_m: float
    heading_rad: float
    vel_north_mps: float
    vel_east_mps: float
    turn_rate_rad_s: float
    samples: int

    #: LeaderTrack(...) unchecked (trusted_constructor): one per leader sample
    _trusted: ClassVar[Callable[..., LeaderTrack]]

    @property
    def speed_mps(self) -> float:
        """Signed speed along the heading (negative: reversing)."""
        h = self.heading_rad
        return self.vel_north_mps * cos(h) + self.vel_east_mps * sin(h)


LeaderTrack._trusted = staticmethod(trusted_constructor(LeaderTrack))
_TrackFill = fill_class(LeaderTrack)  # the twin track_leader fills inline (one per sample)


def track_leader(
    memory: LeaderTrack | None, pose: Pose, settings: LeaderTrackerSettings
) -> LeaderTrack:
    """One α-β update with a new leader pose (a repeated/stale sample only predicts).
    Builds the new track as ``LeaderTrack._trusted`` does, inline (every step of C3)."""
    if memory is None:
        return LeaderTrack._trusted(
            pose.t_s, pose.north_m, pose.east_m, pose.heading_rad, 0.0, 0.0, 0.0, 1
        )
    t = pose.t_s
    dt = t - memory.t_s
    if dt <= 0.0:
        return memory
    n, e, h = pose.north_m, pose.east_m, pose.heading_rad
    vn, ve, w = memory.vel_north_mps, memory.vel_east_mps, memory.turn_rate_rad_s
    samples = memory.samples
    if samples == 1:  # second sample: initialise the rates by a plain difference
        return LeaderTrack._trusted(
            t, n, e, h,
            (n - memory.north_m) / dt, (e - memory.east_m) / dt,
            wrap_pi(h - memory.heading_rad) / dt, 2,
        )  # fmt: skip
    a, b = settings.alpha, settings.beta
    pn = memory.north_m + vn * dt
    pe = memory.east_m + ve * dt
    ph = memory.heading_rad + w * dt
    rn, re, rh = n - pn, e - pe, wrap_pi(h - ph)
    track = _TrackFill()
    track.t_s = t
    track.north_m = pn + a * rn
    track.east_m = pe + a * re
    track.heading_rad = wrap_pi(ph + a * rh)
    track.vel_north_mps = vn + b * rn / dt
    track.vel_east_mps = ve + b * re / dt
    track.turn_rate_rad_s = w + b * rh / dt
    track.samples = samples + 1
    track.__class__ = LeaderTrack
    return track  # type: ignore[return-value]


class LeaderTerms(Enum):
    """What of S (4.13) C3 cancels.  (4.30) cancels only its V_k² part and leaves the rest,
    Ω of (4.31), to the robust terms — so its equilibrium sits ≈ Ω/(K² + β/w) off the slot
    even in straight flight (V_k² sin²γ / l is 2 m/s² at 20 m/s in a 100 m slot at 5π/4,
    which the leader's own terms of S balance).  ``ESTIMATED`` evaluates S at the α-β
    tracker's (V̂_j, ω̂_j) — still from the leader's poses alone — with the leader's
    accelerations taken as zero, so Ω is only those accelerations and the estimation
    error; S at V_j = ω_j = 0 is the V_k² term.  (S at V̂_j with ω_j = 0 is not offered:
    it removes the straight-flight offset but leaves a turn's −V_j ω_j terms, so Ω jumps
    by ≈ V_j ω_j at every leader turn where (4.30)'s barely moves; docs/flight.md.)"""

    NONE = "none"  # (4.30) as printed: the V_k² term only
    ESTIMATED = "estimated"  # S (4.13) at (V̂_j, ω̂_j, 0, 0)


_ESTIMATED = LeaderTerms.ESTIMATED


@dataclass(frozen=True, slots=True)
class RobustSettings:
    """K = diag(k1, k2), β1 = diag(b1, b2) of (4.30); §4.4.3: K = diag(2, 2), β1 = diag(5, 5),
    sgn replaced by arctan.

    ``leader_terms`` (:class:`LeaderTerms`): what of S (4.13) the law cancels.
    """

    k1: float = 2.0
    k2: float = 2.0
    beta1: float = 5.0
    beta2: float = 5.0
    switching: Switching = Switching.ARCTAN
    switching_width: float = 1.0
    tracker: LeaderTrackerSettings = field(default_factory=LeaderTrackerSettings)
    guards: Guards = field(default_factory=Guards)
    leader_terms: LeaderTerms = LeaderTerms.NONE

    def __post_init__(self) -> None:
        if not isinstance(self.leader_terms, LeaderTerms):
            allowed = ", ".join(repr(m.value) for m in LeaderTerms)
            raise InvalidValueError("leader_terms", self.leader_terms, f"one of {allowed}")
        check_gains(
            k1=self.k1,
            k2=self.k2,
            beta1=self.beta1,
            beta2=self.beta2,
            switching_width=self.switching_width,
        )


class RobustController(SettingsController):
    """C3 (4.30): u_k = g⁻¹(·)(-F̈^d + [sin²γ/l, 2 cos γ sin γ / l²]ᵀ V_k² - 2Kė - K²e - β1 s(e)),
    giving ṙ = Ω - Kr - β1 s(e) (4.31) with Ω the bounded leader terms (the V_k² term
    replaced by S (4.13) at the tracker's estimates with ``leader_terms``:
    :class:`LeaderTerms`)."""

    leader_input: ClassVar[type] = Pose
    output_kind: ClassVar[OutputKind] = OutputKind.EXTENDED
    setpoint_input: ClassVar[type] = FormationSetpoint
    name: ClassVar[str] = "C3"

    settings_type = RobustSettings
    settings: RobustSettings

    def __init__(self, settings: RobustSettings | None = None) -> None:
        super().__init__(settings)
        st = self.settings  # frozen: what a step reads of it, bound once (β1 s(e) built once)
        beta_s = st.switching.closure(
            st.switching_width, "e1, e2", "b1 * S(e1), b2 * S(e2)", b1=st.beta1, b2=st.beta2
        )
        k1, k2 = st.k1, st.k2  # the gains' products of (4.30), as the law multiplies them
        estimated = st.leader_terms is _ESTIMATED
        self._law = (
            st.tracker, st.guards, 2.0 * k1, 2.0 * k2, k1 * k1, k2 * k2, beta_s, estimated
        )  # fmt: skip

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: Pose,
        setpoint: FormationSetpoint,
        memory: LeaderTrack | None = None,
    ) -> ControllerStep:
        if isinstance(leader, VehicleState):  # structural: C3 never sees leader velocity
            leader = leader.pose()
        tracker, guards, two_k1, two_k2, k1_sq, k2_sq, beta_s, estimated = self._law
        track = track_leader(memory, leader, tracker)
        lead_t = own.t_s - track.t_s  # extrapolate the leader to our sample time
        wj = track.turn_rate_rad_s
        if lead_t > 0.0:
            lead_n = track.north_m + track.vel_north_mps * lead_t
            lead_e = track.east_m + track.vel_east_mps * lead_t
            lead_psi = track.heading_rad + wj * lead_t
        else:
            lead_n, lead_e, lead_psi = leader.north_m, leader.east_m, leader.heading_rad
        vj = track.speed_mps
        l, _, _, v, e1, e2, ed1, ed2, _, _, events, sg, cg, se, ce = error_state(
            own, lead_n, lead_e, lead_psi, setpoint, guards, vj, wj
        )
        if estimated:  # S (4.13) at (V̂_j, ω̂_j, 0, 0)
            s1, s2 = s_terms_sc(l, sg, cg, se, ce, v, vj, wj, 0.0, 0.0)
        else:  # (4.30)'s V_k² term
            q1, q2 = vk_squared_term_sc(l, sg, cg)
            s1, s2 = q1 * v * v, q2 * v * v
        bs1, bs2 = beta_s(e1, e2)  # β1 s(e)
        # -F̈^d + S (or its V_k² term) - 2Kė - K²e - β1 s(e), with 2K and K² of the settings
        w1 = -setpoint.range_accel_mps2 + s1 - two_k1 * ed1 - k1_sq * e1 - bs1
        w2 = -setpoint.bearing_accel_rad_s2 + s2 - two_k2 * ed2 - k2_sq * e2 - bs2
        info = (e1, e2, ed1, ed2, vj, wj)
        return finish(g_solve_sc(l, sg, cg, v, w1, w2), events, _INFO, info, track)


_INFO = StepInfo.named(
    "e1", "e2", "e1_dot", "e2_dot", "leader_speed_est_mps", "leader_turn_rate_est_rad_s"
)
