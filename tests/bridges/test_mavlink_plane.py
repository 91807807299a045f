"""ArduPlane GUIDED adapter against the realistic plane SITL (sim.sitl) over loopback UDP:
bring-up from the ground, hold commands converging, the turn-rate hold's step response
(dead time, τ, gain), rejection paths, link loss."""

import math
import threading

import pytest

from bridges.mavlink import (
    AdapterConfig,
    ArduPlaneAutopilot,
    GeoPoint,
    LinkConfig,
    PlaneTurnHold,
    SpeedSource,
    TelemetryConfig,
    TimeBase,
)
from bridges.mavlink.arduplane import GRAVITY_MPS2, PlaneMode
from tests.bridges.linkcheck import HEARTBEAT_TIMEOUT_S, assert_link_loss_detected
from uavform.autopilot import AutopilotMode, HoldingAutopilot
from uavform.errors import CommandRejectedError, InvalidValueError
from uavform.types import HoldCommand, VehicleLimits

sitl = pytest.importorskip("sim.sitl")
pytestmark = pytest.mark.mavlink

HOME = GeoPoint(-35.363262, 149.165237, 584.0)
GEO = sitl.GeoPoint(HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m)
LIMITS = VehicleLimits(min_speed_mps=15.0, max_speed_mps=30.0, max_turn_rate_rad_s=0.5)
TURN = PlaneTurnHold(turn_gain=0.75, eas2tas=1.07)  # the SITL's PlantParams


def plane_sitl(airborne: bool, speedup: float, **kw):
    from sim.vehicle import InitialState

    init = InitialState(0.0, 0.0, 100.0, 0.0, 20.0) if airborne else None
    return sitl.SitlServer(
        [
            sitl.SitlConfig(
                model="holding",
                firmware=sitl.Firmware.ARDUPLANE,
                home=GEO,
                port=0,
                limits=LIMITS,
                initial=init,
                start_airborne_guided=airborne,
                speedup=speedup,
                prearm_s=2.0,
                **kw,
            )
        ]
    )


def adapter(port: int, **kw) -> ArduPlaneAutopilot:
    source = kw.pop("speed_source", SpeedSource.AIRSPEED)
    cfg = AdapterConfig(
        LinkConfig(f"udpout:127.0.0.1:{port}", heartbeat_timeout_s=kw.pop("hb", 3.0)),
        HOME,
        limits=LIMITS,
        telemetry=TelemetryConfig(speed_source=source, time_base=TimeBase.VEHICLE),
        **kw,
    )
    turn = TURN if source is SpeedSource.AIRSPEED else PlaneTurnHold(turn_gain=0.75)
    return ArduPlaneAutopilot(cfg, turn)


def test_turn_hold_geometry():
    # p3 = V_tas ω / k; the bank it implies gives back ω = k g tan φ / V_tas
    hdg, accel = TURN.heading_target(math.radians(350.0), 20.0, 0.2)
    assert math.isclose(hdg, (350.0 + math.degrees(TURN.lead_rad)) % 360.0, abs_tol=1e-9)
    assert math.isclose(accel, 20.0 * 1.07 * 0.2 / 0.75)
    phi = TURN.bank_angle_rad(20.0, 0.2)
    assert math.isclose(0.75 * GRAVITY_MPS2 * math.tan(phi) / (20.0 * 1.07), 0.2)
    hdg, accel = TURN.heading_target(0.5, 20.0, -0.1)
    assert math.isclose(hdg, math.degrees(0.5 - TURN.lead_rad) % 360.0, abs_tol=1e-9)
    hdg, accel = TURN.heading_target(0.5, 20.0, 0.0)  # wings level, heading free
    assert math.isclose(hdg, math.degrees(0.5)) and accel == 0.05
    with pytest.raises(InvalidValueError, match="turn_gain"):
        PlaneTurnHold(turn_gain=0.0)


def test_bring_up_from_ground_and_hold():
    with plane_sitl(airborne=False, speedup=10.0) as srv:
        ap = adapter(srv.vehicles[0].port)
        try:
            assert isinstance(ap, HoldingAutopilot)
            ap.connect(5.0)
            assert ap.mode is AutopilotMode.INITIALIZING or ap.mode is AutopilotMode.DISARMED
            assert ap.granted_rates_hz["ATTITUDE"] <= 25.0
            ap.bring_up(HoldCommand(22.0, 0.0, 80.0), takeoff_alt_m=50.0, timeout_s=40.0)
            assert ap.mode is AutopilotMode.HOLD
            sat = ap.send(HoldCommand(25.0, 0.15, 90.0))
            assert not sat.any
            assert ap.send(HoldCommand(40.0, 0.15, 90.0)).speed  # clipped to 30
            ap.send(HoldCommand(25.0, 0.15, 90.0))

            def converged():
                s = ap.latest_state()
                return (
                    s is not None
                    and abs(s.speed_mps - 25.0) < 0.3
                    and abs(s.turn_rate_rad_s - 0.15) < 0.01
                    and abs(s.alt_m - 90.0) < 1.0
                )

            assert ap.link.wait_until(converged, 20.0), ap.latest_state()
            truth = srv.vehicles[0].state()
            s = ap.latest_state()
            assert math.hypot(truth.north_m - s.north_m, truth.east_m - s.east_m) < 15.0
        finally:
            ap.close()


def _record(ap):
    log, lock = [], threading.Lock()

    def on_state(s):
        with lock:
            log.append((s.t_s, s.turn_rate_rad_s))

    ap.add_state_listener(on_state)
    return log, lock


def test_turn_rate_step_response_is_first_order_like():
    """ω_c: 0 → 0.2 rad/s step; identify dead time, τ (63 %) and steady gain.  The SITL runs
    on its stepped clock (vehicle time advances only by the test's steps, each finished —
    commands already sent acted on — before the next), so the figures are vehicle-time
    figures whatever the machine's load."""
    with plane_sitl(airborne=True, speedup=1.0) as srv:
        ap = adapter(srv.vehicles[0].port)
        veh = srv.vehicles[0]
        seq = 0
        cmd = HoldCommand(20.0, 0.0, 100.0)

        def advance(seconds: float) -> float:
            """Step ``seconds`` of vehicle time, re-sending ``cmd`` every 0.1 s as an agent
            does (the turn hold's heading target is relative to the heading at sending)."""
            nonlocal seq
            for i in range(round(seconds / 0.02)):
                if i % 5 == 0:
                    ap.send(cmd)
                seq += 1
                assert srv.step(0.02, seq)
            t_v = veh.time_boot_ms / 1000.0
            # every state sent up to now has reached the adapter (25 Hz telemetry)
            assert ap.link.wait_until(lambda: ap.latest_state().t_s >= t_v - 0.041, 5.0)
            return t_v

        try:
            ap.bring_up(cmd, timeout_s=10.0)
            for _ in range(20):  # settle (vehicle time)
                advance(0.5)
                if abs(ap.latest_state().turn_rate_rad_s) < 0.005:
                    break
            assert abs(ap.latest_state().turn_rate_rad_s) < 0.005
            log, lock = _record(ap)
            t0 = advance(0.0)
            cmd = HoldCommand(20.0, 0.2, 100.0)
            advance(6.5)
            with lock:
                data = [(t - t0, w) for t, w in log if t >= t0]
            dead = next(t for t, w in data if w > 0.01)
            t63 = next(t for t, w in data if w > 0.63 * 0.2)
            peak = max(w for _, w in data)
            tail = [w for t, w in data if t > 4.0]
            gain = sum(tail) / len(tail) / 0.2
            print(
                f"plane turn hold: dead {dead:.2f} s, tau {t63 - dead:.2f} s, "
                f"gain {gain:.3f}, overshoot {100 * (peak / 0.2 - 1):.0f} %"
            )
            assert 0.1 < dead < 0.6
            assert 0.05 < t63 - dead < 1.5
            assert abs(gain - 1.0) < 0.03
            assert peak < 0.2 * 1.4
        finally:
            ap.close()


def test_ground_speed_hold_converts_to_airspeed():
    """With ground speed as the state speed, V_c is flown as ground speed: the adapter sends
    V_c · (airspeed / ground speed) = V_c / EAS2TAS (1.07 on the SITL), not V_c as EAS."""
    with plane_sitl(airborne=True, speedup=10.0) as srv:
        ap = adapter(srv.vehicles[0].port, speed_source=SpeedSource.GROUNDSPEED)
        try:
            ap.bring_up(HoldCommand(24.0, 0.0, 100.0), timeout_s=10.0)

            def settled():
                s = ap.latest_state()
                return s is not None and abs(s.speed_mps - 24.0) < 0.1

            assert ap.link.wait_until(settled, 20.0), ap.latest_state()
            assert ap.airspeed_per_ground_speed == pytest.approx(1.0 / 1.07, abs=0.003)
            assert ap.airspeed_command(24.0) == pytest.approx(24.0 / 1.07, abs=0.08)
            assert srv.vehicles[0].state().speed_mps == pytest.approx(24.0, abs=0.15)
            # the airspeed sent stays within the limits the firmware accepts
            assert ap.airspeed_command(LIMITS.min_speed_mps) == LIMITS.min_speed_mps
        finally:
            ap.close()


def test_rejections_are_named():
    with plane_sitl(airborne=True, speedup=2.0) as srv:
        ap = adapter(srv.vehicles[0].port)
        try:
            ap.bring_up(HoldCommand(20.0, 0.0, 100.0), timeout_s=10.0)
            with pytest.raises(CommandRejectedError, match=r"GUIDED_CHANGE_SPEED.*DENIED"):
                ap.change_speed(60.0)  # above AIRSPEED_MAX
            with pytest.raises(CommandRejectedError, match=r"GUIDED_CHANGE_ALTITUDE.*DENIED"):
                ap.change_altitude(0.0)
            with pytest.raises(CommandRejectedError, match=r"GUIDED_CHANGE_HEADING.*DENIED"):
                ap.change_heading(360.0, 1.0)
            ap.set_mode(PlaneMode.LOITER)
            assert ap.mode is AutopilotMode.OTHER
            with pytest.raises(CommandRejectedError, match=r"GUIDED_CHANGE_SPEED.*FAILED"):
                ap.change_speed(20.0)
            # a streamed (not waited) command's rejection surfaces at the next send()
            p = ap.change_heading(90.0, 1.0, wait=False)
            assert p.done.wait(2.0) and p.result == 4
            with pytest.raises(CommandRejectedError, match=r"GUIDED_CHANGE_HEADING.*FAILED"):
                ap.send(HoldCommand(20.0, 0.0, 100.0))
            ap.send(HoldCommand(20.0, 0.0, 100.0))  # reported once
            # back to GUIDED: targets are re-sent after the mode is confirmed
            ap.set_mode(PlaneMode.GUIDED)
            assert ap.link.wait_until(lambda: ap.mode is AutopilotMode.HOLD, 3.0)
        finally:
            ap.close()


def test_link_loss_detected_within_timeout():
    srv = plane_sitl(airborne=True, speedup=1.0)
    assert_link_loss_detected(srv, lambda port: adapter(port, hb=HEARTBEAT_TIMEOUT_S))
