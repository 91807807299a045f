"""The holding autopilot's inner loops driven by a *bank-angle* command instead of a
turn-rate command: what a MAVLink SITL plane needs, whose firmware emulation forms the
bank demand itself (ArduPlane's ``nav_roll_cd``, :mod:`sim.sitl.firmware.plane`).

:class:`BankHoldLaw` is :class:`~sim.jsbsim.autopilot.HoldAutopilotLaw` unchanged — the
same gains, limits and laws for the speed, altitude, bank and coordination loops — with
its turn-rate trim (the PI on the heading-rate error) and its speed priority switched off
(the firmware's TECS forms the speed and height demands) and the coordinated-turn rate of
the bank command as its turn-rate command: for ω_c = g·tan φ_c / V the law's
coordinated-turn feed-forward atan(ω_c·V/g) *is* φ_c, so the bank loop (PID on bank, 25°/s
slew, bank limit) flies φ_c and the rudder coordinates the turn at ω_c·cos φ.  Clipping
φ_c to the bank limit is the law's own turn-rate clip (g·tan φ_max / V).
"""

from __future__ import annotations

import math
from dataclasses import replace

from sim.jsbsim.autopilot import (
    GRAVITY_MPS2,
    AirframeLimits,
    AirframeSample,
    AutopilotGains,
    HoldAutopilotLaw,
    Surfaces,
)
from uavform.types import HoldCommand


class BankHoldLaw:
    """Bank-angle, airspeed and altitude holds on the surfaces (module doc)."""

    __slots__ = ("law",)

    def __init__(
        self,
        gains: AutopilotGains,
        limits: AirframeLimits,
        trim_throttle: float,
        trim_pitch_rad: float,
        trim_elevator: float,
    ) -> None:
        # no turn-rate trim; and no speed priority: the firmware emulation's TECS forms the
        # EAS and altitude demands (ArduPlane's energy manager), this law flies them
        inner = replace(
            gains, turn_p_rad_per_rad_s=0.0, turn_i_rad_per_rad=0.0, speed_priority_per_s=0.0
        )
        self.law = HoldAutopilotLaw(inner, limits, trim_throttle, trim_pitch_rad, trim_elevator)

    @property
    def limits(self) -> AirframeLimits:
        return self.law.limits

    @property
    def alt_ref_m(self) -> float | None:
        return self.law.alt_ref_m

    def reset(self, alt_m: float | None) -> None:
        self.law.reset(alt_m)

    def step(
        self,
        dt_s: float,
        s: AirframeSample,
        bank_rad: float,
        airspeed_mps: float,
        alt_m: float,
    ) -> Surfaces:
        """One update over ``dt_s``: bank ``bank_rad`` (clipped to the bank limit), true
        airspeed ``airspeed_mps`` (the law's speed hold), altitude ``alt_m``."""
        lim = self.law.limits.bank_limit_rad
        bank = min(max(bank_rad, -lim), lim)
        # the same V the law uses for its feed-forward: atan(ω_c·V/g) = bank exactly
        v = max(s.airspeed_mps, 1.0)
        w_c = GRAVITY_MPS2 * math.tan(bank) / v
        return self.law.step(dt_s, s, HoldCommand(airspeed_mps, w_c, alt_m))


__all__ = ["BankHoldLaw"]
