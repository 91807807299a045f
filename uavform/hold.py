"""From a controller's output to a :class:`~uavform.types.HoldCommand` within limits.

C1-C3 output u_k = [V̇_k, ω_k] for the dynamically extended system (4.12): the speed
channel is a *rate*, the turn channel a turn rate.  The autopilot answers hold commands
with the lags of (4.3).  The mapping (docs/hold_mapping.md):

    V_ref ← clip(V_ref + V̇_k·δT, V_min, V_max)               dynamic-extension integrator,
                                                              clamped: no wind-up (V̇_k
                                                              first clipped to the rates the
                                                              autopilot can fly, if set)
    V_c   = clip(V_ref + τ̂_v·V̇_k + k_v·(V_ref - V), V_min, V_max)   lead for τ_v
    ω_d   = clip(ω_k, ±ω_max)
    ω_c   = clip(ω_d + τ̂_ω·ω̇_d + k_ω·(ω_d - ω), ±ω_max)      lead for τ_ω (ω̇_d: filtered
                                                              difference of ω_d)

τ̂_v, τ̂_ω are the autopilot time constants the mapping assumes (nominal values; the
closed loops tolerate τ_v ∈ [0.5, 2] s, τ_ω ∈ [0.25, 1] s with τ̂ = 1 s, 0.5 s).  With
τ̂ equal to the true τ and no limit active, the autopilot realises u_k exactly, so the
closed loop is the thesis' design loop.  ``speed_ref_bleed_s`` optionally pulls V_ref
towards the measured speed, for autopilots that cannot follow (gain error, refusal).

The MPC family outputs velocities [v, ω]: they are clipped and sent as they are.
Saturation is reported when the controller's demand could not be met: the integrator
or a command clipped.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from uavform.controllers.base import ExtendedInput, VelocityInput
from uavform.errors import InvalidValueError
from uavform.tecs import tecs_up_rate_mps2
from uavform.types import (
    HoldCommand,
    Saturation,
    VehicleLimits,
    VehicleState,
    all_finite,
    require_finite,
    trusted_constructor,
)


@dataclass(frozen=True, slots=True)
class HoldMappingSettings:
    """How controller outputs become hold commands (see module docstring)."""

    tau_speed_s: float = 0.0  # τ̂_v
    tau_turn_s: float = 0.0  # τ̂_ω
    speed_gain: float = 0.0  # k_v
    turn_rate_gain: float = 0.0  # k_ω
    turn_filter_s: float = 0.05  # time constant of the ω̇_d filter (0 = raw difference)
    speed_ref_bleed_s: float = 0.0  # 0 = off
    #: assumed autopilot dead time d̂ to compensate by prediction (uavform.prediction): the
    #: controller acts on the state predicted this far ahead; 0 = off
    dead_time_s: float = 0.0
    #: the speed channel's own dead time where it is longer than ``dead_time_s`` (the turn
    #: channel's): the predictor takes each channel's in-flight commands at its own dead
    #: time (uavform.prediction.channel_terms); 0 = ``dead_time_s`` for both
    speed_dead_time_s: float = 0.0
    #: the speed rates the autopilot can fly (ArduPlane TECS ≈ +1.2 / -0.8 m/s²): V̇_k is
    #: clipped to them before integration, so V_ref never runs ahead of the vehicle; 0 = off
    max_accel_mps2: float = 0.0
    max_decel_mps2: float = 0.0
    #: ``max_accel_mps2`` holds at this speed and scales as 1/V with the measured speed
    #: (TECS's up rate, :func:`uavform.tecs.tecs_up_rate_mps2`; a profile's
    #: ``speed.rate_ref_mps``); 0 = a constant clip
    accel_ref_mps: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self)
        for name in (
            "tau_speed_s",
            "tau_turn_s",
            "speed_gain",
            "turn_rate_gain",
            "turn_filter_s",
            "speed_ref_bleed_s",
            "dead_time_s",
            "speed_dead_time_s",
            "max_accel_mps2",
            "max_decel_mps2",
            "accel_ref_mps",
        ):
            if getattr(self, name) < 0.0:
                raise InvalidValueError(name, getattr(self, name), ">= 0")
        for name in ("dead_time_s", "speed_dead_time_s"):
            if getattr(self, name) > MAX_DEAD_TIME_S:
                raise InvalidValueError(
                    name, getattr(self, name),
                    f"at most {MAX_DEAD_TIME_S:g} s (autopilots show tenths of a second)",
                )  # fmt: skip
        if self.speed_dead_time_s > 0.0 and not (
            self.dead_time_s > 0.0 and self.speed_dead_time_s >= self.dead_time_s
        ):
            raise InvalidValueError(
                "speed_dead_time_s", self.speed_dead_time_s,
                f"0, or >= dead_time_s ({self.dead_time_s:g} s, the predicted horizon) with "
                "dead_time_s > 0",
            )  # fmt: skip


#: the largest dead time the predictor accepts (its queue holds d̂ / δT commands)
MAX_DEAD_TIME_S = 10.0


@dataclass(frozen=True, slots=True)
class HoldMemory:
    """The mapping's memory: the dynamic extension's integrator V_ref and the turn-rate
    demand ω_d with its filtered rate ω̇_d."""

    speed_ref_mps: float
    turn_des_rad_s: float = 0.0
    turn_des_rate_rad_s2: float = 0.0
    #: HoldMemory(...) unchecked (uavform.types.trusted_constructor)
    _trusted: ClassVar[Callable[..., HoldMemory]]


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


HoldMemory._trusted = staticmethod(trusted_constructor(HoldMemory))


def _result(
    vc: float, wc: float, alt_m: float, ref: float, wd: float, wdot: float
) -> tuple[HoldCommand, HoldMemory]:
    """HoldCommand(vc, wc, alt_m) and HoldMemory(ref, wd, wdot); a non-finite command (a
    controller's NaN) goes through the validating constructor, which names it."""
    cmd = (
        HoldCommand._trusted(vc, wc, alt_m)
        if all_finite(vc, wc, alt_m)
        else HoldCommand(vc, wc, alt_m)
    )
    return cmd, HoldMemory._trusted(ref, wd, wdot)


class HoldMapper:
    """Maps controller outputs to hold commands for one vehicle (pure ``map``)."""

    def __init__(
        self, limits: VehicleLimits, dt_s: float, settings: HoldMappingSettings | None = None
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise InvalidValueError("dt_s", dt_s, "a finite number > 0")
        self.limits = limits
        self.dt_s = dt_s
        self.settings = st = settings or HoldMappingSettings()
        # the per-step constants of ``map`` (its arithmetic, done once)
        self._bleed = min(1.0, dt_s / st.speed_ref_bleed_s) if st.speed_ref_bleed_s > 0.0 else 0.0
        self._turn_filter = min(1.0, dt_s / st.turn_filter_s) if st.turn_filter_s > 0.0 else 1.0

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
            wc = _clip(w_want, -wmax, wmax)
            sat = Saturation.of(vc != v_want, wc != w_want)
            cmd, mem = _result(vc, wc, alt_cmd_m, vc, wc, 0.0)
            return cmd, mem, sat
        st = self.settings
        dt = self.dt_s
        a = a_in = output.speed_rate_mps2
        a_max = st.max_accel_mps2
        if a_max > 0.0:
            if st.accel_ref_mps > 0.0:  # TECS's up rate at the speed flown
                a_max = tecs_up_rate_mps2(own.speed_mps, a_max, st.accel_ref_mps)
            if a > a_max:
                a = a_max
        if st.max_decel_mps2 > 0.0 and a < -st.max_decel_mps2:
            a = -st.max_decel_mps2
        ref = memory.speed_ref_mps + a * dt
        if st.speed_ref_bleed_s > 0.0:
            ref += (own.speed_mps - ref) * self._bleed
        ref_c = _clip(ref, vmin, vmax)
        v_want = ref_c + st.tau_speed_s * a + st.speed_gain * (ref_c - own.speed_mps)
        vc = _clip(v_want, vmin, vmax)
        # turn channel: ω_d (clipped) plus lead τ̂_ω·ω̇_d (filtered difference) plus an inner
        # proportional loop on the measured turn rate
        w_raw = output.turn_rate_rad_s
        wd = _clip(w_raw, -wmax, wmax)
        raw_rate = (wd - memory.turn_des_rad_s) / dt
        prev_rate = memory.turn_des_rate_rad_s2
        wdot = prev_rate + self._turn_filter * (raw_rate - prev_rate)
        w_want = wd + st.tau_turn_s * wdot + st.turn_rate_gain * (wd - own.turn_rate_rad_s)
        wc = _clip(w_want, -wmax, wmax)
        sat = Saturation.of(a != a_in or ref_c != ref or vc != v_want, wd != w_raw or wc != w_want)
        cmd, mem = _result(vc, wc, alt_cmd_m, ref_c, wd, wdot)
        return cmd, mem, sat
