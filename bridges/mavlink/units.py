"""MAVLink wire units ↔ SI, converted only here (the edge).

MAVLink integer fields: latitude/longitude in degE7 (int32), speeds in cm/s (int16),
angles in centidegrees (cdeg, uint16 heading 0..35999, UINT16_MAX = unknown), altitudes and
distances in mm (int32).  Float fields (ATTITUDE, VFR_HUD) are already SI or degrees.
Every function here has an inverse with a round-trip test (tests/bridges/test_units.py).
"""

from __future__ import annotations

import math

from uavform.types import wrap_2pi

UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF
INT32_MAX = 0x7FFFFFFF

DEG_E7_PER_DEG = 1.0e7
CM_PER_M = 100.0
MM_PER_M = 1000.0
CDEG_PER_DEG = 100.0


def deg_e7_to_deg(value_deg_e7: int) -> float:
    """degE7 (int) → degrees."""
    return value_deg_e7 / DEG_E7_PER_DEG


def deg_to_deg_e7(value_deg: float) -> int:
    """degrees → degE7, rounded to the nearest integer (resolution 1e-7° ≈ 1.1 cm)."""
    return round(value_deg * DEG_E7_PER_DEG)


def cm_s_to_mps(value_cm_s: float) -> float:
    """cm/s → m/s."""
    return value_cm_s / CM_PER_M


def mps_to_cm_s(value_mps: float) -> int:
    """m/s → cm/s, rounded."""
    return round(value_mps * CM_PER_M)


def mm_to_m(value_mm: float) -> float:
    """mm → m."""
    return value_mm / MM_PER_M


def m_to_mm(value_m: float) -> int:
    """m → mm, rounded."""
    return round(value_m * MM_PER_M)


def cdeg_to_rad(value_cdeg: float) -> float:
    """centidegrees → radians."""
    return math.radians(value_cdeg / CDEG_PER_DEG)


def rad_to_cdeg(value_rad: float) -> int:
    """radians → centidegrees, rounded (not wrapped)."""
    return round(math.degrees(value_rad) * CDEG_PER_DEG)


def heading_cdeg_to_rad(value_cdeg: int) -> float | None:
    """A uint16 heading (cdeg, 0..35999) → radians in [0, 2π); None when unknown
    (UINT16_MAX) or out of range."""
    if value_cdeg == UINT16_MAX or not 0 <= value_cdeg < 36000:
        return None
    return cdeg_to_rad(value_cdeg)


def rad_to_heading_cdeg(value_rad: float) -> int:
    """radians → uint16 heading in cdeg, wrapped to [0, 36000)."""
    c = round(math.degrees(wrap_2pi(value_rad)) * CDEG_PER_DEG)
    return 0 if c >= 36000 else c


def deg_to_rad(value_deg: float) -> float:
    """degrees → radians."""
    return math.radians(value_deg)


def rad_to_deg(value_rad: float) -> float:
    """radians → degrees."""
    return math.degrees(value_rad)


def heading_rad_to_deg_0_360(value_rad: float) -> float:
    """radians → degrees in [0, 360) (what MAV_CMD_GUIDED_CHANGE_HEADING p2 accepts)."""
    d = math.degrees(wrap_2pi(value_rad))
    return 0.0 if d >= 360.0 else d
