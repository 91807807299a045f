"""uavform.frequency_response: sine dwells against scipy's simulation of known systems."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from uavform.errors import InvalidValueError
from uavform.frequency_response import (
    ResponsePoint,
    fit_resonance,
    resonance_response,
    sine_gain,
    speed_model_response,
)
from uavform.profile import SpeedModel
from uavform.step_response import energy_mode_tf

TECS = SpeedModel(
    tau_s=0.22, dead_time_s=0.0, gain=1.0, rate_up_mps2=1.46, rate_down_mps2=0.82,
    rms_error_mps=0.0, mode_freq_rad_s=0.76, mode_damping=0.5, mode_zero_gain=2.2,
)  # fmt: skip
FIRST_ORDER = SpeedModel(tau_s=0.7, dead_time_s=0.3, gain=1.05, rms_error_mps=0.0)


def _dwell(num, den, f_hz, delay_s=0.0, dt=0.1, cycles=8, offset=20.0, noise=0.0, seed=0):
    """A ±0.5 sine through num/den (scipy.signal.lsim, exact for a linear input between
    samples), the output delayed by ``delay_s``; the first ``cycles`` periods, at least
    30 s, dropped (the mode's transient decays as e^{-ζω t}: 1e-5 after 30 s)."""
    settle = max(cycles / f_hz, 30.0)
    t = np.arange(0.0, settle + cycles / f_hz, dt)
    u = 0.5 * np.sin(2 * math.pi * f_hz * t)
    _, y, _ = signal.lsim((num, den), u, t, interp=True)
    y = np.interp(t - delay_s, t, y, left=0.0)
    y = y + offset + noise * np.random.default_rng(seed).standard_normal(t.size)
    keep = t >= settle
    return t[keep], u[keep] + offset, y[keep]


@pytest.mark.parametrize("f_hz", [0.1, 0.25, 0.47, 0.9])
def test_sine_gain_of_the_tecs_model_against_scipy(f_hz: float) -> None:
    num, den = energy_mode_tf(0.22, 0.76, 0.5, 2.2)
    t, u, y = _dwell(num, den, f_hz)
    p = sine_gain(t, u, y, f_hz)
    _, h = signal.freqs(num, den, worN=[2 * math.pi * f_hz])
    # lsim interpolates the samples linearly: that input's fundamental is the sine's times
    # sinc²(f δT) (a triangle kernel), with no phase shift
    foh = np.sinc(f_hz * 0.1) ** 2
    assert p.gain == pytest.approx(abs(h[0]) * foh, rel=2e-3)
    assert p.phase_rad == pytest.approx(np.angle(h[0]), abs=2e-3)
    assert p.coherence > 0.999


def test_sine_gain_sees_a_delay_an_offset_and_a_drift() -> None:
    f, d = 0.3, 0.4
    t, u, y = _dwell([1.0], [0.5, 1.0], f, delay_s=d, noise=0.02)
    y = y + 0.05 * (t - t[0])  # a slow drift of the trim
    p = sine_gain(t, u, y, f)
    w = 2 * math.pi * f
    h = 1.0 / (0.5j * w + 1.0) * np.exp(-1j * w * d)
    assert p.gain == pytest.approx(abs(h), rel=0.02)
    assert p.phase_rad == pytest.approx(np.angle(h), abs=0.02)
    assert 0.8 < p.coherence < 1.0  # the noise is not the fundamental


def test_speed_model_response_matches_scipy_freqs() -> None:
    f = np.array([0.05, 0.2, 0.45, 1.0])
    num, den = energy_mode_tf(0.22, 0.76, 0.5, 2.2)
    _, h = signal.freqs(num, den, worN=2 * math.pi * f)
    np.testing.assert_allclose(speed_model_response(TECS, f), h, rtol=1e-12)
    w = 2 * math.pi * f
    fo = 1.05 / (0.7j * w + 1.0) * np.exp(-0.3j * w)
    np.testing.assert_allclose(speed_model_response(FIRST_ORDER, f), fo, rtol=1e-12)
    np.testing.assert_allclose(
        speed_model_response(TECS, f, delay_s=0.5), h * np.exp(-0.5j * w), rtol=1e-12
    )


def test_fit_resonance_recovers_a_known_resonance_and_delay() -> None:
    """Points of the TECS model times a 0.76 Hz, ζ 0.1 resonance and a 35 ms delay (the
    values real ArduPlane SITL gave) give those back; resonance_response against the
    transfer function written out."""
    f = np.array([0.06, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0])
    w = 2 * math.pi * f
    res = 4.76**2 / ((1j * w) ** 2 + 2 * 0.097 * 4.76 * 1j * w + 4.76**2) * np.exp(-0.035j * w)
    np.testing.assert_allclose(resonance_response(f, 4.76, 0.097, 0.035), res, rtol=1e-12)
    g = speed_model_response(TECS, f) * res
    pts = [ResponsePoint(x, abs(v), float(np.angle(v)), 1.0) for x, v in zip(f, g, strict=True)]
    fit = fit_resonance(TECS, pts)
    assert fit.freq_rad_s == pytest.approx(4.76, rel=1e-4)
    assert fit.damping == pytest.approx(0.097, rel=1e-3)
    assert fit.delay_s == pytest.approx(0.035, abs=1e-4)
    assert fit.rms < 1e-6
    with pytest.raises(InvalidValueError, match="points"):
        fit_resonance(TECS, pts[:2])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"freq_hz": 0.0}, "freq_hz"),
        ({"freq_hz": math.nan}, "freq_hz"),
        ({"t_s": np.arange(0.0, 3.0, 0.1)}, "t_s"),  # under two periods of 0.3 Hz
        ({"u": np.full(200, 20.0)}, "u"),  # no sine in the command
        ({"y": np.r_[np.zeros(199), np.nan]}, "y"),
        ({"u": np.zeros(10)}, "u, y"),
    ],
)
def test_sine_gain_names_bad_input(kwargs: dict, field: str) -> None:
    t = np.arange(0.0, 20.0, 0.1)
    base = {"t_s": t, "u": np.sin(2 * math.pi * 0.3 * t), "y": np.sin(2 * math.pi * 0.3 * t)}
    base["freq_hz"] = 0.3
    base.update(kwargs)
    if "t_s" in kwargs:
        base["u"] = base["y"] = np.sin(base["t_s"])
    with pytest.raises(InvalidValueError) as e:
        sine_gain(base["t_s"], base["u"], base["y"], base["freq_hz"])
    assert e.value.field == field


def test_response_point_validates() -> None:
    with pytest.raises(InvalidValueError, match="gain"):
        ResponsePoint(0.3, -1.0, 0.0, 1.0)
    with pytest.raises(InvalidValueError, match="freq_hz"):
        ResponsePoint(0.0, 1.0, 0.0, 1.0)
