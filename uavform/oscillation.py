"""A signal's oscillation in a frequency band: its RMS there and its spectral peak (issue 8).

A follower on real ArduPlane SITL holds its slot while its airspeed limit-cycles at
0.4-0.5 Hz (RMS 0.7-0.9 m/s: TECS's resonance in the speed loop, docs/flight.md), its turn
rate rings at the airframe's 1 Hz, and C3 over-compensating a dead time chatters at 2 Hz
between its turn limits; none of it shows in the range and bearing errors.  A run's summary
reports the band of the follower's measured speed and turn rate from the acquisition time
(:data:`OSCILLATION_BAND_HZ`: from 0.25 Hz to the sampling's Nyquist frequency).

The figure is the band's content, whatever its cause: a leader's step manoeuvre puts its
follower's transient there as well (the thesis' C2 step turns: 0.5 m/s; the acceptance
flights' shaped turns on the first-order model: 0.07 m/s).

By Parseval, over N samples δT apart with DFT X_k: the band-passed signal's RMS is
√(2 Σ_band |X_k|²) / N (the bins strictly between 0 and the Nyquist frequency), the
periodogram's largest bin in the band its peak.  Pure computation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from uavform.errors import InvalidValueError

#: the band of the oscillation metrics (Hz): above the formation's manoeuvres and its
#: 0.2 Hz crossover, to the Nyquist frequency (the upper edge is capped there)
OSCILLATION_BAND_HZ = (0.25, math.inf)
#: fewest samples for a band figure (shorter: NaN); 20 s at 10 Hz
MIN_SAMPLES = 200


def band_oscillation(
    samples: Sequence[float], dt_s: float, band_hz: tuple[float, float] = OSCILLATION_BAND_HZ
) -> tuple[float, float]:
    """(RMS in ``band_hz``, frequency of the largest periodogram bin in it) of ``samples``
    taken every ``dt_s``; (NaN, NaN) for fewer than :data:`MIN_SAMPLES` samples or a band
    that holds no bin."""
    lo, hi = band_hz
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise InvalidValueError("dt_s", dt_s, "a finite number > 0")
    if not (0.0 <= lo < hi):
        raise InvalidValueError("band_hz", band_hz, "(lo, hi) with 0 <= lo < hi")
    n = len(samples)
    if n < MIN_SAMPLES:
        return math.nan, math.nan
    x = np.asarray(samples, dtype=float)
    spec = np.fft.rfft(x - x.mean())
    freq = np.fft.rfftfreq(n, dt_s)
    nyquist = 0.5 / dt_s
    sel = (freq >= lo) & (freq <= hi) & (freq > 0.0) & (freq < nyquist)
    if not sel.any():
        return math.nan, math.nan
    power = np.abs(spec[sel]) ** 2
    rms = math.sqrt(2.0 * float(power.sum())) / n
    return rms, float(freq[sel][int(np.argmax(power))])


__all__ = ["MIN_SAMPLES", "OSCILLATION_BAND_HZ", "band_oscillation"]
