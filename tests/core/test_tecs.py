"""uavform.tecs against AP_TECS's own formulas (``_update_speed_demand``), written out
independently here from its physical parameters."""

from __future__ import annotations

import numpy as np
import pytest

from uavform.tecs import tecs_speed_rate_limits_mps2

G = 9.80665
CLMB_MAX, SINK_MIN, SINK_MAX = 5.0, 2.0, 5.0  # plane.parm / AP_TECS defaults, m/s
CRUISE, V_MAX = 22.0, 30.0  # AIRSPEED_CRUISE, AIRSPEED_MAX


def _linear_interpolate(out_low, out_high, x, x_low, x_high):
    """AP_Math's linear_interpolate, either polarity."""
    if x_low > x_high:
        x_low, x_high, out_low, out_high = x_high, x_low, out_high, out_low
    if x <= x_low:
        return out_low
    if x >= x_high:
        return out_high
    return out_low + (x - x_low) / (x_high - x_low) * (out_high - out_low)


def _ap_tecs(tas: float) -> tuple[float, float]:
    vel_rate_max = 0.5 * CLMB_MAX * G / tas
    neg_max = 0.9 * SINK_MAX * G / V_MAX
    neg_cruise = 0.9 * SINK_MIN * G / CRUISE
    return vel_rate_max, _linear_interpolate(neg_max, neg_cruise, tas, V_MAX, CRUISE)


@pytest.mark.parametrize("ref", [15.0, 20.0, 26.0])
def test_the_law_is_ap_tecs_with_its_levels_at_a_reference_speed(ref: float) -> None:
    up_ref, _ = _ap_tecs(ref)
    down_cruise = 0.9 * SINK_MIN * G / CRUISE
    for v in np.linspace(8.0, 35.0, 271):
        up, down = tecs_speed_rate_limits_mps2(
            float(v), up_ref, down_cruise, ref, CRUISE, V_MAX, SINK_MAX / SINK_MIN
        )
        want_up, want_down = _ap_tecs(float(v))
        assert up == pytest.approx(want_up, rel=1e-12)
        assert down == pytest.approx(want_down, rel=1e-12)


def test_no_reference_speed_is_the_constant_pair() -> None:
    for v in (5.0, 20.0, 40.0):
        assert tecs_speed_rate_limits_mps2(v, 1.3, 0.8, 0.0, 22.0, 30.0, 2.5) == (1.3, 0.8)


def test_down_rate_is_continuous_at_the_cruise_and_maximum_speeds() -> None:
    def down(v: float) -> float:
        return tecs_speed_rate_limits_mps2(v, 1.3, 0.8, 20.0, 22.0, 30.0, 2.5)[1]

    assert down(22.0 - 1e-9) == pytest.approx(down(22.0 + 1e-9), abs=1e-8)
    assert down(30.0 - 1e-9) == pytest.approx(down(30.0 + 1e-9), abs=1e-8)
    assert down(30.0) == pytest.approx(0.8 * 2.5 * 22.0 / 30.0)
    assert down(10.0) == down(22.0) == 0.8
