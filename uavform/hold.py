"""From a controller's output to a :class:`~uavform.types.HoldCommand` within limits.

C1-C3 output u_k = [V̇_k, ω_k] for the dynamically extended system (4.12): the speed
channel is a *rate*.  The mapping closes the dynamic extension with an integrator

    V_ref ← clip(V_ref + V̇_k·δT, V_min, V_max)      (clamped: no wind-up)
    V_c   = clip(V_ref + τ̂_v·V̇_k, V_min, V_max)     (lead for the autopilot's lag (4.3))
    ω_c   = clip(ω_k, ±ω_max)

``tau_speed_s`` (τ̂_v) is the speed time constant the mapping assumes of the autopilot;
with τ̂_v equal to the true τ_v the speed channel realises V̇_k exactly whenever no limit
is active.  The integrator is also pulled towards the measured speed with time constant
``speed_ref_bleed_s`` so that, when the autopilot cannot follow (a gain error, a rate
limit, a refused command), V_ref cannot drift away from reality.

The MPC family outputs velocities [v, ω]: they are clipped and sent as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uavform.controllers.base import ExtendedInput, VelocityInput
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand, Saturation, VehicleLimits, VehicleState, require_finite


@dataclass(frozen=True, slots=True)
class HoldMappingSettings:
    """How controller outputs become hold commands (see module docstring)."""

    tau_speed_s: float = 0.0
    speed_ref_bleed_s: float = 0.0  # 0 = off
    tau_turn_s: float = 0.0
    turn_rate_gain: float = 0.0
    speed_gain: float = 0.0
    turn_filter_s: float = 0.05

    def __post_init__(self) -> None:
        require_finite(self)
        for name in ("tau_speed_s", "speed_ref_bleed_s", "tau_turn_s", "turn_rate_gain", "speed_gain", "turn_filter_s"):
            if getattr(self, name) < 0.0:
                raise InvalidValueError(name, getattr(self, name), ">= 0")


@dataclass(frozen=True, slots=True)
class HoldMemory:
    """The dynamic extension's integrator state V_ref."""

    speed_ref_mps: float
    turn_des_rad_s: float = 0.0
    turn_des_rate_rad_s2: float = 0.0


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class HoldMapper:
    """Maps controller outputs to hold commands for one vehicle (pure ``map``)."""

    def __init__(
        self, limits: VehicleLimits, dt_s: float, settings: HoldMappingSettings | None = None
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise InvalidValueError("dt_s", dt_s, "a finite number > 0")
        self.limits = limits
        self.dt_s = dt_s
        self.settings = settings or HoldMappingSettings()

    def reset(self, own: VehicleState) -> HoldMemory:
        lim = self.limits
        return HoldMemory(
            _clip(own.speed_mps, lim.min_speed_mps, lim.max_speed_mps), own.turn_rate_rad_s
        )

    def map(
        self,
        output: ExtendedInput | VelocityInput,
        own: VehicleState,
        alt_cmd_m: float,
        memory: HoldMemory,
    ) -> tuple[HoldCommand, HoldMemory, Saturation]:
        lim = self.limits
        vmin, vmax, wmax = lim.min_speed_mps, lim.max_speed_mps, lim.max_turn_rate_rad_s
        if isinstance(output, VelocityInput):
            v_want, w_want = output.speed_mps, output.turn_rate_rad_s
            vc = _clip(v_want, vmin, vmax)
            new_memory = HoldMemory(vc)
        else:
            st = self.settings
            a = output.speed_rate_mps2
            w_want = output.turn_rate_rad_s
            ref = memory.speed_ref_mps + a * self.dt_s
            if st.speed_ref_bleed_s > 0.0:
                ref += (own.speed_mps - ref) * min(1.0, self.dt_s / st.speed_ref_bleed_s)
            ref = _clip(ref, vmin, vmax)
            v_want = ref + st.tau_speed_s * a + st.speed_gain * (ref - own.speed_mps)
            vc = _clip(v_want, vmin, vmax)
            wd = _clip(w_want, -wmax, wmax)
            raw = (wd - memory.turn_des_rad_s) / self.dt_s
            f = min(1.0, self.dt_s / st.turn_filter_s) if st.turn_filter_s > 0 else 1.0
            wdot = memory.turn_des_rate_rad_s2 + f * (raw - memory.turn_des_rate_rad_s2)
            w_want = wd + st.tau_turn_s * wdot + st.turn_rate_gain * (wd - own.turn_rate_rad_s)
            new_memory = HoldMemory(ref, wd, wdot)
        wc = _clip(w_want, -wmax, wmax)
        sat = Saturation(speed=vc != v_want, turn_rate=wc != w_want)
        return HoldCommand(vc, wc, alt_cmd_m), new_memory, sat
