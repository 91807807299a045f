"""The summary's acceptance metrics: RMS and max formation errors from the acquisition time
(``scenario.metrics_from_s``), checked against the log they summarise."""

from __future__ import annotations

import math

import pytest

from uavform.app import config
from uavform.app.runner import run
from uavform.oscillation import band_oscillation

CFG = config.resolve("thesis/ch4_c2_turns")


@pytest.mark.parametrize("t0", [0.0, 40.0])
def test_rms_and_max_errors_from_the_acquisition_time(t0):
    sc = config.load(
        CFG, ["scenario.duration_s=80.0", "scenario.control_period_s=0.05",
              f"scenario.metrics_from_s={t0}"],
    )  # fmt: skip
    res = run(sc)
    wing = res.followers["wing"].as_dict()
    rows = [r for r in res.rows if r[1] == "wing" and r[0] >= t0 - 1e-9]
    el = [r[14] for r in rows]
    eb = [r[15] for r in rows]
    assert wing["metrics_from_s"] == t0
    assert wing["rms_range_error_m"] == pytest.approx(math.sqrt(sum(e * e for e in el) / len(el)))
    assert wing["rms_bearing_error_rad"] == pytest.approx(
        math.sqrt(sum(e * e for e in eb) / len(eb))
    )
    assert wing["max_abs_range_error_m"] == pytest.approx(max(abs(e) for e in el))
    assert wing["max_abs_bearing_error_rad"] == pytest.approx(max(abs(e) for e in eb))


def test_acquisition_time_past_the_end_leaves_no_metrics_and_negative_is_refused():
    res = run(config.load(CFG, ["scenario.duration_s=5.0", "scenario.metrics_from_s=10.0"]))
    wing = res.followers["wing"].as_dict()
    assert math.isnan(wing["rms_range_error_m"]) and math.isnan(wing["max_abs_range_error_m"])
    with pytest.raises(config.ConfigError) as err:
        config.load(CFG, ["scenario.metrics_from_s=-1.0"])
    assert err.value.field == "scenario.metrics_from_s"


def test_oscillation_figures_are_those_of_the_logged_speed_and_turn_rate():
    """summary.json's speed and turn-rate oscillation (uavform.oscillation, from the
    acquisition time) is band_oscillation of the log's measured columns.  On the first-order
    model C1's acceptance flight has only its shaped turns' corners in the band (0.07 m/s;
    real ArduPlane SITL's speed cycle: 0.7-0.9 m/s); the thesis' unshaped step turns put
    their transients there (C2: 0.5 m/s) — the figure is the band's content, cycle or not."""
    sc = config.load(config.resolve("flight/arduplane_c1_turns"), ["scenario.duration_s=120"])
    res = run(sc)
    wing = res.followers["wing"].as_dict()
    rows = [r for r in res.rows if r[1] == "wing" and r[0] >= 20.0 - 1e-9]
    v_rms, v_hz = band_oscillation([r[6] for r in rows], 0.1)
    w_rms, w_hz = band_oscillation([r[7] for r in rows], 0.1)
    assert (wing["speed_oscillation_rms_mps"], wing["speed_oscillation_hz"]) == (v_rms, v_hz)
    assert (wing["turn_oscillation_rms_rad_s"], wing["turn_oscillation_hz"]) == (w_rms, w_hz)
    assert 0.0 < v_rms < 0.15 and 0.0 < w_rms < 0.01
    steps = run(config.load(CFG, ["scenario.duration_s=80.0", "scenario.metrics_from_s=20.0"]))
    assert steps.followers["wing"].as_dict()["speed_oscillation_rms_mps"] > 0.3


def test_the_turn_oscillation_shows_a_chatter_the_errors_hide():
    """C3's acceptance flight on the first-order model whose dead time (0.1 s) is shorter
    than the 0.37 s its predictor compensates: the turn command chatters between its limits
    at ≈ 2 Hz (measured 0.14 rad/s RMS, 66 % of the updates saturated) while the range and
    bearing errors still meet their targets (0.72 m, 0.020 rad) — the band to the Nyquist
    frequency shows it; at the matched dead time the turn rate is quiet (0.005 rad/s)."""
    cfg = config.resolve("flight/arduplane_c3_turns")
    fast = run(config.load(cfg, ["vehicles.wing.autopilot.dead_time_s=0.1"]))
    wing = fast.followers["wing"].as_dict()
    assert wing["rms_range_error_m"] < 1.0 and wing["rms_bearing_error_rad"] < 0.03
    assert wing["turn_oscillation_rms_rad_s"] > 0.05 and wing["turn_oscillation_hz"] > 1.5
    matched = run(config.load(cfg)).followers["wing"].as_dict()
    assert matched["turn_oscillation_rms_rad_s"] < 0.02
