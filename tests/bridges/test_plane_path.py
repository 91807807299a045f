"""The ArduPlane adapter's path estimate (bridges/mavlink/arduplane.py, PathEstimator): the
course and the bank's coordinated-turn rate replace ATTITUDE's skidding yaw and its yaw-mode
rates, with the steady turn rate corrected to the course's."""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from bridges.mavlink.arduplane import GRAVITY_MPS2, PathEstimator, PlaneTurnHold
from uavform.errors import InvalidValueError
from uavform.types import VehicleState, wrap_pi

K = 0.75


def _fly(est: PathEstimator, seconds: float, v: float, phi: float, gain: float, skid: float, p=0.0):
    """25 Hz ATTITUDE + GLOBAL_POSITION_INT of a plane whose course turns at
    gain · K g tan φ / v, its nose ``skid`` rad off the course and its yaw rate carrying a
    1 Hz, 0.03 rad/s yaw mode; returns [(decoded heading, course, refined state)]."""
    w_true = gain * K * GRAVITY_MPS2 * math.tan(phi) / v
    out = []
    for i in range(round(seconds * 25)):
        t = i / 25.0
        chi = wrap_pi(0.3 + w_true * t)
        wiggle = 0.03 * math.sin(2 * math.pi * t)
        yaw = wrap_pi(chi - skid + wiggle / (2 * math.pi))
        ms = round(t * 1000) + 1000
        att = mav.MAVLink_attitude_message(ms, phi, 0.0, yaw, p, 0.0, w_true + wiggle)
        gpi = mav.MAVLink_global_position_int_message(
            ms, 1, 1, 0, 0, round(100 * v * math.cos(chi)), round(100 * v * math.sin(chi)), 0, 0
        )
        for msg in (att, gpi):
            est.ingest(msg)
            decoded = VehicleState(ms * 1e-3, 0.0, 0.0, 100.0, yaw, v, w_true + wiggle)
            out.append((yaw, chi, est.refine(decoded, ms * 1e-3)))
    return w_true, out


@pytest.mark.parametrize("gain", [1.0, 0.93])
def test_course_and_bank_rate_replace_yaw_and_its_wiggle(gain):
    est = PathEstimator(PlaneTurnHold(turn_gain=K), rate_filter_tau_s=0.2)
    w_true, out = _fly(est, 20.0, 21.0, math.radians(15.0), gain, skid=0.03)
    late = [s for _, _, s in out[-250:]]  # the last 5 s
    # the heading is the course (not the skidding, wiggling yaw) to the velocity's resolution
    assert max(abs(wrap_pi(s.heading_rad - chi)) for _, chi, s in out[-250:]) < 2e-3
    # the turn rate: the course's (the trim takes out a wrong turn gain), without the wiggle
    assert all(abs(s.turn_rate_rad_s - w_true) < 2e-3 for s in late)
    assert max(abs(s.turn_accel_rad_s2) for s in late) < 5e-3
    assert all(s.speed_mps == 21.0 for s in late)  # the rest is as decoded


def test_the_trim_learns_only_while_the_roll_is_still():
    # the path's transient after a bank change is not a gain error
    est = PathEstimator(PlaneTurnHold(turn_gain=K), rate_filter_tau_s=0.2)
    _fly(est, 10.0, 21.0, math.radians(15.0), 0.9, skid=0.0, p=0.2)
    assert est.trim == 0.0


def test_slow_or_unknown_keeps_the_decoded_state():
    est = PathEstimator(PlaneTurnHold(turn_gain=K), rate_filter_tau_s=0.2)
    decoded = VehicleState(1.0, 0.0, 0.0, 0.0, 0.4, 2.0, 0.01)
    assert est.refine(decoded, 1.0) is decoded  # nothing ingested yet
    est.ingest(mav.MAVLink_attitude_message(1000, 0.1, 0.0, 0.4, 0.0, 0.0, 0.0))
    est.ingest(mav.MAVLink_global_position_int_message(1000, 1, 1, 0, 0, 200, 0, 0, 0))
    assert est.refine(decoded, 1.0) is decoded  # 2 m/s: below course_min_speed_mps


def test_settings_are_checked_by_name():
    with pytest.raises(InvalidValueError, match="trim_tau_s"):
        PlaneTurnHold(trim_tau_s=0.0)
    with pytest.raises(InvalidValueError, match="course_min_speed_mps"):
        PlaneTurnHold(course_min_speed_mps=math.nan)
