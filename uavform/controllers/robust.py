"""C3: robust formation controller, thesis §4.3.3 (4.29)-(4.48); also the robust terminal
controller (5.11) of Chapter 5.

C3 may only know its leader's *pose* (position and heading): its ``leader`` argument is a
:class:`~uavform.types.Pose`, which has no velocity fields.  The ė it needs is computed
from (4.9) with the follower's own (measured) speed and an estimate of the leader's
velocity obtained by an α-β tracker on the leader's pose samples — the controller's memory.

A step's arithmetic is one function of numbers, :func:`robust_step`, composing the
one-function-per-equation forms of ``_formation``, ``kinematics`` and this module; ``step()``
runs it compiled by numba (:mod:`uavform.controllers._robust_jit`, loaded with this module),
the same source C1, C2 and the rest run in CPython, to the same bits (issue 11: the α-β
tracker and the leader's extrapolation make C3's step the costliest of the three, 4.0-4.4 µs
in CPython, 3.1 µs even written out in one function; compiled 2.2-2.3 µs;
bench/bench_scalar.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from math import cos, sin
from typing import ClassVar, NamedTuple

from uavform.controllers._formation import (
    Guards,
    Switching,
    check_gains,
    error_state,
    g_solve_sc,
    s_terms_sc,
    switching,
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
        """Signed speed along the heading (negative: reversing): :func:`leader_speed`."""
        return leader_speed(self.vel_north_mps, self.vel_east_mps, self.heading_rad)


LeaderTrack._trusted = staticmethod(trusted_constructor(LeaderTrack))
_TrackFill = fill_class(LeaderTrack)  # the twin step() fills inline (one per sample)
#: no track yet, as :func:`alpha_beta` takes it (0 samples)
_NO_TRACK = LeaderTrack._trusted(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)

#: a :class:`LeaderTrack`'s fields as numbers, in its order
TrackValues = tuple[float, float, float, float, float, float, float, int]


def leader_speed(vel_north_mps: float, vel_east_mps: float, heading_rad: float) -> float:
    """A track's signed speed along its heading (negative: reversing)."""
    return vel_north_mps * cos(heading_rad) + vel_east_mps * sin(heading_rad)


def alpha_beta(
    t_s: float, north_m: float, east_m: float, heading_rad: float,
    track_t_s: float, track_north_m: float, track_east_m: float, track_heading_rad: float,
    vel_north_mps: float, vel_east_mps: float, turn_rate_rad_s: float, samples: int,
    alpha: float, beta: float,
) -> TrackValues:  # fmt: skip
    """One α-β update of a track (its fields, ``samples`` 0: none yet) with a new leader
    pose, as numbers: the new track's fields.  The first sample starts the track, the second
    initialises the rates by a plain difference; a repeated or stale sample (not after the
    track's) leaves the track as it was — the only case in which ``samples`` comes back
    unchanged."""
    if samples == 0:
        return t_s, north_m, east_m, heading_rad, 0.0, 0.0, 0.0, 1
    dt = t_s - track_t_s
    if dt <= 0.0:
        return (track_t_s, track_north_m, track_east_m, track_heading_rad,
                vel_north_mps, vel_east_mps, turn_rate_rad_s, samples)  # fmt: skip
    if samples == 1:  # second sample: initialise the rates by a plain difference
        return (
            t_s, north_m, east_m, heading_rad,
            (north_m - track_north_m) / dt, (east_m - track_east_m) / dt,
            wrap_pi(heading_rad - track_heading_rad) / dt, 2,
        )  # fmt: skip
    pn = track_north_m + vel_north_mps * dt
    pe = track_east_m + vel_east_mps * dt
    ph = track_heading_rad + turn_rate_rad_s * dt
    rn, re, rh = north_m - pn, east_m - pe, wrap_pi(heading_rad - ph)
    return (
        t_s, pn + alpha * rn, pe + alpha * re, wrap_pi(ph + alpha * rh),
        vel_north_mps + beta * rn / dt, vel_east_mps + beta * re / dt,
        turn_rate_rad_s + beta * rh / dt, samples + 1,
    )  # fmt: skip


def track_leader(
    memory: LeaderTrack | None, pose: Pose, settings: LeaderTrackerSettings
) -> LeaderTrack:
    """One α-β update with a new leader pose (:func:`alpha_beta`; a repeated/stale sample
    returns ``memory`` itself, which the step's extrapolation then predicts from)."""
    m = _NO_TRACK if memory is None else memory
    values = alpha_beta(
        pose.t_s, pose.north_m, pose.east_m, pose.heading_rad,
        m.t_s, m.north_m, m.east_m, m.heading_rad,
        m.vel_north_mps, m.vel_east_mps, m.turn_rate_rad_s, m.samples,
        settings.alpha, settings.beta,
    )  # fmt: skip
    if memory is not None and values[7] == memory.samples:
        return memory
    return LeaderTrack._trusted(*values)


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
        st = self.settings  # frozen: what a step reads of it, as robust_step takes it
        k1, k2 = st.k1, st.k2  # the gains' products of (4.30), as the law multiplies them
        self._law = (_robust_jit.robust_kernel, (
            st.tracker.alpha, st.tracker.beta, st.guards.range_guard_m, st.guards.speed_guard_mps,
            2.0 * k1, 2.0 * k2, k1 * k1, k2 * k2, st.beta1, st.beta2,
            st.switching.code, st.switching_width, st.leader_terms is _ESTIMATED,
        ))  # fmt: skip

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
        kernel, law = self._law
        m = _NO_TRACK if memory is None else memory
        values, u, flags, info = kernel(
            own.t_s, own.north_m, own.east_m, own.heading_rad, own.speed_mps,
            leader.t_s, leader.north_m, leader.east_m, leader.heading_rad,
            m.t_s, m.north_m, m.east_m, m.heading_rad,
            m.vel_north_mps, m.vel_east_mps, m.turn_rate_rad_s, m.samples,
            setpoint.range_m, setpoint.bearing_rad, setpoint.range_rate_mps,
            setpoint.bearing_rate_rad_s, setpoint.range_accel_mps2,
            setpoint.bearing_accel_rad_s2, *law,
        )  # fmt: skip
        t, n, e, h, vn, ve, w, samples = values
        if memory is not None and samples == memory.samples:  # a stale sample: no update
            track = memory
        else:  # the new track, built as LeaderTrack._trusted does, inline
            track = _TrackFill()
            track.t_s = t
            track.north_m = n
            track.east_m = e
            track.heading_rad = h
            track.vel_north_mps = vn
            track.vel_east_mps = ve
            track.turn_rate_rad_s = w
            track.samples = samples
            track.__class__ = LeaderTrack
        return finish(u, flags, _INFO, info, track)


class _Own(NamedTuple):
    """What :func:`error_state` reads of the follower's state (in :func:`robust_step`)."""

    north_m: float
    east_m: float
    heading_rad: float
    speed_mps: float


class _Setpoint(NamedTuple):
    """What :func:`error_state` reads of the set point (in :func:`robust_step`)."""

    range_m: float
    bearing_rad: float
    range_rate_mps: float
    bearing_rate_rad_s: float


class _Guards(NamedTuple):
    """:class:`Guards` as :func:`error_state` reads it (in :func:`robust_step`)."""

    range_guard_m: float
    speed_guard_mps: float


def robust_step(
    own_t_s: float, own_north_m: float, own_east_m: float, own_heading_rad: float,
    own_speed_mps: float,
    t_s: float, north_m: float, east_m: float, heading_rad: float,
    track_t_s: float, track_north_m: float, track_east_m: float, track_heading_rad: float,
    vel_north_mps: float, vel_east_mps: float, turn_rate_rad_s: float, samples: int,
    range_m: float, bearing_rad: float, range_rate_mps: float, bearing_rate_rad_s: float,
    range_accel_mps2: float, bearing_accel_rad_s2: float,
    alpha: float, beta: float, range_guard_m: float, speed_guard_mps: float,
    two_k1: float, two_k2: float, k1_sq: float, k2_sq: float, beta1: float, beta2: float,
    switching_code: int, switching_width: float, estimated: bool,
) -> tuple[TrackValues, tuple[float, float], int, tuple[float, ...]]:  # fmt: skip
    """C3's step of numbers: the follower's state, the leader's pose, the track (``samples``
    0: none), the set point, then the settings (2K and K² taken once, as the law multiplies
    them; the switching kind as :attr:`Switching.code`; ``estimated``: ``leader_terms`` is
    ``ESTIMATED``).  Returns (the new track's fields, u_k, the events' bits, the info values).
    Compiled as one function by :mod:`uavform.controllers._robust_jit` (``step()`` calls it)."""
    track = alpha_beta(
        t_s, north_m, east_m, heading_rad,
        track_t_s, track_north_m, track_east_m, track_heading_rad,
        vel_north_mps, vel_east_mps, turn_rate_rad_s, samples, alpha, beta,
    )  # fmt: skip
    tt, tn, te, th, tvn, tve, wj, _ = track
    lead_t = own_t_s - tt  # extrapolate the leader to our sample time
    if lead_t > 0.0:
        lead_n = tn + tvn * lead_t
        lead_e = te + tve * lead_t
        lead_psi = th + wj * lead_t
    else:
        lead_n, lead_e, lead_psi = north_m, east_m, heading_rad
    vj = leader_speed(tvn, tve, th)
    own = _Own(own_north_m, own_east_m, own_heading_rad, own_speed_mps)
    sp = _Setpoint(range_m, bearing_rad, range_rate_mps, bearing_rate_rad_s)
    guards = _Guards(range_guard_m, speed_guard_mps)
    l, _, _, v, e1, e2, ed1, ed2, _, _, flags, sg, cg, se, ce = error_state(
        own, lead_n, lead_e, lead_psi, sp, guards, vj, wj
    )
    if estimated:  # S (4.13) at (V̂_j, ω̂_j, 0, 0)
        s1, s2 = s_terms_sc(l, sg, cg, se, ce, v, vj, wj, 0.0, 0.0)
    else:  # (4.30)'s V_k² term
        q1, q2 = vk_squared_term_sc(l, sg, cg)
        s1, s2 = q1 * v * v, q2 * v * v
    bs1 = beta1 * switching(switching_code, e1, switching_width)  # β1 s(e)
    bs2 = beta2 * switching(switching_code, e2, switching_width)
    # -F̈^d + S (or its V_k² term) - 2Kė - K²e - β1 s(e), with 2K and K² of the settings
    w1 = -range_accel_mps2 + s1 - two_k1 * ed1 - k1_sq * e1 - bs1
    w2 = -bearing_accel_rad_s2 + s2 - two_k2 * ed2 - k2_sq * e2 - bs2
    return track, g_solve_sc(l, sg, cg, v, w1, w2), flags, (e1, e2, ed1, ed2, vj, wj)


_INFO = StepInfo.named(
    "e1", "e2", "e1_dot", "e2_dot", "leader_speed_est_mps", "leader_turn_rate_est_rad_s"
)

# C3's compiled step (numba; cached on disk: the first process after a change compiles it),
# loaded with this module — when a configuration naming C3 is read, not at a fleet's first
# tick — and last, as it compiles the functions above
from uavform.controllers import _robust_jit  # noqa: E402
