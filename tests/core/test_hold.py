import math

import pytest

from uavform.controllers.base import ExtendedInput, VelocityInput
from uavform.errors import InvalidValueError
from uavform.hold import HoldMapper, HoldMappingSettings
from uavform.types import VehicleLimits, VehicleState

LIM = VehicleLimits(12.0, 35.0, 0.5)


def state(v=20.0, w=0.0):
    return VehicleState(0.0, 0.0, 0.0, 100.0, 0.0, v, w)


def test_speed_rate_is_integrated_with_lead():
    m = HoldMapper(LIM, 0.1, HoldMappingSettings(tau_speed_s=1.0))
    mem = m.reset(state())
    cmd, mem, sat = m.map(ExtendedInput(2.0, 0.1), state(), 150.0, mem)
    assert mem.speed_ref_mps == pytest.approx(20.2)
    assert cmd.speed_mps == pytest.approx(20.2 + 1.0 * 2.0)
    assert cmd.turn_rate_rad_s == pytest.approx(0.1) and cmd.alt_m == 150.0
    assert not sat.any


def test_no_windup_integrator_is_clamped():
    m = HoldMapper(LIM, 0.1)
    mem = m.reset(state())
    for _ in range(1000):  # push far beyond the limit
        cmd, mem, sat = m.map(ExtendedInput(50.0, 9.0), state(), 100.0, mem)
        assert LIM.min_speed_mps <= cmd.speed_mps <= LIM.max_speed_mps
        assert abs(cmd.turn_rate_rad_s) <= LIM.max_turn_rate_rad_s
    assert mem.speed_ref_mps == LIM.max_speed_mps and sat.speed and sat.turn_rate
    # one step of deceleration leaves the limit at once: no wind-up to unwind
    cmd, mem, _ = m.map(ExtendedInput(-10.0, 0.0), state(), 100.0, mem)
    assert cmd.speed_mps == pytest.approx(34.0)


def test_turn_lead_and_inner_gain():
    st = HoldMappingSettings(tau_turn_s=0.5, turn_rate_gain=1.0, turn_filter_s=0.0)
    m = HoldMapper(LIM, 0.1, st)
    mem = m.reset(state(w=0.0))
    cmd, mem, _ = m.map(ExtendedInput(0.0, 0.1), state(w=0.0), 100.0, mem)
    # ω_c = ω_d + τ̂·ω̇_d + k(ω_d - ω) = 0.1 + 0.5·1.0 + 1.0·0.1
    assert cmd.turn_rate_rad_s == pytest.approx(0.5)  # 0.7 clipped to the limit


def test_velocity_outputs_pass_through_clipped():
    m = HoldMapper(VehicleLimits(-4.0, 4.0, 0.8), 0.5)
    mem = m.reset(state(v=0.0))
    cmd, mem, sat = m.map(VelocityInput(-6.0, 0.2), state(v=0.0), 0.0, mem)
    assert cmd.speed_mps == -4.0 and cmd.turn_rate_rad_s == 0.2 and sat.speed


def test_settings_validation():
    with pytest.raises(InvalidValueError, match="tau_speed_s"):
        HoldMappingSettings(tau_speed_s=-1.0)
    with pytest.raises(InvalidValueError, match="dt_s"):
        HoldMapper(LIM, math.nan)


def test_speed_rate_limits_keep_the_integrator_with_the_vehicle():
    """An autopilot that can only accelerate at +1.2 / -0.8 m/s² (ArduPlane TECS): the
    demanded V̇ is clipped before integration, and that is reported as saturation."""
    st = HoldMappingSettings(max_accel_mps2=1.2, max_decel_mps2=0.8)
    m = HoldMapper(LIM, 0.1, st)
    mem = m.reset(state())
    cmd, mem, sat = m.map(ExtendedInput(5.0, 0.0), state(), 100.0, mem)
    assert mem.speed_ref_mps == pytest.approx(20.12) and cmd.speed_mps == pytest.approx(20.12)
    assert sat.speed
    cmd, mem, sat = m.map(ExtendedInput(-5.0, 0.0), state(), 100.0, mem)
    assert mem.speed_ref_mps == pytest.approx(20.04) and sat.speed
    cmd, mem, sat = m.map(ExtendedInput(0.5, 0.0), state(), 100.0, mem)
    assert mem.speed_ref_mps == pytest.approx(20.09) and not sat.speed  # within: untouched


def test_the_acceleration_clip_scales_as_tecs_up_rate_with_the_speed_flown():
    """With ``accel_ref_mps`` the clip is max_accel_mps2 · ref / V at the measured speed
    (TECS's 0.5·STĖ_max / TAS); the deceleration clip stays constant; 0 is the constant clip
    exactly."""
    st = HoldMappingSettings(max_accel_mps2=1.2, max_decel_mps2=0.8, accel_ref_mps=20.0)
    m = HoldMapper(LIM, 0.1, st)
    for v in (14.0, 20.0, 30.0):
        mem = m.reset(state(v=v))
        _, up, sat = m.map(ExtendedInput(5.0, 0.0), state(v=v), 100.0, mem)
        assert (up.speed_ref_mps - v) / 0.1 == pytest.approx(1.2 * 20.0 / v, rel=1e-9)
        assert sat.speed
        _, down, _ = m.map(ExtendedInput(-5.0, 0.0), state(v=v), 100.0, mem)
        assert (down.speed_ref_mps - v) / 0.1 == pytest.approx(-0.8, rel=1e-9)
    const = HoldMapper(LIM, 0.1, HoldMappingSettings(max_accel_mps2=1.2, max_decel_mps2=0.8))
    mem = const.reset(state(v=30.0))
    assert const.map(ExtendedInput(5.0, 0.0), state(v=30.0), 100.0, mem)[1].speed_ref_mps == (
        30.0 + 1.2 * 0.1
    )
    with pytest.raises(InvalidValueError, match="accel_ref_mps"):
        HoldMappingSettings(accel_ref_mps=-1.0)


def test_a_non_finite_command_is_refused_naming_the_field():
    """The command is built without re-validation when finite; a NaN still raises its own
    error."""
    m = HoldMapper(LIM, 0.1)
    with pytest.raises(InvalidValueError) as err:
        m.map(ExtendedInput(0.0, 0.0), state(), math.nan, m.reset(state()))
    assert err.value.field == "alt_m"


@pytest.mark.parametrize(
    ("kw", "allowed"),
    [
        ({"speed_dead_time_s": 0.4}, "dead_time_s > 0"),  # no horizon to predict over
        ({"dead_time_s": 0.3, "speed_dead_time_s": 0.2}, ">= dead_time_s"),
        ({"dead_time_s": 0.3, "speed_dead_time_s": 11.0}, "at most 10"),
        ({"speed_dead_time_s": -0.1}, ">= 0"),
    ],
)
def test_a_speed_dead_time_needs_a_shorter_horizon(kw, allowed):
    with pytest.raises(InvalidValueError) as err:
        HoldMappingSettings(**kw)
    assert err.value.field == "speed_dead_time_s" and allowed in err.value.allowed
    assert HoldMappingSettings(dead_time_s=0.1, speed_dead_time_s=0.4).speed_dead_time_s == 0.4
