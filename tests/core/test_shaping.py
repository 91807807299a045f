"""Formation-feasible leader manoeuvres (uavform/shaping.py)."""

from __future__ import annotations

import math

import pytest

from uavform.errors import InvalidValueError
from uavform.shaping import ShapingSettings, lateral_offset_m, shape, shaped_plan
from uavform.types import FormationSetpoint, HoldCommand, LeaderFrameOffset

DT = 0.05


def test_turn_and_speed_slew_at_their_limits_then_hold():
    s = ShapingSettings(max_turn_accel_rad_s2=0.01, max_speed_accel_mps2=0.5)
    cmd, target = HoldCommand(25.0, 0.0, 100.0), HoldCommand(28.0, 0.05, 120.0)
    ws, vs = [], []
    for _ in range(200):
        cmd = shape(cmd, target, s, DT)
        ws.append(cmd.turn_rate_rad_s)
        vs.append(cmd.speed_mps)
        assert cmd.alt_m == 120.0  # altitude is the autopilot governor's to slew
    dw = [b - a for a, b in zip([0.0, *ws], ws, strict=False)]
    dv = [b - a for a, b in zip([25.0, *vs], vs, strict=False)]
    assert max(dw) == pytest.approx(0.01 * DT) and max(dv) == pytest.approx(0.5 * DT)
    assert ws[-1] == 0.05 and vs[-1] == 28.0
    # 0.05 rad/s at 0.01 rad/s² takes 5 s
    assert ws.index(0.05) == pytest.approx(5.0 / DT, abs=1)


def test_unshaped_is_a_step():
    s = ShapingSettings()
    assert not s.enabled
    target = HoldCommand(30.0, -0.1, 50.0)
    assert shape(HoldCommand(25.0, 0.0, 50.0), target, s, DT) == target


def test_turn_slew_from_the_widest_slot():
    """a / d_max with d = l·|sin η| (4.5): slots at 5π/4 (70.7 m) and abeam (40 m)."""
    sps = [FormationSetpoint(100.0, 1.25 * math.pi), LeaderFrameOffset(-10.0, 40.0)]
    assert lateral_offset_m(sps[0]) == pytest.approx(-70.71, abs=0.01)
    got = ShapingSettings(follower_accel_mps2=0.5).for_followers(sps)
    assert got.max_turn_accel_rad_s2 == pytest.approx(0.5 / (100.0 * math.sin(math.pi / 4)))
    # an explicit, tighter limit wins
    tight = ShapingSettings(max_turn_accel_rad_s2=0.001, follower_accel_mps2=0.5)
    assert tight.for_followers(sps).max_turn_accel_rad_s2 == 0.001
    assert ShapingSettings(follower_accel_mps2=0.5).for_followers([]).max_turn_accel_rad_s2 == 0


def test_negative_limits_are_refused():
    with pytest.raises(InvalidValueError) as err:
        ShapingSettings(max_speed_accel_mps2=-1.0)
    assert err.value.field == "max_speed_accel_mps2"


def test_the_shaped_plan_is_the_commands_shape_sends():
    """shaped_plan from a command and the schedule's targets is the sequence shape() gives
    period by period, and starts with the command itself."""
    s = ShapingSettings(max_turn_accel_rad_s2=0.02, max_speed_accel_mps2=0.5)
    now = HoldCommand(20.0, 0.01, 100.0)
    targets = [(20.0, 0.01)] * 3 + [(21.0, 0.1)] * 60 + [(21.0, -0.05)] * 20
    plan = shaped_plan(now, targets, s, DT)
    assert plan[0] == (20.0, 0.01) and len(plan) == 1 + len(targets)
    cmd = now
    for (v, w), got in zip(targets, plan[1:], strict=True):
        cmd = shape(cmd, HoldCommand(v, w, 100.0), s, DT)
        assert got == (cmd.speed_mps, cmd.turn_rate_rad_s)
    assert plan[4][1] == pytest.approx(0.01 + 0.02 * DT)  # the step slewed, not taken
    assert plan[-1][0] == 21.0  # 1 m/s at 0.5 m/s² reached within the 60 periods
    assert plan[-1][1] == pytest.approx(plan[-21][1] - 20 * 0.02 * DT)  # turning back
