"""ArduPlane TECS's airspeed-demand rate limits as functions of the airspeed
(AP_TECS ``_update_speed_demand``, ArduPilot master): the demand slews up at most at
0.5·STĖ_max / TAS (STĖ_max = g·TECS_CLMB_MAX: half the climb energy rate, so ∝ 1/TAS), and
down at 0.9·STĖ_min / TAS_cruise (g·TECS_SINK_MIN) at and below the cruise airspeed, rising
linearly in TAS to 0.9·STĖ_neg_max / TAS_max (g·TECS_SINK_MAX) at the maximum airspeed.

Here the levels are what a vehicle's speed steps show about a reference airspeed (an
identified or fitted pair ``rate_up`` / ``rate_down``), and the shapes are AP_TECS's, so the
parameters are ratios: the reference airspeed, the cruise and maximum airspeeds and
TECS_SINK_MAX / TECS_SINK_MIN.  Airspeeds may be EAS or TAS alike (a constant EAS2TAS
scales every one of them).  Pure computation.
"""

from __future__ import annotations


def tecs_up_rate_mps2(speed_mps: float, rate_up_mps2: float, ref_speed_mps: float) -> float:
    """The up slew limit at ``speed_mps``: ``rate_up_mps2`` · ``ref_speed_mps`` / V (TECS's
    0.5·STĖ_max / TAS: a power); ``ref_speed_mps`` ≤ 0: ``rate_up_mps2``."""
    if ref_speed_mps <= 0.0:
        return rate_up_mps2
    return rate_up_mps2 * ref_speed_mps / max(speed_mps, 1.0)


def tecs_speed_rate_limits_mps2(
    speed_mps: float,
    rate_up_mps2: float,
    rate_down_mps2: float,
    ref_speed_mps: float,
    cruise_speed_mps: float,
    max_speed_mps: float,
    sink_max_over_min: float,
) -> tuple[float, float]:
    """(up, down) slew limits of the airspeed demand at airspeed ``speed_mps`` (both > 0).

    up = ``rate_up_mps2`` · ``ref_speed_mps`` / V (0.5·STĖ_max / TAS); down =
    ``rate_down_mps2`` for V ≤ ``cruise_speed_mps`` (0.9·STĖ_min / TAS_cruise), linear in V
    from there to ``rate_down_mps2`` · ``sink_max_over_min`` · cruise / max at
    ``max_speed_mps`` (0.9·STĖ_neg_max / TAS_max) and that above.  ``ref_speed_mps`` ≤ 0:
    the constant pair (no airspeed dependence)."""
    if ref_speed_mps <= 0.0:
        return rate_up_mps2, rate_down_mps2
    up = tecs_up_rate_mps2(speed_mps, rate_up_mps2, ref_speed_mps)
    if speed_mps <= cruise_speed_mps or max_speed_mps <= cruise_speed_mps:
        return up, rate_down_mps2
    at_max = rate_down_mps2 * sink_max_over_min * cruise_speed_mps / max_speed_mps
    p = min((speed_mps - cruise_speed_mps) / (max_speed_mps - cruise_speed_mps), 1.0)
    return up, rate_down_mps2 + p * (at_max - rate_down_mps2)
