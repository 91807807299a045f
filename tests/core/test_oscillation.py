"""A signal's oscillation in a band (uavform/oscillation.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from uavform.errors import InvalidValueError
from uavform.oscillation import MIN_SAMPLES, band_oscillation

DT = 0.1


def _t(n: int) -> np.ndarray:
    return np.arange(n) * DT


@pytest.mark.parametrize(("amp", "f0"), [(1.1, 0.46), (0.05, 1.0), (2.0, 0.26)])
def test_a_sine_in_the_band_beside_slow_manoeuvres(amp, f0):
    """A limit cycle of amplitude A on top of a trim, a slow manoeuvre (0.06 Hz)
    and a component above 1.5 Hz (3 Hz), all on bins: in 0.25-1.5 Hz RMS A/√2, peak at f0."""
    n = 1500  # bins of 1/150 Hz: 0.46 = 69/150
    t = _t(n)
    x = 20.0 + amp * np.sin(2 * np.pi * f0 * t + 0.3)
    x += 3.0 * np.sin(2 * np.pi * 0.06 * t) + 0.4 * np.sin(2 * np.pi * 3.0 * t)
    rms, peak = band_oscillation(x, DT, (0.25, 1.5))
    assert rms == pytest.approx(amp / math.sqrt(2.0), rel=1e-9)
    assert peak == pytest.approx(f0, abs=1e-12)
    # the summary's band runs to the Nyquist frequency: the 3 Hz component is in it
    rms, _ = band_oscillation(x, DT)
    assert rms == pytest.approx(math.sqrt(0.5 * amp**2 + 0.5 * 0.4**2), rel=1e-9)


def test_broadband_noise_against_a_butterworth_band_pass():
    """Noise: the band RMS against a time-domain band pass (scipy's 8th-order Butterworth,
    zero phase) of the same band — an independent computation, equal within its skirts."""
    rng = np.random.default_rng(7)
    x = rng.normal(0.0, 1.0, 20000)
    sos = signal.butter(8, (0.25, 1.5), btype="bandpass", fs=1 / DT, output="sos")
    ref = float(np.std(signal.sosfiltfilt(sos, x)))
    rms, peak = band_oscillation(x, DT, (0.25, 1.5))
    assert rms == pytest.approx(ref, rel=0.03)
    assert 0.25 <= peak <= 1.5
    # white noise of unit variance: the band holds (1.5 − 0.25) / 5 Hz of it
    assert rms == pytest.approx(math.sqrt(1.25 / 5.0), rel=0.03)


def test_short_records_and_bad_arguments():
    assert all(math.isnan(v) for v in band_oscillation([1.0] * (MIN_SAMPLES - 1), DT))
    assert band_oscillation([1.0] * MIN_SAMPLES, DT) == (0.0, pytest.approx(0.25, abs=0.05))
    with pytest.raises(InvalidValueError) as err:
        band_oscillation([0.0] * 300, 0.0)
    assert err.value.field == "dt_s"
    with pytest.raises(InvalidValueError) as err:
        band_oscillation([0.0] * 300, DT, (1.0, 0.5))
    assert err.value.field == "band_hz"
    # a band above the Nyquist frequency holds no bin
    assert all(math.isnan(v) for v in band_oscillation([0.0] * 300, DT, (6.0, 8.0)))
