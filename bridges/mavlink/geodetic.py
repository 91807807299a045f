"""Geodetic (WGS-84 lat, lon, altitude AMSL) ↔ local NED about a configured home.

The geodesy is pymap3d's (``geodetic2ned`` / ``ned2geodetic``), not hand-written.  Two local
frames are offered:

* :meth:`LocalFrame.to_ned` — the exact tangent-plane NED of the world frame F_E (4.2.1);
  ``down_m`` includes the curvature drop (≈ d²/2R: 0.08 m at 1 km, 2 m at 5 km).
* :meth:`LocalFrame.to_local` — (north, east) of that tangent plane and ``alt_m`` = altitude
  above home's altitude (AMSL − home AMSL), which is what an autopilot's altitude hold flies
  and what ``HoldCommand.alt_m`` means.  This is the frame of :class:`VehicleState`.

Both have exact inverses (round trips tested to < 1 mm).
"""

from __future__ import annotations

import math

import pymap3d

from uavform.errors import InvalidValueError
from uavform.types import GeoPoint


class LocalFrame:
    """Conversions about one home (pymap3d, WGS-84 ellipsoid)."""

    def __init__(self, home: GeoPoint) -> None:
        self.home = home

    def to_ned(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float
    ) -> tuple[float, float, float]:
        """Geodetic → (north_m, east_m, down_m) of the tangent plane at home."""
        h = self.home
        n, e, d = pymap3d.geodetic2ned(
            lat_deg, lon_deg, alt_amsl_m, h.lat_deg, h.lon_deg, h.alt_amsl_m
        )
        return float(n), float(e), float(d)

    def from_ned(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(north_m, east_m, down_m) → (lat_deg, lon_deg, alt_amsl_m)."""
        h = self.home
        lat, lon, alt = pymap3d.ned2geodetic(
            north_m, east_m, down_m, h.lat_deg, h.lon_deg, h.alt_amsl_m
        )
        return float(lat), float(lon), float(alt)

    def to_local(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float
    ) -> tuple[float, float, float]:
        """Geodetic → (north_m, east_m, alt_m above home's altitude)."""
        n, e, _ = self.to_ned(lat_deg, lon_deg, alt_amsl_m)
        return n, e, alt_amsl_m - self.home.alt_amsl_m

    def from_local(self, north_m: float, east_m: float, alt_m: float) -> tuple[float, float, float]:
        """(north_m, east_m, alt_m above home) → (lat_deg, lon_deg, alt_amsl_m).

        The tangent-plane point (n, e) is projected onto the ellipsoid at home's altitude
        to get latitude/longitude (iterated so that ``to_local`` inverts it exactly)."""
        alt_amsl = self.home.alt_amsl_m + alt_m
        # the point (n, e, d) with d chosen so that its geodetic altitude is alt_amsl:
        # d ≈ curvature drop; two fixed-point iterations reach < 1e-6 m
        d = 0.0
        lat = lon = 0.0
        for _ in range(4):
            lat, lon, a = self.from_ned(north_m, east_m, d)
            d += a - alt_amsl
        lat, lon, _ = self.from_ned(north_m, east_m, d)
        if not (math.isfinite(lat) and math.isfinite(lon)):
            raise InvalidValueError("north_m/east_m", (north_m, east_m), "a finite local point")
        return lat, lon, alt_amsl
