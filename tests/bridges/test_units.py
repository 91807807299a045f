"""Round trips of the MAVLink wire-unit conversions (bridges/mavlink/units.py)."""

import math

from hypothesis import given
from hypothesis import strategies as st

from bridges.mavlink import units


@given(st.floats(-180.0, 180.0))
def test_deg_e7_round_trip(deg):
    assert abs(units.deg_e7_to_deg(units.deg_to_deg_e7(deg)) - deg) <= 0.5e-7 + 1e-12


@given(st.integers(-1_800_000_000, 1_800_000_000))
def test_deg_e7_int_round_trip_exact(v):
    assert units.deg_to_deg_e7(units.deg_e7_to_deg(v)) == v


@given(st.floats(-300.0, 300.0))
def test_cm_s_round_trip(v):
    assert abs(units.cm_s_to_mps(units.mps_to_cm_s(v)) - v) <= 0.005 + 1e-12


@given(st.floats(-1e6, 1e6))
def test_mm_round_trip(v):
    assert abs(units.mm_to_m(units.m_to_mm(v)) - v) <= 0.0005 + 1e-9


@given(st.floats(-10.0, 10.0))
def test_cdeg_round_trip(rad):
    assert abs(units.cdeg_to_rad(units.rad_to_cdeg(rad)) - rad) <= math.radians(0.005) + 1e-12


@given(st.integers(0, 35999))
def test_heading_cdeg_round_trip_exact(c):
    rad = units.heading_cdeg_to_rad(c)
    assert rad is not None and 0.0 <= rad < 2 * math.pi
    assert units.rad_to_heading_cdeg(rad) == c


def test_heading_unknown_and_out_of_range():
    assert units.heading_cdeg_to_rad(units.UINT16_MAX) is None
    assert units.heading_cdeg_to_rad(36000) is None
    assert units.rad_to_heading_cdeg(-math.radians(1.0)) == 35900
    assert units.rad_to_heading_cdeg(2 * math.pi - 1e-9) == 0


@given(st.floats(-50.0, 50.0))
def test_deg_rad_round_trip_and_0_360(rad):
    assert math.isclose(units.deg_to_rad(units.rad_to_deg(rad)), rad, abs_tol=1e-12)
    d = units.heading_rad_to_deg_0_360(rad)
    assert 0.0 <= d < 360.0
    assert math.isclose(math.cos(math.radians(d)), math.cos(rad), abs_tol=1e-9)
    assert math.isclose(math.sin(math.radians(d)), math.sin(rad), abs_tol=1e-9)
