import dataclasses
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from uavform.controllers.base import ControllerStep, Event, ExtendedInput
from uavform.controllers.robust import LeaderTrack
from uavform.errors import InvalidValueError
from uavform.governor import GovernorMemory
from uavform.hold import HoldMemory
from uavform.types import (
    NO_SATURATION,
    FormationSetpoint,
    HoldCommand,
    LeaderFrameOffset,
    Pose,
    Saturation,
    VehicleLimits,
    VehicleState,
    fill_class,
    trusted_constructor,
    wrap_2pi,
    wrap_pi,
)

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@given(finite)
def test_wrap_pi_range_and_equivalence(a):
    w = wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_wrap_pi_edges():
    assert wrap_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_2pi(-1e-18) < 2 * math.pi
    assert wrap_2pi(2 * math.pi) == 0.0


@given(st.floats(0.1, 1e4), st.floats(math.pi / 2, 1.5 * math.pi))
def test_setpoint_offset_round_trip(l, eta):
    sp = FormationSetpoint(l, eta)
    off = sp.to_offset()
    assert off.forward_m == pytest.approx(l * math.cos(eta))
    back = off.to_setpoint()
    assert back.range_m == pytest.approx(l)
    assert back.bearing_rad == pytest.approx(eta, abs=1e-9)


def test_offset_examples_from_thesis():
    # Ch. 5: F^d = [-20, 0] is 20 m straight behind: η = π
    sp = LeaderFrameOffset(-20.0, 0.0).to_setpoint()
    assert sp.range_m == 20.0 and sp.bearing_rad == pytest.approx(math.pi)
    # 5π/4 at 100 m is behind and to the left (negative right) of the leader
    off = FormationSetpoint(100.0, 5 * math.pi / 4).to_offset()
    assert off.forward_m < 0 and off.right_m < 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"range_m": 0.0, "bearing_rad": math.pi}, "range_m"),
        ({"range_m": -5.0, "bearing_rad": math.pi}, "range_m"),
        ({"range_m": 10.0, "bearing_rad": 1.0}, "bearing_rad"),
        ({"range_m": 10.0, "bearing_rad": 5.0}, "bearing_rad"),
        ({"range_m": float("nan"), "bearing_rad": math.pi}, "range_m"),
        ({"range_m": 10.0, "bearing_rad": math.pi, "alt_offset_m": float("inf")}, "alt_offset_m"),
    ],
)
def test_setpoint_validation_names_field(kwargs, field):
    with pytest.raises(InvalidValueError) as err:
        FormationSetpoint(**kwargs)
    assert err.value.field == field
    assert field in str(err.value) and "allowed" in str(err.value)


def test_offset_ahead_of_leader_is_not_a_thesis_setpoint():
    with pytest.raises(InvalidValueError):
        LeaderFrameOffset(10.0, 0.0).to_setpoint()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "1", None])
def test_state_rejects_non_numbers(bad):
    with pytest.raises(InvalidValueError) as err:
        VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, bad, 0.0)
    assert err.value.field == "speed_mps"


def test_huge_finite_values_are_not_rejected_by_the_fast_path():
    VehicleState(0.0, 1e308, 1e308, 0.0, 0.0, 0.0, 0.0)  # the sum overflows; values are finite


def test_limits_validation_and_clamp():
    with pytest.raises(InvalidValueError, match="max_speed_mps"):
        VehicleLimits(min_speed_mps=20.0, max_speed_mps=10.0)
    with pytest.raises(InvalidValueError, match="max_turn_rate_rad_s"):
        VehicleLimits(max_turn_rate_rad_s=0.0)
    lim = VehicleLimits(12.0, 35.0, 0.5)
    cmd = HoldCommand(20.0, 0.1, 100.0)
    assert lim.clamp(cmd) == (cmd, Saturation())
    out, sat = lim.clamp(HoldCommand(50.0, -2.0, 100.0))
    assert out == HoldCommand(35.0, -0.5, 100.0)
    assert sat.speed and sat.turn_rate and not sat.alt_rate and sat.any
    out, sat = lim.clamp(HoldCommand(1.0, 0.2, 100.0))
    assert out.speed_mps == 12.0 and sat.speed and not sat.turn_rate


def test_frozen():
    s = VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, 10.0, 0.0)
    with pytest.raises(AttributeError):
        s.speed_mps = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("cls", "values"),
    [
        (VehicleState, (1.0, 150.0, 20.0, 900.0, 3.1, 20.0, 0.01, -0.5, 0.2, -0.0)),
        (Pose, (1.0, 150.0, 20.0, 900.0, 3.1)),
        (HoldCommand, (20.0, -0.1, 1000.0)),
        (ExtendedInput, (0.3, -0.2)),
        (LeaderTrack, (1.0, 150.0, 20.0, 3.1, -17.0, 0.5, 0.1, 7)),
        (FormationSetpoint, (100.0, 3.9, 5.0, 0.1, -0.01, 0.02, 0.003)),
        (GovernorMemory, (80.0, 1.5, 3.5, -0.02)),
        (HoldMemory, (20.0, 0.05, -0.01)),
        (VehicleState, (1.0, 150.0, 20.0, 900.0, 3.1, 20.0, 0.01)),  # trailing defaults
    ],
)
def test_trusted_constructors_build_equal_frozen_values(cls, values):
    """``_trusted`` (hot paths: no checks) builds the same value as the constructor."""
    fast, checked = cls._trusted(*values), cls(*values)
    assert fast == checked and hash(fast) == hash(checked) and repr(fast) == repr(checked)
    assert type(fast) is cls
    with pytest.raises(AttributeError):
        setattr(fast, dataclasses.fields(cls)[0].name, 0.0)


def test_fill_class_refuses_a_class_whose_slots_are_not_its_fields():
    """fill_class builds the twin a _trusted constructor stores into; a layout it cannot
    mirror field for field is refused up front (not a wrong object later)."""

    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        a: float

    with pytest.raises(TypeError, match="slots"):
        fill_class(NoSlots)
    twin = fill_class(Pose)  # a subclass adding no slots, taking plain stores
    assert issubclass(twin, Pose) and twin.__slots__ == ()
    o = twin()
    for f, value in zip(dataclasses.fields(Pose), (1.0, 2.0, 3.0, 4.0, 0.5), strict=True):
        setattr(o, f.name, value)
    o.__class__ = Pose
    assert type(o) is Pose and o == Pose(1.0, 2.0, 3.0, 4.0, 0.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.t_s = 0.0  # type: ignore[misc]
    with pytest.raises(TypeError, match="slots"):
        trusted_constructor(NoSlots)


def test_trusted_constructor_keeps_only_trailing_plain_defaults():
    """A field with a default_factory (ControllerStep.info) and every field before it are
    required; the trailing plain defaults (plan = ()) are the class's."""
    import inspect

    params = inspect.signature(ControllerStep._trusted).parameters
    assert [p.name for p in params.values() if p.default is inspect.Parameter.empty] == [
        "output", "memory", "events", "info"
    ]  # fmt: skip
    assert params["plan"].default == ()


def test_trusted_controller_step_equals_the_constructor():
    out = ExtendedInput(0.3, -0.2)
    info = {"e1": 1.0}
    fast = ControllerStep._trusted(out, None, frozenset({Event.SPEED_GUARD}), info)
    assert fast == ControllerStep(out, None, frozenset({Event.SPEED_GUARD}), info)
    assert fast.plan == () and fast.info is info


def test_saturation_of_is_the_shared_instance_of_each_combination():
    for speed in (False, True):
        for turn in (False, True):
            for alt in (False, True):
                sat = Saturation.of(speed, turn, alt)
                assert sat == Saturation(speed, turn, alt)
                assert sat is Saturation.of(int(speed), turn, alt)  # truthiness, shared
    assert Saturation.of() is NO_SATURATION
