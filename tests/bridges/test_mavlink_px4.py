"""PX4 offboard adapter against a scripted pymavlink peer enforcing the offboard rules
(sim.sitl does not emulate PX4): OFFBOARD refused without a setpoint stream, accepted after
≥ 1 s of ≥ 2 Hz setpoints, lost when the stream stops."""

import math

import pytest

from bridges.mavlink import AdapterConfig, GeoPoint, LinkConfig, Px4Autopilot, Px4Frame
from bridges.mavlink.px4 import PX4_OFFBOARD_CUSTOM_MODE, Px4FixedWingLoops, euler_to_quaternion
from tests.fixtures.scripted_peer import ScriptedVehicle
from uavform.autopilot import AutopilotMode
from uavform.errors import CommandRejectedError, InvalidValueError
from uavform.types import HoldCommand, VehicleLimits

pytestmark = pytest.mark.mavlink
HOME = GeoPoint(47.397742, 8.545594, 488.0)
LIMITS = VehicleLimits(min_speed_mps=-3.0, max_speed_mps=5.0, max_turn_rate_rad_s=1.0)


def make(port, frame=Px4Frame.MULTICOPTER):
    cfg = AdapterConfig(LinkConfig(f"udpout:127.0.0.1:{port}"), HOME, limits=LIMITS)
    return Px4Autopilot(cfg, frame=frame)


def test_offboard_rules_and_hold():
    with ScriptedVehicle("px4", HOME) as v:
        ap = make(v.port)
        try:
            ap.connect(5.0)
            assert ap.mode is AutopilotMode.DISARMED
            with pytest.raises(CommandRejectedError, match=r"DO_SET_MODE.*DENIED"):
                ap.set_mode(PX4_OFFBOARD_CUSTOM_MODE)  # no setpoint stream yet
            ap.bring_up(HoldCommand(2.0, 0.25, 10.0), timeout_s=15.0)
            assert ap.mode is AutopilotMode.HOLD and ap.status.armed

            def near():
                s = ap.latest_state()
                return (
                    s is not None
                    and abs(s.speed_mps - 2.0) < 0.05
                    and abs(s.turn_rate_rad_s - 0.25) < 0.02
                    and abs(s.alt_m - 10.0) < 0.5
                )

            assert ap.link.wait_until(near, 15.0), ap.latest_state()
        finally:
            ap.close()


def test_stream_stop_leaves_offboard():
    with ScriptedVehicle("px4", HOME) as v:
        ap = make(v.port)
        ap.connect(5.0)
        ap.bring_up(HoldCommand(1.0, 0.0, 5.0), timeout_s=15.0)
        ap.close()
        other = make(v.port)  # a second GCS that does not stream: sees the mode fall back
        try:
            other.connect(5.0, request_rates=False)
            assert other.link.wait_until(
                lambda: other.status.custom_mode not in (None, PX4_OFFBOARD_CUSTOM_MODE), 5.0
            )
            assert other.mode is AutopilotMode.OTHER
        finally:
            other.close()


def test_fixed_wing_attitude_loop():
    loops = Px4FixedWingLoops()
    roll, pitch, thrust = loops.attitude(HoldCommand(20.0, 0.2, 110.0), 20.0, 100.0)
    assert math.isclose(math.tan(roll), 20.0 * 0.2 / 9.80665)
    assert math.isclose(pitch, 0.2) and 0.0 <= thrust <= 1.0
    w, x, y, z = euler_to_quaternion(roll, 0.0, 0.0)
    assert math.isclose(2 * math.atan2(x, w), roll)
    assert math.isclose(w * w + x * x + y * y + z * z, 1.0)
    with pytest.raises(InvalidValueError, match="prestream_s"):
        Px4Autopilot(AdapterConfig(LinkConfig("udpout:127.0.0.1:9"), HOME), prestream_s=0.5)
