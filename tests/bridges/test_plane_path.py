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


def _fly(
    est: PathEstimator, seconds: float, v: float, phi: float, gain: float, skid: float, p=0.0,
    course_extra=lambda t: 0.0,
):  # fmt: skip
    """25 Hz ATTITUDE + GLOBAL_POSITION_INT of a plane whose course turns at
    gain · K g tan φ / v (plus ``course_extra(t)``), its nose ``skid`` rad off the course and
    its yaw rate carrying a 1 Hz, 0.03 rad/s yaw mode; returns [(decoded heading, course,
    refined state)]."""
    w_true = gain * K * GRAVITY_MPS2 * math.tan(phi) / v
    out = []
    for i in range(round(seconds * 25)):
        t = i / 25.0
        chi = wrap_pi(0.3 + w_true * t + course_extra(t))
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


def _smooth_course(t: float, w: float) -> float:
    return wrap_pi(0.3 + w * t)


@pytest.mark.parametrize("tau", [2.0, 0.0])
def test_the_heading_follows_the_course_without_its_ringing(tau):
    """The course rings at 1 Hz by 0.02 rad (the yaw mode's side force) on a steady turn:
    the reported heading keeps the course's mean and passes a sixth of the ringing at
    τ = 2 s (the filter's low-pass, 0.08, plus what the trim learns from the course rate's
    ripple and ω̂ integrates); τ = 0 reports the course as it is."""
    est = PathEstimator(PlaneTurnHold(turn_gain=K, heading_filter_tau_s=tau), 0.2)
    ring = lambda t: 0.02 * math.sin(2 * math.pi * t)  # noqa: E731
    w_true, out = _fly(est, 30.0, 21.0, math.radians(15.0), 1.0, 0.03, course_extra=ring)
    # _fly's message times start at 1 s
    dev = [wrap_pi(s.heading_rad - _smooth_course(s.t_s - 1.0, w_true)) for _, _, s in out[-500:]]
    amp = 0.5 * (max(dev) - min(dev))
    assert abs(sum(dev) / len(dev)) < 1e-4  # no lag of the mean in the steady turn
    if tau == 0.0:
        assert amp == pytest.approx(0.02, rel=0.05)
    else:
        assert 0.02 / math.hypot(1.0, 2 * math.pi * tau) < amp < 0.02 / 4


def test_the_heading_converges_on_a_course_the_bank_does_not_explain():
    """A course step the bank does not explain (a gust of crosswind) reaches the heading
    within a few τ — through the filter and the trim, which learns the step's course rate
    (14 % overshoot) — and is kept."""
    tau, step_at = 2.0, 10.0
    est = PathEstimator(PlaneTurnHold(turn_gain=K, heading_filter_tau_s=tau), 0.2)
    step = lambda t: 0.1 if t >= step_at else 0.0  # noqa: E731
    w_true, out = _fly(est, step_at + 5 * tau + 0.5, 21.0, 0.0, 1.0, 0.0, course_extra=step)

    def seen(t: float) -> float:
        _, _, s = min(out, key=lambda o: abs(o[2].t_s - 1.0 - t))
        return wrap_pi(s.heading_rad - _smooth_course(t, w_true))

    assert seen(step_at - 0.1) == pytest.approx(0.0, abs=1e-3)
    assert 0.01 < seen(step_at + 0.2) < 0.05  # not at once
    assert seen(step_at + tau) > 0.08
    assert max(seen(step_at + 0.04 * i) for i in range(250)) < 0.12
    assert seen(step_at + 5 * tau) == pytest.approx(0.1, rel=0.05)


@pytest.mark.parametrize("bad", [-0.1, 31.0, math.nan])
def test_the_heading_filter_setting_is_checked(bad):
    with pytest.raises(InvalidValueError, match="heading_filter_tau_s"):
        PlaneTurnHold(heading_filter_tau_s=bad)
