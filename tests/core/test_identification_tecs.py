"""The TECS-like speed channel: its exact simulation (uavform.step_response
.simulate_energy_mode) against scipy's lsim, and its fit (uavform.identification_tecs)
recovering a known channel from steps sampled as MAVLink telemetry is (0.08 / 0.12 s)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from uavform.errors import InvalidValueError
from uavform.identification import Channel, StepRecord
from uavform.identification_tecs import EnergyModeFit, fit_energy_mode
from uavform.step_response import simulate_energy_mode

#: (rate_up, rate_down, τ, ω, ζ, k): real ArduPlane SITL's, on ground speed
TRUE = (1.36, 0.82, 0.30, 0.76, 0.49, 2.21)


def rate_limited(t: np.ndarray, u: np.ndarray, up: float, down: float) -> np.ndarray:
    d, x = np.empty_like(u), u[0]
    for i in range(u.size):
        if i:
            h = t[i] - t[i - 1]
            x += min(max(u[i - 1] - x, -down * h), up * h)  # u held from its sample on
        d[i] = x
    return d


def lsim(t: np.ndarray, d: np.ndarray, p=TRUE) -> np.ndarray:
    _, _, tau, w, z, k = p
    den = np.polymul([tau, 1.0], [1.0 / w**2, 2.0 * z / w, 1.0])
    _, y, _ = signal.lsim(signal.lti([k / w**2, 0.0, 1.0], den), d - d[0], t - t[0])
    return y + d[0]


def steps(t: np.ndarray, v0: float = 20.0, dv: float = 3.0) -> np.ndarray:
    """v0, then v0 + dv from 2 s, back to v0 from 22 s (a step record's command)."""
    return np.where((t >= t[0] + 2.0) & (t < t[0] + 22.0), v0 + dv, v0)


def mavlink_grid(t0: float, t1: float) -> np.ndarray:
    """0.08 / 0.12 s alternating: the 25 Hz telemetry sampled at 0.1 s control instants."""
    out, t, k = [t0], t0, 0
    while t < t1:
        t += 0.08 if k % 2 == 0 else 0.12
        out.append(t)
        k += 1
    return np.round(np.array(out), 9)  # 22.0, not 21.999999999999996


def test_simulation_is_lsim_of_the_transfer_function():
    t = np.arange(0.0, 42.0, 0.1)
    u = steps(t)
    y = simulate_energy_mode(t, u, *TRUE)
    assert np.max(np.abs(y - lsim(t, rate_limited(t, u, *TRUE[:2])))) < 1e-9
    assert y[0] == 20.0 and abs(y[-1] - 20.0) < 0.05  # settled at both ends
    # the shape TECS has: most of the step in ~2 s, a dip, then an overshoot
    rise = y[(t > 2.0) & (t < 5.0)]
    assert rise.max() > 22.0 and y[(t > 4.0) & (t < 8.0)].min() < rise.max() - 0.3
    assert y[(t > 5.0) & (t < 22.0)].max() > 23.1


def test_simulation_on_an_uneven_grid_is_the_same_response():
    """On the 0.08 / 0.12 s grid: the same response as a fine even grid at those times
    (the slew ends between samples: the demand is exact at the samples)."""
    tc = mavlink_grid(0.0, 42.0)
    fine = np.round(np.arange(0.0, 42.0 + 1e-9, 0.004), 9)
    yc = simulate_energy_mode(tc, steps(tc), *TRUE)
    yf = simulate_energy_mode(fine, steps(fine), *TRUE)
    assert np.max(np.abs(yc - np.interp(tc, fine, yf))) < 0.01  # measured 0.0033 m/s


def test_the_fit_recovers_the_channel():
    """Up and down steps of 3 m/s on the telemetry grid, each with its own trim offset (a
    record's constant bias is not the model's), plus noise: the rates, ω, ζ, k within 3 %,
    τ within 0.05 s; RMS at the noise."""
    rng = np.random.default_rng(1)
    recs = []
    for t0, dv, bias in ((0.0, 3.0, 0.4), (50.0, -3.0, -0.2), (100.0, 2.0, 0.0)):
        t = mavlink_grid(t0, t0 + 42.0)
        u = steps(t, 20.0, dv)
        y = simulate_energy_mode(t, u, *TRUE) + bias + rng.normal(0.0, 0.02, t.size)
        recs.append(StepRecord(Channel.SPEED, t, u, y))
    fit = fit_energy_mode(recs)
    got = (fit.rate_up, fit.rate_down, fit.tau_s, fit.freq_rad_s, fit.damping, fit.zero_gain)
    for name, g, want in zip(("up", "down", "tau", "w", "zeta", "k"), got, TRUE, strict=True):
        if name == "tau":
            assert g == pytest.approx(want, abs=0.05), name
        else:
            assert g == pytest.approx(want, rel=0.03), name
    assert fit.rms_error < 0.03 and fit.samples == sum(r.t_s.size for r in recs)


def test_the_up_rate_scales_as_tecs_and_the_fit_recovers_it_at_its_reference():
    """With ``rate_ref_mps`` the demand's up slew is rate_up · ref / y at the speed flown
    (against the rate limit written out independently here), and a fit told the reference
    recovers rate_up there from steps about 17 and 26 m/s; the constant-rate fit of the same
    records cannot (it sees the faster and the slower slew averaged)."""
    t = np.arange(0.0, 42.0, 0.02)
    for v0 in (17.0, 26.0):
        u = steps(t, v0, 3.0)
        y = simulate_energy_mode(t, u, *TRUE, rate_ref_mps=20.0)
        d, x = np.empty_like(u), u[0]  # the slew at y of the previous sample
        for i in range(u.size):
            if i:
                h = t[i] - t[i - 1]
                x += min(max(u[i - 1] - x, -TRUE[1] * h), TRUE[0] * 20.0 / y[i - 1] * h)
            d[i] = x
        assert np.max(np.abs(y - lsim(t, d))) < 1e-6
    recs = []
    for t0, v0 in ((0.0, 17.0), (50.0, 26.0)):
        tt = mavlink_grid(t0, t0 + 42.0)
        u = steps(tt, v0, 3.0)
        recs.append(StepRecord(Channel.SPEED, tt, u, simulate_energy_mode(
            tt, u, *TRUE, rate_ref_mps=20.0)))  # fmt: skip
    fit = fit_energy_mode(recs, rate_ref_mps=20.0)
    assert fit.rate_ref_mps == 20.0
    assert fit.rate_up == pytest.approx(TRUE[0], rel=0.01)
    assert fit.rate_down == pytest.approx(TRUE[1], rel=0.01)
    assert fit.rms_error < 0.005
    assert fit_energy_mode(recs).rms_error > 2.0 * fit.rms_error
    with pytest.raises(InvalidValueError, match="rate_ref_mps"):
        fit_energy_mode(recs, rate_ref_mps=-1.0)


def test_bad_records_and_values():
    t = np.arange(0.0, 5.0, 0.1)
    turn = StepRecord(Channel.TURN_RATE, t, steps(t, 0.0, 0.1), steps(t, 0.0, 0.1), 20.0)
    with pytest.raises(InvalidValueError) as err:
        fit_energy_mode([turn])
    assert err.value.field == "records"
    with pytest.raises(InvalidValueError) as err:
        fit_energy_mode([])
    assert err.value.field == "records"
    with pytest.raises(InvalidValueError) as err:
        EnergyModeFit(1.0, 1.0, 0.3, 0.7, 1.0, 2.0, 0.1, 0.2, 10)
    assert err.value.field == "damping"
    with pytest.raises(InvalidValueError) as err:
        EnergyModeFit(0.0, 1.0, 0.3, 0.7, 0.5, 2.0, 0.1, 0.2, 10)
    assert err.value.field == "rate_up"
