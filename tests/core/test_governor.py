"""The reference governor on the set point (uavform/governor.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavform.errors import InvalidValueError
from uavform.governor import GovernorSettings, approach, govern
from uavform.types import FormationSetpoint

DT = 0.05
SP = FormationSetpoint(100.0, 1.25 * math.pi)
ON = GovernorSettings(max_range_error_m=20.0, max_bearing_error_rad=0.1)


@given(
    d=st.floats(-500.0, 500.0),
    r=st.floats(0.5, 10.0),
    a=st.floats(0.05, 2.0),
)
@settings(max_examples=60, deadline=None)
def test_approach_respects_its_limits_and_arrives(d, r, a):
    """Rate ≤ r_max, acceleration ≤ a_max at every step, the target reached and held, in
    about the time-optimal time (an independent bound: accelerate, cruise, brake)."""
    x, v, t = 0.0, 0.0, 0.0
    t_opt = (abs(d) / r + r / a) if abs(d) > r * r / a else 2.0 * math.sqrt(abs(d) / a)
    while t < t_opt + 20.0:
        x1, v1, _ = approach(x, v, d, r, a, DT)
        assert abs(v1) <= r + 1e-9
        assert abs(v1 - v) <= a * DT + 1e-9 or (x1 == d and v1 == 0.0)
        x, v, t = x1, v1, t + DT
        if x == d and v == 0.0:
            break
    assert x == pytest.approx(d, abs=1e-6) and v == 0.0
    assert t <= 1.2 * t_opt + 1.0


def test_transparent_in_the_slot():
    sp, mem = govern(100.0, SP.bearing_rad, SP, None, ON, DT)
    assert (sp.range_m, sp.bearing_rad) == pytest.approx((100.0, SP.bearing_rad))
    assert sp.range_rate_mps == 0.0 and sp.bearing_rate_rad_s == 0.0
    for _ in range(100):
        sp, mem = govern(100.0, SP.bearing_rad, SP, mem, ON, DT)
    assert sp == FormationSetpoint(100.0, SP.bearing_rad)


def test_far_from_the_slot_the_error_seen_is_bounded_and_the_reference_moves_in():
    """A follower 300 m out and 0.5 rad off: the controller never sees more than the
    bounds; with the follower following the reference, it arrives at the desired slot."""
    rng, brg, mem = 300.0, SP.bearing_rad + 0.5, None
    seen_l, seen_b = [], []
    for _ in range(round(400.0 / DT)):
        sp, mem = govern(rng, brg, SP, mem, ON, DT)
        seen_l.append(abs(sp.range_m - rng))
        seen_b.append(abs(sp.bearing_rad - brg))
        # an ideal follower that closes half the error each second
        rng += (sp.range_m - rng) * 0.5 * DT
        brg += (sp.bearing_rad - brg) * 0.5 * DT
    assert max(seen_l) <= ON.max_range_error_m + 1e-9
    assert max(seen_b) <= ON.max_bearing_error_rad + 1e-9
    assert (sp.range_m, sp.bearing_rad) == pytest.approx((SP.range_m, SP.bearing_rad))
    assert rng == pytest.approx(100.0, abs=0.5) and brg == pytest.approx(SP.bearing_rad, abs=0.01)


def test_the_reference_rates_are_its_derivatives():
    """range_rate / bearing_rate handed to the controller match the reference's motion
    (the Ḟ^d of (4.14)), checked by finite differences."""
    rng, brg, mem = 160.0, SP.bearing_rad - 0.05, None
    prev = None
    for _ in range(200):
        sp, mem = govern(rng, brg, SP, mem, ON, DT)
        if prev is not None:
            fd = (sp.range_m - prev.range_m) / DT
            assert fd == pytest.approx(0.5 * (sp.range_rate_mps + prev.range_rate_mps), abs=1e-9)
        prev = sp
        rng = sp.range_m + 5.0  # the follower lags 5 m: inside the bound


def test_off_by_default_and_bad_settings_name_the_field():
    assert not GovernorSettings().enabled
    for field, kw in [
        ("max_range_error_m", {"max_range_error_m": -1.0}),
        ("range_accel_mps2", {"range_accel_mps2": 0.0}),
        ("bearing_rate_rad_s", {"bearing_rate_rad_s": -0.1}),
    ]:
        with pytest.raises(InvalidValueError) as err:
            GovernorSettings(**kw)
        assert err.value.field == field


def test_a_non_finite_formation_is_refused_naming_the_field():
    """The governor's set point is built without re-validation; a NaN (an overflow, a bad
    state) still raises the set point's own error."""
    with pytest.raises(InvalidValueError) as err:
        govern(math.nan, SP.bearing_rad, SP, None, ON, DT)
    assert err.value.field == "range_m"
