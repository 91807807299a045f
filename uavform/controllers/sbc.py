"""SBC: the separation-bearing controller (5.9)-(5.10), thesis §5.3.3 (from Das, Fierro,
Kumar et al., the thesis' [56]); a terminal controller of the dual-mode MPC.

Reconstruction.  The controlled point of follower j is not its centre but the point P_j a
distance d ahead of it, P_j = p_j + d·[cos θ_j, sin θ_j] (the "d" of (5.9)).  With
l_ij, η_ij the range and bearing (4.7)-(4.8) of P_j about the leader i and
γ_ij = η_ij + θ_i - θ_j (5.10), differentiating P_j - p_i = l·[cos, sin](θ_i + η) along
(5.1) gives

    l̇ = v_j cos γ + d ω_j sin γ - v_i cos η,
    l η̇ = -v_j sin γ + d ω_j cos γ + v_i sin η - l ω_i

(d = 0 is (4.9)).  The matrix [[cos γ, sin γ], [-sin γ, cos γ]] acting on (v_j, dω_j) is a
rotation, so asking l̇ = s_ij = k1(l^d - l), η̇ = b_ij = k2(η^d - η) has the unique solution

    v_j = s cos γ - l(b + ω_i) sin γ + v_i cos(θ_i - θ_j),
    ω_j = (s sin γ + l(b + ω_i) cos γ + v_i sin(θ_i - θ_j)) / d,          (5.9)

exactly (5.9) as printed.  It divides only by d > 0: nothing is singular at l → 0 (η is
then atan2(0, 0) = 0, finite).  The output (l, η) dynamics are the design ones as long as
the command is not clipped; the internal (heading) dynamics are stable only for v_i > 0
(Remark 5.1, (5.20)): with the leader reversing, θ_i - θ_j is driven towards π.

SBC needs the leader's velocity (v_i, ω_i): ``leader_input`` is a full ``VehicleState``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from uavform.controllers._dmpc_model import InputBox
from uavform.controllers.base import (
    ControllerStep,
    Event,
    OutputKind,
    SettingsController,
    VelocityInput,
)
from uavform.errors import InvalidValueError
from uavform.kinematics import relative_polar
from uavform.types import FormationSetpoint, VehicleState, require_finite, wrap_pi


@dataclass(frozen=True, slots=True)
class SBCSettings:
    """Gains k1, k2 of (5.10), the offset d of the controlled point and the input set U."""

    k1: float = 1.0
    k2: float = 1.0
    offset_m: float = 5.0  # d: the heading mode (5.20) has rate v_i/d; keep v_i·Δt/d < 1
    bounds: InputBox = field(default_factory=lambda: InputBox(-50.0, 50.0, 1.0))

    def __post_init__(self) -> None:
        require_finite(self)
        for name in ("k1", "k2", "offset_m"):
            v = getattr(self, name)
            if not v > 0.0:
                raise InvalidValueError(name, v, "> 0 ((5.10); d > 0 in (5.9))")
        if not isinstance(self.bounds, InputBox):
            raise InvalidValueError("bounds", self.bounds, "an InputBox")


@dataclass(frozen=True, slots=True)
class SBCTerms:
    """Output of :func:`sbc_law`: the unclipped command and the measured outputs."""

    speed_mps: float
    turn_rate_rad_s: float
    range_m: float  # l of the controlled point
    bearing_rad: float  # η in [0, 2π)
    gamma_rad: float


def controlled_point(
    north_m: float, east_m: float, heading_rad: float, offset_m: float
) -> tuple[float, float]:
    """P_j = p_j + d [cos θ_j, sin θ_j]."""
    return north_m + offset_m * math.cos(heading_rad), east_m + offset_m * math.sin(heading_rad)


def range_bearing(
    leader_xy: tuple[float, float], leader_heading_rad: float, point_xy: tuple[float, float]
) -> tuple[float, float]:
    """(l, η) of a point about the leader, (4.7)-(4.8); η in [0, 2π)."""
    l, eta, _ = relative_polar(*leader_xy, leader_heading_rad, *point_xy, 0.0)
    return l, eta


def sbc_law(
    leader_pose: tuple[float, float, float],
    leader_speed_mps: float,
    leader_turn_rate_rad_s: float,
    follower_pose: tuple[float, float, float],
    range_d_m: float,
    bearing_d_rad: float,
    k1: float,
    k2: float,
    offset_m: float,
) -> SBCTerms:
    """(5.9)-(5.10) on (x, y, θ) poses; unclipped."""
    xi, yi, thi = leader_pose
    xj, yj, thj = follower_pose
    p = controlled_point(xj, yj, thj, offset_m)
    rng, eta = range_bearing((xi, yi), thi, p)
    gamma = wrap_pi(eta + thi - thj)
    s = k1 * (range_d_m - rng)
    b = k2 * wrap_pi(bearing_d_rad - eta)
    sg, cg = math.sin(gamma), math.cos(gamma)
    dth = thi - thj
    lb = rng * (b + leader_turn_rate_rad_s)
    v = s * cg - lb * sg + leader_speed_mps * math.cos(dth)
    w = (s * sg + lb * cg + leader_speed_mps * math.sin(dth)) / offset_m
    return SBCTerms(v, w, rng, eta, gamma)


class SBCController(SettingsController):
    """Separation-bearing controller (5.9)-(5.10); output ``VelocityInput`` clipped to U.

    The set point (l^d, η^d) is that of the controlled point P_j (see module docstring).
    """

    leader_input: ClassVar[type] = VehicleState
    setpoint_input: ClassVar[type] = FormationSetpoint  # offsets converted by the agent
    output_kind: ClassVar[OutputKind] = OutputKind.VELOCITY
    name: ClassVar[str] = "SBC"

    settings_type = SBCSettings
    settings: SBCSettings

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: VehicleState,
        setpoint: FormationSetpoint,
        memory: None = None,
    ) -> ControllerStep:
        st = self.settings
        terms = sbc_law(
            (leader.north_m, leader.east_m, leader.heading_rad),
            leader.speed_mps,
            leader.turn_rate_rad_s,
            (own.north_m, own.east_m, own.heading_rad),
            setpoint.range_m,
            setpoint.bearing_rad,
            st.k1,
            st.k2,
            st.offset_m,
        )
        events: set[Event] = set()
        v_raw, w_raw = terms.speed_mps, terms.turn_rate_rad_s
        if not (math.isfinite(v_raw) and math.isfinite(w_raw)):
            events.add(Event.NONFINITE_OUTPUT)
        v, w, clipped = st.bounds.clip(v_raw, w_raw)
        return ControllerStep(
            VelocityInput(v, w),
            None,
            frozenset(events),
            {
                "e1": setpoint.range_m - terms.range_m,
                "e2": wrap_pi(setpoint.bearing_rad - terms.bearing_rad),
                "speed_unclipped_mps": v_raw if math.isfinite(v_raw) else 0.0,
                "turn_rate_unclipped_rad_s": w_raw if math.isfinite(w_raw) else 0.0,
                "clipped": float(clipped),
            },
        )
