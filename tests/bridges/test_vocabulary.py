"""bridges.mavlink.vocabulary: every protocol number from pymavlink (checked against its own
tables, independently of how the module builds them); arming retries only what can pass."""

from __future__ import annotations

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from bridges.mavlink import vocabulary as v
from uavform.errors import CommandRejectedError


@pytest.mark.parametrize(
    ("enum", "table"),
    [(v.PlaneMode, mavutil.mode_mapping_apm), (v.RoverMode, mavutil.mode_mapping_rover),
     (v.CopterMode, mavutil.mode_mapping_acm)],
)  # fmt: skip
def test_modes_are_mavutils(enum, table):
    for m in enum:
        assert table[m.value] == m.name


def test_commands_masks_and_results_are_the_dialects():
    assert v.MAV_CMD_GUIDED_CHANGE_SPEED == mav.MAV_CMD_GUIDED_CHANGE_SPEED == 43000
    assert v.MAV_CMD_GUIDED_CHANGE_HEADING == 43002
    # the numbers the adapters and the SITL once typed by hand
    assert (v.TYPEMASK_YAW_IGNORE, v.TYPEMASK_YAW_RATE_IGNORE, v.TYPEMASK_FORCE_SET) == (
        1024, 2048, 512)  # fmt: skip
    assert v.TYPEMASK_VELOCITY_IGNORE == 0b111000 and v.TYPEMASK_ACCEL_IGNORE == 0b111000000
    assert v.TYPEMASK_VELOCITY_YAW_RATE == 1479
    assert v.EKF_REQUIRED_FLAGS == 1 | 2 | 16
    assert v.result_name(mav.MAV_RESULT_DENIED) == "DENIED"
    assert v.result_name(99) == "MAV_RESULT 99"


class _Stub:
    """Just enough of an adapter for ``arm``: every ARM command answered with ``result``."""

    def __init__(self, result: int) -> None:
        from bridges.mavlink.adapter import MavlinkAutopilot

        self.arm = MavlinkAutopilot.arm.__get__(self)
        self.result = result
        self.calls = 0
        self.status = type("S", (), {"heartbeats": 0, "armed": False})()
        self.link = type("L", (), {"wait_until": staticmethod(lambda pred, t: True)})()

    def command_long(self, command: int, *params: float, wait: bool = True) -> None:
        self.calls += 1
        raise CommandRejectedError("ARM rejected", command, self.result)


def test_arm_does_not_retry_a_denied_arm_but_retries_a_failed_one():
    stub = _Stub(mav.MAV_RESULT_DENIED)
    with pytest.raises(CommandRejectedError) as e:
        stub.arm(timeout_s=5.0)
    assert stub.calls == 1 and e.value.result == mav.MAV_RESULT_DENIED
    assert e.value.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
    stub = _Stub(mav.MAV_RESULT_FAILED)  # pre-arm checks not passed yet: retried
    with pytest.raises(CommandRejectedError):
        stub.arm(timeout_s=0.05)
    assert stub.calls >= 2
