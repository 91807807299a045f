"""ArduRover GUIDED adapter against the rover SITL (unicycle) over loopback UDP."""

import pytest

from bridges.mavlink import (
    AdapterConfig,
    ArduRoverAutopilot,
    GeoPoint,
    LinkConfig,
    SpeedSource,
    TelemetryConfig,
    TimeBase,
)
from bridges.mavlink.ardurover import TYPE_MASK_VEL_YAWRATE
from uavform.autopilot import AutopilotMode
from uavform.errors import CommandRejectedError, InvalidValueError
from uavform.types import HoldCommand, VehicleLimits

sitl = pytest.importorskip("sim.sitl")
pytestmark = pytest.mark.mavlink

HOME = GeoPoint(47.397742, 8.545594, 488.0)
LIMITS = VehicleLimits(min_speed_mps=-2.0, max_speed_mps=3.0, max_turn_rate_rad_s=1.0)


def rover_sitl(speedup=5.0, prearm_s=1.0):
    return sitl.SitlServer(
        [
            sitl.SitlConfig(
                model="unicycle",
                firmware=sitl.Firmware.ARDUROVER,
                home=sitl.GeoPoint(HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m),
                port=0,
                limits=LIMITS,
                speedup=speedup,
                prearm_s=prearm_s,
            )
        ]
    )


def make(port, limits=LIMITS):
    return ArduRoverAutopilot(
        AdapterConfig(
            LinkConfig(f"udpout:127.0.0.1:{port}"),
            HOME,
            limits=limits,
            telemetry=TelemetryConfig(
                speed_source=SpeedSource.SIGNED_GROUNDSPEED, time_base=TimeBase.VEHICLE
            ),
        )
    )


def test_rover_bring_up_forward_and_reverse():
    assert TYPE_MASK_VEL_YAWRATE == 0b10111000111
    with rover_sitl() as srv:
        ap = make(srv.vehicles[0].port)
        try:
            ap.connect(5.0)
            ap.bring_up(HoldCommand(1.5, 0.3, 0.0), timeout_s=30.0)
            assert ap.mode is AutopilotMode.HOLD

            def near(v, w):
                s = ap.latest_state()
                return (
                    s is not None
                    and abs(s.speed_mps - v) < 0.05
                    and abs(s.turn_rate_rad_s - w) < 0.02
                )

            assert ap.link.wait_until(lambda: near(1.5, 0.3), 10.0), ap.latest_state()
            ap.send(HoldCommand(-1.0, -0.2, 0.0))
            assert ap.link.wait_until(lambda: near(-1.0, -0.2), 10.0), ap.latest_state()
            truth = srv.vehicles[0].state()
            assert abs(truth.speed_mps - (-1.0)) < 0.1
            # the setpoint is re-sent at the stream rate without further send() calls
            n = ap.stream_count
            assert ap.link.wait_until(lambda: ap.stream_count >= n + 3, 2.0)
            assert ap.link.wait_until(lambda: near(-1.0, -0.2), 1.0)
        finally:
            ap.close()
        # the GCS side is gone: the vehicle's 3 s guided timeout stops it
        h = srv.vehicles[0]
        assert srv.wait_for(lambda: abs(h.state().speed_mps) < 0.05, 10.0)


def test_arm_refused_before_prearm_is_named():
    with rover_sitl(speedup=1.0, prearm_s=600.0) as srv:
        ap = make(srv.vehicles[0].port)
        try:
            ap.connect(5.0)
            assert ap.mode is AutopilotMode.INITIALIZING and not ap.prearm_ready()
            with pytest.raises(CommandRejectedError, match=r"COMPONENT_ARM_DISARM.*FAILED"):
                ap.arm(timeout_s=0.0)
        finally:
            ap.close()


@pytest.mark.parametrize(
    ("limits", "field"),
    [
        (VehicleLimits(min_speed_mps=-2.0, max_speed_mps=4.0, max_turn_rate_rad_s=1.0),
         "limits.max_speed_mps"),
        (VehicleLimits(min_speed_mps=-3.5, max_speed_mps=3.0, max_turn_rate_rad_s=1.0),
         "limits.min_speed_mps"),
    ],
)  # fmt: skip
def test_limits_beyond_wp_speed_are_refused_at_bring_up(limits, field):
    """ArduRover's GUIDED clips a velocity target to WP_SPEED without a word: limits wider
    than the vehicle's WP_SPEED (the SITL reports its own max speed, 3 m/s) are refused
    before arming, naming the limit; the vehicle's read value is kept in ``params``."""
    with rover_sitl() as srv:
        ap = make(srv.vehicles[0].port, limits)
        try:
            ap.connect(5.0)
            with pytest.raises(InvalidValueError) as err:
                ap.bring_up(HoldCommand(1.0, 0.0, 0.0), timeout_s=30.0)
            assert err.value.field == field and "WP_SPEED" in str(err.value)
            assert ap.params["WP_SPEED"] == pytest.approx(3.0)
            assert not ap.status.armed
        finally:
            ap.close()
