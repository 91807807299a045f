"""A vehicle profile's speed channel as a linear block, for `uavform tune` (uavform/tuning.py):
the first-order lag of (4.3), or the TECS-like energy mode, times the resonance and delay
its measured frequency response adds (the profile's ``speed_response``, `uavform identify
--sine-dwells`).  Pure."""

from __future__ import annotations

import functools

import control
import numpy as np

from uavform.frequency_response import ResonanceFit, ResponsePoint, fit_resonance
from uavform.profile import SpeedModel
from uavform.state_space_blocks import NO_DELAY_S, PADE_ORDER, Block, lag, transfer
from uavform.step_response import energy_mode_tf


@functools.lru_cache(maxsize=16)
def speed_resonance(speed: SpeedModel, response: tuple[ResponsePoint, ...]) -> ResonanceFit | None:
    """What a profile's measured speed response adds to its speed model
    (:func:`uavform.frequency_response.fit_resonance`); None: fewer than 3 points."""
    return fit_resonance(speed, response) if len(response) >= 3 else None


def speed_channel(speed: SpeedModel, response: tuple[ResponsePoint, ...] = ()) -> Block:
    """The profile's speed channel from the delayed command to V, small signals (its rate
    limits left out): first order (4.3), or the TECS-like (k s²/ω² + 1)/((τ s + 1)(s²/ω² +
    2ζ s/ω + 1)) (:func:`uavform.step_response.energy_mode_tf`); with a measured
    ``response`` (≥ 3 points), times the resonance ω_r²/(s² + 2ζ_r ω_r s + ω_r²) and the
    delay (a Padé approximant) that :func:`speed_resonance` fits to it."""
    res = speed_resonance(speed, response)
    if not speed.has_mode and res is None:
        return lag(speed.tau_s, speed.gain, "Vc_d", "V")
    if speed.has_mode:
        num, den = energy_mode_tf(
            speed.tau_s, speed.mode_freq_rad_s, speed.mode_damping, speed.mode_zero_gain
        )
    else:
        num, den = np.array([speed.gain]), np.array([speed.tau_s, 1.0])
    if res is None:
        return transfer(num, den, "Vc_d", "V")
    w, z = res.freq_rad_s, res.damping
    num, den = np.polymul(num, [w * w]), np.polymul(den, [1.0, 2.0 * z * w, w * w])
    if res.delay_s >= NO_DELAY_S:
        pn, pd = control.pade(res.delay_s, PADE_ORDER)
        num, den = np.polymul(num, pn), np.polymul(den, pd)
    return transfer(num, den, "Vc_d", "V")
