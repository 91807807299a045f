"""Frequency response of a holding-mode channel from sine dwells (issue 8): the complex gain
y/u at each dwell's frequency, and a fit of the TECS-like speed model to those points.

A step test shows how a channel settles; a formation loop closes at 0.2-0.5 Hz, where a
real TECS answers a ±0.5 m/s speed command with ±1.1 m/s and 110-140° of lag (ArduPlane
SITL, docs/flight.md) — a resonance the step-fitted model of
:mod:`uavform.identification_tecs` does not have.  Pure computation.

- :func:`sine_gain`: the fundamental of u and y over a window by least squares (a sine, a
  cosine, an offset and a linear drift per signal), their ratio — exact for a linear
  system in steady state, insensitive to a trim offset and a slow drift.
- :func:`speed_model_response`: G(jω) of the speed channel a profile describes, a pure
  delay e^{−jωd} after it; :func:`fit_resonance` what measured points add to it — a
  second-order resonance and a delay (on real ArduPlane SITL at ±0.2 m/s: 0.76 Hz, ζ 0.1,
  35 ms), the small-signal plant ``uavform tune`` then closes its loops around.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uavform.errors import InvalidValueError
from uavform.types import require_finite

#: fewest whole periods a dwell's window must span for its fundamental to be trusted
MIN_CYCLES = 2.0


@dataclass(frozen=True, slots=True)
class ResponsePoint:
    """y/u at ``freq_hz``: ``gain`` |y/u| and ``phase_rad`` ∠(y/u) wrapped to (−π, π],
    ``coherence`` the share of y's variance (offset and drift removed) the fundamental
    explains (1 = a clean sine), ``input_amplitude`` u's (a rate-limited channel's answer
    depends on it: a sine of amplitude A at f asks for 2πf·A)."""

    freq_hz: float
    gain: float
    phase_rad: float
    coherence: float
    input_amplitude: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self)
        if not self.freq_hz > 0.0:
            raise InvalidValueError("freq_hz", self.freq_hz, "> 0")
        if not self.gain >= 0.0:
            raise InvalidValueError("gain", self.gain, ">= 0")
        if not -math.pi <= self.phase_rad <= math.pi:
            raise InvalidValueError("phase_rad", self.phase_rad, "within [-π, π]")
        if not 0.0 <= self.coherence <= 1.0:
            raise InvalidValueError("coherence", self.coherence, "within [0, 1]")
        if not self.input_amplitude >= 0.0:
            raise InvalidValueError("input_amplitude", self.input_amplitude, ">= 0")

    @property
    def complex_gain(self) -> complex:
        return self.gain * complex(math.cos(self.phase_rad), math.sin(self.phase_rad))


def _fundamental(t: np.ndarray, x: np.ndarray, freq_hz: float) -> tuple[complex, float]:
    """The phasor a of x ≈ Re(a e^{jωt}) + c0 + c1 t, and the share of x's detrended
    variance it explains."""
    w = 2.0 * math.pi * freq_hz
    tc = t - t.mean()
    basis = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t), tc])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    trend = basis[:, 2:] @ coef[2:]
    rest = x - trend
    var = float(np.mean(rest**2))
    fitted = basis[:, :2] @ coef[:2]
    share = float(np.mean(fitted**2)) / var if var > 0.0 else 0.0
    return complex(coef[0], -coef[1]), min(max(share, 0.0), 1.0)


def sine_gain(t_s: Sequence[float], u: Sequence[float], y: Sequence[float], freq_hz: float):
    """y/u at ``freq_hz`` from a sine dwell sampled at ``t_s`` (any grid, at least
    :data:`MIN_CYCLES` periods; the window should start after the transient).  Returns a
    :class:`ResponsePoint`."""
    t, uu, yy = (np.asarray(a, float) for a in (t_s, u, y))
    if not (t.ndim == 1 and t.shape == uu.shape == yy.shape):
        raise InvalidValueError("u, y", f"shapes {uu.shape}, {yy.shape}", f"{t.shape} as t_s")
    if not (math.isfinite(freq_hz) and freq_hz > 0.0):
        raise InvalidValueError("freq_hz", freq_hz, "a finite frequency > 0")
    if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0.0):
        raise InvalidValueError("t_s", "not increasing", "finite, strictly increasing times")
    if (t[-1] - t[0]) * freq_hz < MIN_CYCLES:
        span = f"{t[-1] - t[0]:.3g} s"
        raise InvalidValueError("t_s", span, f">= {MIN_CYCLES:g} periods of {freq_hz:g} Hz")
    for name, a in (("u", uu), ("y", yy)):
        if not np.all(np.isfinite(a)):
            raise InvalidValueError(name, "non-finite samples", "finite samples")
    pu, _ = _fundamental(t, uu, freq_hz)
    py, share = _fundamental(t, yy, freq_hz)
    if abs(pu) <= 1e-9 * max(float(np.max(np.abs(uu))), 1.0):
        raise InvalidValueError("u", "no component at the frequency", f"a sine at {freq_hz:g} Hz")
    g = py / pu
    return ResponsePoint(freq_hz, abs(g), math.atan2(g.imag, g.real), share, abs(pu))


def speed_model_response(speed: object, freq_hz: np.ndarray | float, delay_s: float = 0.0):
    """G(jω) of a profile's speed channel (a :class:`~uavform.profile.SpeedModel`; its
    rates ignored: small signals) times e^{−jω·delay_s} — first order with dead time, or
    the TECS-like (k s²/ω² + 1)/((τ s + 1)(s²/ω² + 2ζ s/ω + 1))."""
    from uavform.step_response import energy_mode_tf

    s = 2j * math.pi * np.asarray(freq_hz, float)
    if speed.has_mode:
        num, den = energy_mode_tf(
            speed.tau_s, speed.mode_freq_rad_s, speed.mode_damping, speed.mode_zero_gain
        )
        g = np.polyval(num, s) / np.polyval(den, s)
    else:
        g = speed.gain / (speed.tau_s * s + 1.0) * np.exp(-s * speed.dead_time_s)
    return g * np.exp(-s * delay_s)


@dataclass(frozen=True, slots=True)
class ResonanceFit:
    """What the measured points add to a profile's speed model: a second-order factor
    ω_r²/(s² + 2ζ_r ω_r s + ω_r²) and a pure delay d (:func:`fit_resonance`); ``rms`` the
    RMS of the complex log residual (log gain and phase, radians) at the points."""

    freq_rad_s: float
    damping: float
    delay_s: float
    rms: float


def resonance_response(freq_hz, freq_rad_s: float, damping: float, delay_s: float):
    """ω_r²/(s² + 2ζ_r ω_r s + ω_r²) · e^{−s d} at s = j2πf."""
    s = 2j * math.pi * np.asarray(freq_hz, float)
    w = freq_rad_s
    return w * w / (s * s + 2.0 * damping * w * s + w * w) * np.exp(-s * delay_s)


def _log_residual(ratio: np.ndarray, weight: np.ndarray) -> np.ndarray:
    return np.concatenate([weight * np.log(np.abs(ratio)), weight * np.angle(ratio)])


def fit_resonance(speed: object, points: Sequence[ResponsePoint]) -> ResonanceFit:
    """The resonance and delay that, after ``speed``'s model (:func:`speed_model_response`),
    best match ``points`` — least squares on log G (log gain and wrapped phase), each point
    weighted by its coherence; ω_r within 0.3-30 rad/s, ζ_r within 0.05-2, d within 0-1 s."""
    from scipy.optimize import least_squares

    if len(points) < 3:
        raise InvalidValueError("points", len(points), ">= 3 ResponsePoints (3 parameters)")
    f = np.array([p.freq_hz for p in points])
    meas = np.array([p.complex_gain for p in points]) / speed_model_response(speed, f)
    wt = np.sqrt(np.array([max(p.coherence, 0.0) for p in points]))

    def residual(x: np.ndarray) -> np.ndarray:
        model = resonance_response(f, math.exp(x[0]), x[1], x[2])
        return _log_residual(meas / model, wt)

    lb, ub = [math.log(0.3), 0.05, 0.0], [math.log(30.0), 2.0, 1.0]
    best = None
    for w0 in (1.0, 2.0, 3.0, 5.0, 10.0):
        for z0 in (0.2, 0.5, 1.0):
            r = least_squares(residual, [math.log(w0), z0, 0.05], bounds=(lb, ub))
            if best is None or r.cost < best.cost:
                best = r
    x = best.x
    rms = math.sqrt(2.0 * best.cost / (2 * len(points)))
    return ResonanceFit(math.exp(x[0]), float(x[1]), float(x[2]), rms)
