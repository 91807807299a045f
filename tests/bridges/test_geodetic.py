"""Geodetic ↔ local NED round trips about a home (pymap3d)."""

import math

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridges.mavlink.geodetic import GeoPoint, LocalFrame
from uavform.errors import InvalidValueError

homes = st.builds(
    GeoPoint, st.floats(-80.0, 80.0), st.floats(-179.0, 179.0), st.floats(-100.0, 3000.0)
)
offsets = st.floats(-20_000.0, 20_000.0)


@settings(max_examples=60, deadline=None)
@given(homes, offsets, offsets, st.floats(-500.0, 2000.0))
def test_ned_round_trip(home, n, e, d):
    f = LocalFrame(home)
    back = f.to_ned(*f.from_ned(n, e, d))
    assert all(math.isclose(a, b, abs_tol=1e-3) for a, b in zip(back, (n, e, d), strict=True))


@settings(max_examples=60, deadline=None)
@given(homes, offsets, offsets, st.floats(-100.0, 2000.0))
def test_local_round_trip(home, n, e, alt):
    f = LocalFrame(home)
    lat, lon, alt_amsl = f.from_local(n, e, alt)
    assert math.isclose(alt_amsl - home.alt_amsl_m, alt, abs_tol=1e-9)
    back = f.to_local(lat, lon, alt_amsl)
    assert all(math.isclose(a, b, abs_tol=1e-3) for a, b in zip(back, (n, e, alt), strict=True))


def test_against_independent_small_offset_formula():
    # 1e-4 deg north at the equator is 11.0574 m (WGS-84 meridian radius 6335439 m)
    f = LocalFrame(GeoPoint(0.0, 10.0, 0.0))
    n, e, alt = f.to_local(1e-4, 10.0, 0.0)
    assert math.isclose(n, 6335439.327 * math.radians(1e-4), rel_tol=1e-5)
    assert abs(e) < 1e-6 and alt == 0.0
    # the tangent plane's "down" of a point 5 km away at home altitude is the curvature drop
    _, _, d = f.to_ned(*pymap3d.ned2geodetic(5000.0, 0.0, 0.0, 0.0, 10.0, 0.0)[:2], 0.0)
    assert math.isclose(d, 5000.0**2 / (2 * 6335439.0), rel_tol=0.01)


def test_home_validation():
    with pytest.raises(InvalidValueError, match="lat_deg"):
        GeoPoint(91.0, 0.0, 0.0)
    with pytest.raises(InvalidValueError, match="lon_deg"):
        GeoPoint(0.0, 181.0, 0.0)
    with pytest.raises(InvalidValueError, match="alt_amsl_m"):
        GeoPoint(0.0, 0.0, float("nan"))
