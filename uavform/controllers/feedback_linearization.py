"""C1: feedback linearization formation controller, thesis §4.3.1 (4.11)-(4.16)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from uavform.controllers._formation import (
    EVENTS,
    NONFINITE,
    Guards,
    check_gains,
    error_state,
    g_solve_sc,
    s_terms_sc,
)
from uavform.controllers.base import (
    ControllerStep,
    ExtendedInput,
    OutputKind,
    SettingsController,
    StepInfo,
    _ExtendedFill,
    _StepFill,
)
from uavform.types import FormationSetpoint, VehicleState


@dataclass(frozen=True, slots=True)
class FeedbackLinearizationSettings:
    """K = diag(k1, k2) of (4.15); §4.4.1 uses K = diag(2, 2)."""

    k1: float = 2.0
    k2: float = 2.0
    guards: Guards = field(default_factory=Guards)

    def __post_init__(self) -> None:
        check_gains(k1=self.k1, k2=self.k2)


class FeedbackLinearizationController(SettingsController):
    """C1 (4.15): u_k = g⁻¹(·)(-F̈^d + S - K ė - e), so that ë = -K ė - e (4.16).

    Reconstruction: the extraction prints (4.15) as ``-F djk + S -Ke- e`` and (4.16) as
    ``e = -Ke- e``; we read them as -F̈^d + S - Kė - e and ë = -Kė - e (with K = 2I the
    error poles are a critically damped pair at -1, the same (s + k)² shape as C3's
    -2Kė - K²e).  Needs the leader's V_j, ω_j, V̇_j, ω̇_j.
    """

    leader_input: ClassVar[type] = VehicleState
    output_kind: ClassVar[OutputKind] = OutputKind.EXTENDED
    setpoint_input: ClassVar[type] = FormationSetpoint
    name: ClassVar[str] = "C1"

    settings_type = FeedbackLinearizationSettings
    settings: FeedbackLinearizationSettings

    def __init__(self, settings: FeedbackLinearizationSettings | None = None) -> None:
        super().__init__(settings)
        st = self.settings  # frozen: what a step reads of it, bound once
        self._law = (st.guards, st.k1, st.k2)

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: VehicleState,
        setpoint: FormationSetpoint,
        memory: None = None,
    ) -> ControllerStep:
        guards, k1, k2 = self._law
        vj, wj = leader.speed_mps, leader.turn_rate_rad_s
        l, _, _, v, e1, e2, ed1, ed2, _, _, flags, sg, cg, se, ce = error_state(
            own, leader.north_m, leader.east_m, leader.heading_rad, setpoint, guards, vj, wj
        )
        s1, s2 = s_terms_sc(
            l, sg, cg, se, ce, v, vj, wj, leader.speed_rate_mps2, leader.turn_accel_rad_s2
        )
        w1 = -setpoint.range_accel_mps2 + s1 - k1 * ed1 - e1
        w2 = -setpoint.bearing_accel_rad_s2 + s2 - k2 * ed2 - e2
        return finish(g_solve_sc(l, sg, cg, v, w1, w2), flags, _INFO, (e1, e2, ed1, ed2))


_INFO = StepInfo.named("e1", "e2", "e1_dot", "e2_dot")


def finish(
    u: tuple[float, float],
    flags: int,
    info_type: type[StepInfo],
    info_values: tuple[float, ...],
    memory: object = None,
) -> ControllerStep:
    """Package u_k with the step's diagnostics (``info_values`` under ``info_type``'s
    names) and events (``flags``: the bits of ``_formation.EVENTS``, the guards'
    :func:`~uavform.controllers._formation.error_state` set); a non-finite output
    (impossible with the guards, kept as a last line of defence) becomes zero and is
    reported.  Builds the step as ``ControllerStep._trusted`` and ``ExtendedInput._trusted``
    do, inline (the per-step path of C1-C3; issue 11)."""
    u1, u2 = u
    if not (u1 - u1 == 0.0 and u2 - u2 == 0.0):  # x - x is 0 exactly when x is finite
        u1 = u2 = 0.0
        flags |= NONFINITE
    info = info_type()
    info._values = info_values
    out = _ExtendedFill()
    out.speed_rate_mps2 = u1
    out.turn_rate_rad_s = u2
    out.__class__ = ExtendedInput
    step = _StepFill()
    step.output = out
    step.memory = memory
    step.events = EVENTS[flags]
    step.info = info
    step.plan = ()
    step.__class__ = ControllerStep
    return step  # type: ignore[return-value]
