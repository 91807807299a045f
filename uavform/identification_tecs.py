"""Identification of a TECS-like speed channel: ArduPlane's airspeed answers a step with
most of it at once, dips as the pitch loop trades the energy back for height, then creeps
to the rest over ~10 s — a first-order fit of that (:func:`~uavform.identification.
fit_first_order`) is slow and poor (τ ≈ 3.5 s, RMS ≈ 0.45 m/s on ArduPlane SITL), and a
hold mapping driven by it saturates the speed command.  Here the command slews at
≤ rate_up / rate_down into a demand d, and

    V = (k s²/ω² + 1) / ((τ s + 1)(s²/ω² + 2ζ s/ω + 1)) · d

(:func:`~uavform.step_response.simulate_energy_mode`), fitted by least squares over the
speed step records, each anchored at its trim before the step (its measured mean there: the
slow tail is the model's, not an offset's). The rates and τ are what a hold mapping needs
(the slew a speed correction gets, its lag); ω, ζ, k describe the energy exchange. Pure
computation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from uavform.errors import InvalidValueError
from uavform.identification import Channel, StepRecord, _validate
from uavform.step_response import simulate_energy_mode

#: start, lower and upper bounds of (rate_up, rate_down, τ, ω, ζ, k)
_START = (1.2, 0.8, 0.4, 0.66, 0.55, 2.5)
_LOWER = (0.05, 0.05, 0.01, 0.05, 0.05, 0.0)
_UPPER = (20.0, 20.0, 10.0, 10.0, 0.99, 20.0)


@dataclass(frozen=True, slots=True)
class EnergyModeFit:
    """The TECS-like speed channel (module docstring); rates in m/s², errors in m/s."""

    rate_up: float
    rate_down: float
    tau_s: float
    freq_rad_s: float
    damping: float
    zero_gain: float
    rms_error: float
    max_error: float
    samples: int
    #: the speed the up rate holds at (it scales as 1/V about it); 0: constant rates
    rate_ref_mps: float = 0.0

    def __post_init__(self) -> None:
        _validate(
            self,
            ("rate_up", "rate_down", "tau_s", "freq_rad_s"),
            (),
            ("zero_gain", "rms_error", "max_error", "rate_ref_mps"),
        )
        if not 0.0 < self.damping < 1.0:
            raise InvalidValueError("damping", self.damping, "within (0, 1)")


def pre_step_samples(record: StepRecord) -> int:
    """The samples before the record's first command change (its settled trim)."""
    change = np.flatnonzero(record.command != record.command[0])
    return int(change[0]) if change.size else record.t_s.size


def offset_response(
    p: Sequence[float], record: StepRecord, rate_ref_mps: float = 0.0
) -> np.ndarray:
    """simulate_energy_mode(record, *p) plus the record's trim offset (the mean of measured
    − model before the step): what the fit compares with the measurement."""
    z = simulate_energy_mode(record.t_s, record.command, *p, rate_ref_mps=rate_ref_mps)
    n = pre_step_samples(record)
    return z + float(np.mean(record.response[:n] - z[:n]))


def fit_energy_mode(
    records: StepRecord | Sequence[StepRecord], rate_ref_mps: float = 0.0
) -> EnergyModeFit:
    """Least-squares (rate_up, rate_down, τ, ω, ζ, k) over speed step records; with
    ``rate_ref_mps`` > 0 rate_up is the up rate at that speed, scaling as 1/V about it
    (TECS's 0.5·STĖ_max / TAS: the power it may put into speed), rate_down constant (TECS's
    below its cruise airspeed)."""
    if not rate_ref_mps >= 0.0:
        raise InvalidValueError("rate_ref_mps", rate_ref_mps, ">= 0 (0: constant rates)")
    recs = [records] if isinstance(records, StepRecord) else list(records)
    if not recs or any(r.channel is not Channel.SPEED for r in recs):
        raise InvalidValueError("records", len(recs), "one or more speed step records")

    def errors(p: np.ndarray) -> np.ndarray:
        return np.concatenate([offset_response(p, r, rate_ref_mps) - r.response for r in recs])

    sol = least_squares(errors, _START, bounds=(_LOWER, _UPPER))
    e = errors(sol.x)
    up, down, tau, w, z, k = (float(x) for x in sol.x)
    rms, worst = float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))
    return EnergyModeFit(up, down, tau, w, z, k, rms, worst, int(e.size), rate_ref_mps)


__all__ = ["EnergyModeFit", "fit_energy_mode", "offset_response", "pre_step_samples"]
