"""ArduCopter GUIDED adapter against the copter SITL over loopback UDP: bring-up from the
ground (pre-arm, arm, NAV_TAKEOFF, GUIDED), velocity + yaw-rate hold, rejections, link loss."""

import math

import pytest

from bridges.mavlink import (
    AdapterConfig,
    ArduCopterAutopilot,
    GeoPoint,
    LinkConfig,
    SpeedSource,
    TelemetryConfig,
    TimeBase,
)
from bridges.mavlink.ardurover import MAV_CMD_NAV_TAKEOFF, CopterMode
from tests.bridges.linkcheck import HEARTBEAT_TIMEOUT_S, assert_link_loss_detected
from uavform.autopilot import AutopilotMode
from uavform.errors import CommandRejectedError
from uavform.types import HoldCommand, VehicleLimits

sitl = pytest.importorskip("sim.sitl")
pytestmark = pytest.mark.mavlink

HOME = GeoPoint(-35.363262, 149.165237, 584.0)
LIMITS = VehicleLimits(
    min_speed_mps=-5.0,
    max_speed_mps=8.0,
    max_turn_rate_rad_s=1.0,
    max_climb_rate_mps=2.5,
    max_sink_rate_mps=1.5,
)


def copter_sitl(speedup=5.0, prearm_s=1.0, airborne=False):
    init = sitl.InitialState(0.0, 0.0, 20.0, 0.0, 0.0) if airborne else None
    return sitl.SitlServer(
        [
            sitl.SitlConfig(
                model="holding",
                firmware=sitl.Firmware.ARDUCOPTER,
                home=sitl.GeoPoint(HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m),
                port=0,
                limits=LIMITS,
                speedup=speedup,
                prearm_s=prearm_s,
                initial=init,
                start_airborne_guided=airborne,
            )
        ]
    )


def make(port, hb=3.0):
    return ArduCopterAutopilot(
        AdapterConfig(
            LinkConfig(f"udpout:127.0.0.1:{port}", heartbeat_timeout_s=hb),
            HOME,
            limits=LIMITS,
            telemetry=TelemetryConfig(
                speed_source=SpeedSource.SIGNED_GROUNDSPEED, time_base=TimeBase.VEHICLE
            ),
        )
    )


def test_bring_up_from_the_ground_then_velocity_and_yaw_rate_hold():
    with copter_sitl() as srv:
        h = srv.vehicles[0]
        ap = make(h.port)
        try:
            ap.connect(5.0)
            assert not h.armed and not h.flying
            climbing = []  # (alt, a setpoint was already sent) during the take-off
            ap.add_state_listener(lambda s: climbing.append((s.alt_m, ap.last_setpoint)))
            assert ap.status.mav_type == 2  # MAV_TYPE_QUADROTOR
            ap.bring_up(HoldCommand(3.0, 0.25, 12.0), takeoff_alt_m=10.0, timeout_s=30.0)
            assert ap.mode is AutopilotMode.HOLD and h.mode == CopterMode.GUIDED
            assert h.armed and h.flying
            # no velocity target during the take-off (it would abandon it): NAV_TAKEOFF flew it
            early = [sp for alt, sp in climbing if 0.5 < alt < 8.5]
            assert early and all(sp is None for sp in early)

            def near(v, w, alt):
                s = ap.latest_state()
                return (
                    s is not None
                    and abs(s.speed_mps - v) < 0.1
                    and abs(s.turn_rate_rad_s - w) < 0.03
                    and abs(s.alt_m - alt) < 0.3
                )

            # converges to the hold commands: V along the heading, ω, altitude by the vz loop
            assert ap.link.wait_until(lambda: near(3.0, 0.25, 12.0), 15.0), ap.latest_state()

            # and so does the vehicle itself (waited for too: the adapter's dead-reckoned
            # state and the SITL's truth are two samples at different instants, and under
            # load the first can be inside the tolerance a step before the second)
            def truth_near() -> bool:
                t = h.state()
                return abs(t.speed_mps - 3.0) < 0.1 and abs(t.alt_m - 12.0) < 0.3

            assert srv.wait_for(truth_near, 15.0), h.state()
            ap.send(HoldCommand(-2.0, -0.4, 8.0))  # backwards, other turn, descend
            assert ap.link.wait_until(lambda: near(-2.0, -0.4, 8.0), 15.0), ap.latest_state()
            # the path is the unicycle's: radius |V/ω| = 5 m about a fixed centre
            a = ap.latest_state()
            assert ap.link.wait_until(lambda: ap.latest_state().t_s > a.t_s + 2.0, 5.0)
            b = ap.latest_state()

            def centre(s):
                r = s.speed_mps / s.turn_rate_rad_s
                return s.north_m - r * math.sin(s.heading_rad), s.east_m + r * math.cos(
                    s.heading_rad
                )

            ca, cb = centre(a), centre(b)
            assert math.hypot(ca[0] - cb[0], ca[1] - cb[1]) < 0.3, (ca, cb)
        finally:
            ap.close()

        # nobody streams any more: 3 s (vehicle time) later the copter stops and holds
        def stopped():
            s = h.state()
            return abs(s.speed_mps) < 0.05 and abs(s.turn_rate_rad_s) < 0.01

        assert srv.wait_for(stopped, 10.0), h.state()
        alt = h.state().alt_m
        assert h.flying and alt > 5.0  # holds its altitude: no target is no descent
        t = h.state().t_s
        assert srv.wait_for(lambda: h.state().t_s > t + 2.0, 5.0)
        assert abs(h.state().alt_m - alt) < 0.05


def test_rejections_surface_as_command_rejected_error():
    with copter_sitl(airborne=True) as srv:
        ap = make(srv.vehicles[0].port)
        try:
            ap.bring_up(HoldCommand(0.0, 0.0, 20.0), timeout_s=10.0)  # found in GUIDED
            assert ap.mode is AutopilotMode.HOLD
            # GUIDED_CHANGE_* are plane-only: Copter answers UNSUPPORTED
            with pytest.raises(CommandRejectedError, match=r"UNSUPPORTED"):
                ap.command_long(43000, 0.0, 5.0, 0.0)
            # a second take-off while flying: FAILED
            with pytest.raises(CommandRejectedError, match=r"NAV_TAKEOFF.*FAILED"):
                ap.command_long(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0)
            # a streamed (not waited) command's rejection surfaces at the next send()
            p = ap.command_long(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0, wait=False)
            assert p.done.wait(2.0) and p.result == 4
            with pytest.raises(CommandRejectedError, match=r"NAV_TAKEOFF.*FAILED"):
                ap.send(HoldCommand(1.0, 0.0, 20.0))
            ap.send(HoldCommand(1.0, 0.0, 20.0))  # reported once
        finally:
            ap.close()


def test_link_loss_detected_within_timeout():
    srv = copter_sitl(airborne=True, speedup=1.0)
    assert_link_loss_detected(srv, lambda port: make(port, hb=HEARTBEAT_TIMEOUT_S))
