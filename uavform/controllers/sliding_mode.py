"""C2: sliding mode formation controller, thesis §4.3.2 (4.17)-(4.28)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

from uavform.controllers._formation import (
    Guards,
    Switching,
    check_gains,
    error_state,
    g_solve_sc,
    sliding_terms_sc,
)
from uavform.controllers.base import ControllerStep, OutputKind, SettingsController, StepInfo
from uavform.controllers.feedback_linearization import finish
from uavform.errors import InvalidValueError
from uavform.types import FormationSetpoint, VehicleState


@dataclass(frozen=True, slots=True)
class SlidingModeSettings:
    """Gains of (4.22)-(4.24) and the sliding vector function φ(r) = c·r + a·s(r).

    §4.4.2: K = diag(2, 2); the thesis' example φ(r) = r + a·sgn(r) with sgn replaced by
    arctan (§4.4).  ``a`` is not given by the thesis: we use 1.
    """

    k1: float = 2.0
    k2: float = 2.0
    linear_gain: float = 1.0  # c
    switching_gain: float = 1.0  # a
    switching: Switching = Switching.ARCTAN
    switching_width: float = 1.0
    guards: Guards = field(default_factory=Guards)

    def __post_init__(self) -> None:
        check_gains(k1=self.k1, k2=self.k2, switching_width=self.switching_width)
        if not (math.isfinite(self.linear_gain) and self.linear_gain >= 0.0):
            raise InvalidValueError("linear_gain", self.linear_gain, ">= 0")
        if not (math.isfinite(self.switching_gain) and self.switching_gain >= 0.0):
            raise InvalidValueError("switching_gain", self.switching_gain, ">= 0")
        if self.linear_gain == 0.0 and self.switching_gain == 0.0:
            raise InvalidValueError(
                "switching_gain", 0.0, "> 0 when linear_gain is 0 (φ(r) must not vanish)"
            )

    def phi_function(self) -> Callable[[float, float], tuple[float, float]]:
        """φ(r) = c·r + a·s(r) of r = [r1, r2], component by component, as a function of
        (r1, r2) (bound once by the controller; :meth:`Switching.closure`)."""
        return self.switching.closure(
            self.switching_width,
            "r1, r2",
            "c * r1 + a * S(r1), c * r2 + a * S(r2)",
            c=self.linear_gain,
            a=self.switching_gain,
        )

    def phi(self, r1: float, r2: float) -> tuple[float, float]:
        """φ(r) (:meth:`phi_function`)."""
        return self.phi_function()(r1, r2)


class SlidingModeController(SettingsController):
    """C2 (4.24): u_k = g⁻¹(·)[-F̈^d + (∂g1/∂γ η̇ + ∂g1/∂l l̇)V_k - f1 ϖ_j - f2 ϖ̇_j
    - Kė - φ(r)], r = ė + Ke (4.22), giving ṙ = -φ(r) (4.27).

    Needs the leader's velocity ϖ_j and acceleration ϖ̇_j (communicated).
    """

    leader_input: ClassVar[type] = VehicleState
    output_kind: ClassVar[OutputKind] = OutputKind.EXTENDED
    setpoint_input: ClassVar[type] = FormationSetpoint
    name: ClassVar[str] = "C2"

    settings_type = SlidingModeSettings
    settings: SlidingModeSettings

    def __init__(self, settings: SlidingModeSettings | None = None) -> None:
        super().__init__(settings)
        st = self.settings  # frozen: what a step reads of it, bound once (φ built once)
        self._law = (st.guards, st.k1, st.k2, st.phi_function())

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: VehicleState,
        setpoint: FormationSetpoint,
        memory: None = None,
    ) -> ControllerStep:
        guards, k1, k2, phi = self._law
        vj, wj = leader.speed_mps, leader.turn_rate_rad_s
        l, _, _, v, e1, e2, ed1, ed2, ldot, etadot, flags, sg, cg, se, ce = error_state(
            own, leader.north_m, leader.east_m, leader.heading_rad, setpoint, guards, vj, wj
        )
        # (4.21) without g·u and F̈^d: T = -[..]V_k + f1 ϖ_j + f2 ϖ̇_j ;  ë = F̈^d + T + g u
        t1, t2 = sliding_terms_sc(
            l, sg, cg, se, ce, v, vj, wj, leader.speed_rate_mps2, leader.turn_accel_rad_s2,
            ldot, etadot,
        )  # fmt: skip
        r1 = ed1 + k1 * e1
        r2 = ed2 + k2 * e2
        phi1, phi2 = phi(r1, r2)
        w1 = -setpoint.range_accel_mps2 - t1 - k1 * ed1 - phi1
        w2 = -setpoint.bearing_accel_rad_s2 - t2 - k2 * ed2 - phi2
        return finish(g_solve_sc(l, sg, cg, v, w1, w2), flags, _INFO, (e1, e2, ed1, ed2, r1, r2))


_INFO = StepInfo.named("e1", "e2", "e1_dot", "e2_dot", "r1", "r2")
