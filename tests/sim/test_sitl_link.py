"""SITL vehicles over real MAVLink: pymavlink on both ends, UDP on loopback."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import pymap3d
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl import Firmware, GeoPoint, InitialState, PlaneMode, RoverMode, SitlConfig, SitlServer

pytestmark = pytest.mark.mavlink

HOME = GeoPoint(47.397742, 8.545594, 488.0)
KEY = bytes(range(32))

# MAVLink 2 from the first packet: mavutil otherwise starts in v1 and, on the first v2 packet,
# swaps its MAVLink object — which drops a signing set-up done before that.
os.environ["MAVLINK20"] = "1"
mavutil.set_dialect("ardupilotmega")


class Gcs:
    """A minimal ground station: pymavlink 'udpout' to the vehicle's port."""

    def __init__(self, port: int, sysid: int = 255, key: bytes | None = None) -> None:
        self.c = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190
        )
        if key is not None:
            self.c.setup_signing(key, sign_outgoing=True)
        self.hb()

    def hb(self) -> None:
        self.c.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, type_: str, timeout: float = 5.0, cond=None):
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            m = self.c.recv_match(type=type_, blocking=True, timeout=left)
            if m is not None and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {type_} within {timeout} s")

    def ack(self, command: int, timeout: float = 5.0) -> int:
        return self.recv("COMMAND_ACK", timeout, lambda m: m.command == command).result

    def long(self, command: int, *p: float, target: int = 1) -> int:
        p = (*p, 0, 0, 0, 0, 0, 0, 0)[:7]
        self.c.mav.command_long_send(target, 1, command, 0, *p)
        return self.ack(command)

    def int_(self, command: int, p1=0.0, p2=0.0, p3=0.0, z=0.0, frame=6) -> int:
        self.c.mav.command_int_send(1, 1, frame, command, 0, 0, p1, p2, p3, 0, 0, 0, z)
        return self.ack(command)

    def close(self) -> None:
        self.c.close()


def plane_cfg(**kw) -> SitlConfig:
    base = dict(
        model="holding", firmware=Firmware.ARDUPLANE, home=HOME, port=0, speedup=20.0,
        prearm_s=3.0, stream_hz=2.0,
    )  # fmt: skip
    base.update(kw)
    return SitlConfig(**base)


def airborne(**kw) -> SitlConfig:
    kw.setdefault("initial", InitialState(100.0, -50.0, 120.0, 0.5, 22.0))
    return plane_cfg(start_airborne_guided=True, **kw)


@pytest.fixture
def server_factory():
    servers: list[SitlServer] = []
    gcss: list[Gcs] = []

    def make(*cfgs: SitlConfig) -> SitlServer:
        s = SitlServer(cfgs)
        s.start()
        servers.append(s)
        return s

    make.gcs = lambda *a, **k: gcss.append(Gcs(*a, **k)) or gcss[-1]  # type: ignore[attr-defined]
    yield make
    for g in gcss:
        g.close()
    for s in servers:
        s.stop()
        assert s.error is None


def test_heartbeat_and_telemetry_contents_and_units(server_factory) -> None:
    srv = server_factory(airborne())
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    hb = g.recv("HEARTBEAT")
    assert hb.type == mav.MAV_TYPE_FIXED_WING and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == PlaneMode.GUIDED
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    gp = g.recv("GLOBAL_POSITION_INT")
    lp = g.recv("LOCAL_POSITION_NED", cond=lambda m: m.time_boot_ms == gp.time_boot_ms)
    # degE7 / mm of GLOBAL_POSITION_INT and metres of LOCAL_POSITION_NED agree (pymap3d)
    n, e, d = pymap3d.geodetic2ned(
        gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m
    )
    assert (n, e, d) == pytest.approx((lp.x, lp.y, lp.z), abs=0.02)
    assert gp.relative_alt == pytest.approx(-lp.z * 1000, abs=1)
    assert gp.alt - gp.relative_alt == pytest.approx(HOME.alt_amsl_m * 1000, abs=1)
    assert (gp.vx, gp.vy, gp.vz) == pytest.approx((lp.vx * 100, lp.vy * 100, lp.vz * 100), abs=1)
    v = math.hypot(gp.vx, gp.vy) / 100.0  # cm/s → m/s: true airspeed over ground
    assert 1.07 * 21.5 < v < 1.07 * 24.0
    assert 0 <= gp.hdg < 36000
    att = g.recv("ATTITUDE")
    assert abs(att.yaw - h.state().heading_rad) < 0.2 and abs(att.roll) < 1.25 * math.radians(45)
    hud = g.recv("VFR_HUD")
    assert hud.airspeed == pytest.approx(hud.groundspeed / 1.07, rel=0.03)
    assert hud.alt == pytest.approx(HOME.alt_amsl_m + 120.0, abs=3.0)
    gps = g.recv("GPS_RAW_INT")
    assert gps.fix_type >= 3 and gps.satellites_visible > 0
    ss = g.recv("SYS_STATUS")
    for bit in (mav.MAV_SYS_STATUS_SENSOR_GPS, mav.MAV_SYS_STATUS_AHRS, 0x10000000):
        assert ss.onboard_control_sensors_health & bit
    # the vehicle's own clock: time_boot_ms ≈ sim time since start
    t_ms = g.recv("GLOBAL_POSITION_INT").time_boot_ms
    assert abs(t_ms - h.time_boot_ms) < 2000


def test_bring_up_arming_refused_then_takeoff_then_guided(server_factory) -> None:
    srv = server_factory(plane_cfg())
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    ss = g.recv("SYS_STATUS")
    assert not ss.onboard_control_sensors_health & 0x10000000  # pre-arm not passed yet
    assert g.long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
    g.recv("STATUSTEXT", cond=lambda m: m.text.startswith("PreArm"))
    g.recv("SYS_STATUS", 10, lambda m: m.onboard_control_sensors_health & 0x10000000)
    g.c.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PlaneMode.TAKEOFF)
    assert g.ack(mav.MAVLINK_MSG_ID_SET_MODE) == mav.MAV_RESULT_ACCEPTED
    assert g.long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    g.recv("HEARTBEAT", cond=lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    # climbs to the take-off altitude (50 m), then loiters
    g.recv("GLOBAL_POSITION_INT", 15, lambda m: m.relative_alt > 48_000)
    assert h.mode == PlaneMode.TAKEOFF and h.flying
    # GUIDED commands FAILED before GUIDED is active
    assert g.int_(43000, 0, 25.0) == mav.MAV_RESULT_FAILED
    assert g.long(mav.MAV_CMD_DO_SET_MODE, 1, PlaneMode.GUIDED) == mav.MAV_RESULT_ACCEPTED
    g.recv("HEARTBEAT", cond=lambda m: m.custom_mode == PlaneMode.GUIDED)
    assert g.int_(43000, 0, 25.0) == mav.MAV_RESULT_ACCEPTED
    assert g.int_(43000, 0, 99.0) == mav.MAV_RESULT_DENIED


def test_guided_commands_int_and_long(server_factory) -> None:
    srv = server_factory(airborne())
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    # heading 270° with 4 m/s² lateral acceleration limit, as COMMAND_INT
    assert g.int_(43002, 1, 270.0, 4.0) == mav.MAV_RESULT_ACCEPTED
    assert g.int_(43002, 1, 400.0, 4.0) == mav.MAV_RESULT_DENIED
    # altitude as COMMAND_LONG: param7 relative to home
    assert g.long(43001, 0, 0, 0, 0, 0, 0, 140.0) == mav.MAV_RESULT_ACCEPTED
    # the same in COMMAND_INT with an AMSL frame
    assert g.int_(43001, z=HOME.alt_amsl_m + 140.0, frame=0) == mav.MAV_RESULT_ACCEPTED
    assert g.long(43001, 0, 0, 0, 0, 0, 0, 0.0) == mav.MAV_RESULT_DENIED
    assert g.long(43000, 0, 28.0) == mav.MAV_RESULT_ACCEPTED
    ok = srv.wait_for(
        lambda: (
            abs(h.state().alt_m - 140.0) < 1.0
            and abs(math.remainder(h.state().heading_rad + math.pi / 2, 2 * math.pi)) < 0.03
        ),
        30.0,
    )
    assert ok, h.state()
    hud = g.recv("VFR_HUD", 10, lambda m: abs(m.airspeed - 28.0) < 0.1)
    assert hud.groundspeed == pytest.approx(1.07 * 28.0, abs=0.2)
    # unknown command: UNSUPPORTED
    assert g.long(31337) == mav.MAV_RESULT_UNSUPPORTED


def test_set_attitude_target_streams_and_lapses(server_factory) -> None:
    srv = server_factory(airborne(speedup=10.0))
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    phi = math.radians(-25.0)  # a left bank; the guided loiter banks right
    q = [math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0]
    g.c.mav.set_attitude_target_send(0, 1, 1, 0b00000111, q, 0, 0, 0, 0.5)
    att = g.recv("ATTITUDE", 5, lambda m: m.roll < phi + 0.03)
    assert att.roll > phi * 1.3
    assert srv.wait_for(lambda: abs(h.state().heading_rad) > 0.0 and h.flying, 1.0)
    # no more messages: 3 s (vehicle time) after the last one the roll target lapses
    t_last = h.time_boot_ms
    assert srv.wait_for(lambda: h.time_boot_ms > t_last + 2500, 5.0)
    assert g.recv("ATTITUDE", 5).roll < 0.0  # still held until the lapse
    g.recv("ATTITUDE", 10, lambda m: m.roll > 0.1 and m.time_boot_ms > t_last + 3000)


def test_rover_velocity_yaw_rate_and_3_s_timeout(server_factory) -> None:
    cfg = SitlConfig(
        model="unicycle", firmware=Firmware.ARDUROVER, home=HOME, port=0, speedup=10.0,
        prearm_s=0.5, stream_hz=4.0,
    )  # fmt: skip
    srv = server_factory(cfg)
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    hb = g.recv("HEARTBEAT", cond=lambda m: m.custom_mode == RoverMode.MANUAL)
    assert hb.type == mav.MAV_TYPE_GROUND_ROVER
    g.recv("SYS_STATUS", 5, lambda m: m.onboard_control_sensors_health & 0x10000000)
    assert g.long(mav.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert g.long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    g.c.mav.set_position_target_local_ned_send(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 1479, 0, 0, 0, 1.2, 0, 0, 0, 0, 0, 0, 0.3
    )
    gp = g.recv("GLOBAL_POSITION_INT", 5, lambda m: math.hypot(m.vx, m.vy) > 100)
    assert math.hypot(gp.vx, gp.vy) == pytest.approx(120, abs=2)
    assert h.state().turn_rate_rad_s == pytest.approx(0.3)
    # the rover stops 3 s (its own time) after the last target
    g.recv("GLOBAL_POSITION_INT", 8, lambda m: m.vx == 0 and m.vy == 0)
    assert h.state().speed_mps == 0.0 and h.time_boot_ms > 3000


def test_message_interval_rate_and_denied_cap(server_factory) -> None:
    srv = server_factory(airborne(speedup=1.0, stream_hz=1.0))
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    mid = mav.MAVLINK_MSG_ID_ATTITUDE
    assert g.long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 20_000) == mav.MAV_RESULT_DENIED  # 50 Hz
    assert g.long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 50_000) == mav.MAV_RESULT_ACCEPTED
    assert g.long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 50_000) == mav.MAV_RESULT_FAILED
    g.recv("ATTITUDE")
    stamps = [g.recv("ATTITUDE").time_boot_ms for _ in range(21)]
    period = (stamps[-1] - stamps[0]) / 20.0
    assert period == pytest.approx(50.0, abs=3.0)  # 20 Hz on the vehicle's clock
    # disable it
    assert g.long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1) == mav.MAV_RESULT_ACCEPTED
    g.c.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1)
    stamps = [g.recv("GLOBAL_POSITION_INT").time_boot_ms for _ in range(11)]
    assert (stamps[-1] - stamps[0]) / 10.0 == pytest.approx(100.0, abs=5.0)
    g.c.mav.command_long_send(1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, mid, 0, 0, 0, 0, 0, 0)
    assert g.recv("MESSAGE_INTERVAL").interval_us == -1  # sent before the ACK, as ArduPilot
    assert g.ack(mav.MAV_CMD_GET_MESSAGE_INTERVAL) == mav.MAV_RESULT_ACCEPTED
    assert h.stats.rx_wrong_target == 0


def test_garbage_crc_unknown_wrong_target_and_nan_are_counted(server_factory) -> None:
    srv = server_factory(airborne())
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    g.recv("HEARTBEAT")
    sock = g.c.port
    addr = ("127.0.0.1", h.port)
    sock.sendto(b"\x00\x01garbage bytes that are not mavlink" * 3, addr)
    good = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav.MAVLink(None, 255, 190))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    sock.sendto(bytes(bad_crc), addr)
    unknown = bytearray(good)
    unknown[7:10] = (50000).to_bytes(3, "little")  # a message id no dialect knows
    sock.sendto(bytes(unknown), addr)
    g.c.mav.command_long_send(7, 1, 43000, 0, 0, 25.0, 0, 0, 0, 0, 0)  # sysid 7: not us
    g.c.mav.set_attitude_target_send(0, 1, 1, 0b111, [math.nan, 0, 0, 0], 0, 0, 0, 0.5)
    assert g.long(43000, 0, math.nan) == mav.MAV_RESULT_DENIED
    ok = srv.wait_for(
        lambda: (
            (s := h.stats).rx_bad_data >= 1
            and s.rx_bad_crc >= 1
            and s.rx_unknown_msgid + s.rx_bad_crc >= 2
            and s.rx_wrong_target == 1
            and s.rx_nan == 2
        ),
        5.0,
    )
    assert ok, h.stats
    # still flying and answering
    assert g.int_(43002, 1, 90.0, 3.0) == mav.MAV_RESULT_ACCEPTED
    t0 = h.time_boot_ms
    g.recv("HEARTBEAT", cond=lambda m: m.custom_mode == PlaneMode.GUIDED)
    assert h.time_boot_ms > t0 and h.flying and srv.error is None


def test_signing_rejects_unsigned_and_wrongly_signed(server_factory) -> None:
    srv = server_factory(airborne(signing_key=KEY))
    h = srv.vehicle(1)
    good = server_factory.gcs(h.port, key=KEY)
    hb = good.recv("HEARTBEAT")
    assert hb._signed  # the vehicle signs what it sends
    assert good.long(43000, 0, 26.0) == mav.MAV_RESULT_ACCEPTED
    unsigned = server_factory.gcs(h.port, sysid=254)
    unsigned.c.mav.command_long_send(1, 1, 43000, 0, 0, 27.0, 0, 0, 0, 0, 0)
    wrong = server_factory.gcs(h.port, sysid=253, key=bytes(32))
    wrong.c.mav.command_long_send(1, 1, 43000, 0, 0, 27.0, 0, 0, 0, 0, 0)
    ok = srv.wait_for(
        lambda: h.stats.rx_unsigned_rejected >= 2 and h.stats.rx_bad_signature >= 2, 5.0
    )
    assert ok, h.stats
    assert h.stats.commands_accepted == 1
    assert h.stats.commands_denied == 0


def test_tlog_is_read_back_by_mavlogdump(server_factory, tmp_path) -> None:
    path = tmp_path / "v1.tlog"
    srv = server_factory(airborne(tlog_path=str(path)))
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    assert g.int_(43002, 1, 45.0, 2.0) == mav.MAV_RESULT_ACCEPTED
    g.recv("GLOBAL_POSITION_INT")
    srv.stop()
    tool = os.path.join(os.path.dirname(sys.executable), "mavlogdump.py")
    out = subprocess.run(
        [sys.executable, tool, "--types", "HEARTBEAT,COMMAND_INT,COMMAND_ACK", str(path)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    assert "HEARTBEAT" in out and "COMMAND_ACK" in out and "COMMAND_INT" in out
    assert "custom_mode : 15" in out
    assert "command : 43002" in out


def test_several_vehicles_distinct_ports_and_sysids(server_factory) -> None:
    cfgs = [
        airborne(sysid=1),
        airborne(sysid=2, initial=InitialState(0.0, 300.0, 80.0, 0.0, 20.0)),
        SitlConfig(
            model="unicycle", firmware=Firmware.ARDUROVER, home=HOME, port=0, sysid=3,
            speedup=20.0, prearm_s=0.0,
        ),
    ]  # fmt: skip
    srv = server_factory(*cfgs)
    ports = {h.port for h in srv.vehicles}
    assert len(ports) == 3
    for h in srv.vehicles:
        g = server_factory.gcs(h.port)
        hb = g.recv("HEARTBEAT")
        assert hb.get_srcSystem() == h.sysid
        want = mav.MAV_TYPE_GROUND_ROVER if h.sysid == 3 else mav.MAV_TYPE_FIXED_WING
        assert hb.type == want
    # a command to sysid 2 on vehicle 2's port changes only vehicle 2
    g2 = server_factory.gcs(srv.vehicle(2).port)
    g2.c.mav.command_long_send(2, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, PlaneMode.LOITER, 0, 0, 0, 0, 0)
    assert g2.ack(mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED
    assert srv.vehicle(2).mode == PlaneMode.LOITER
    assert srv.vehicle(1).mode == PlaneMode.GUIDED
    with pytest.raises(ValueError, match="sysid"):
        srv.vehicle(9)
    with pytest.raises(ValueError, match="distinct system ids"):
        SitlServer([airborne(sysid=1), airborne(sysid=1)])


def test_copter_heartbeat_takeoff_velocity_and_3_s_timeout(server_factory) -> None:
    cfg = SitlConfig(
        model="unicycle", firmware=Firmware.ARDUCOPTER, home=HOME, port=0, speedup=10.0,
        prearm_s=0.5, stream_hz=4.0,
    )  # fmt: skip
    srv = server_factory(cfg)
    h = srv.vehicle(1)
    g = server_factory.gcs(h.port)
    hb = g.recv("HEARTBEAT")
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    g.recv("SYS_STATUS", 5, lambda m: m.onboard_control_sensors_health & 0x10000000)
    assert g.long(mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED  # GUIDED
    g.recv("HEARTBEAT", 5, lambda m: m.custom_mode == 4)
    assert g.long(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == mav.MAV_RESULT_FAILED
    assert g.long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert g.long(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == mav.MAV_RESULT_ACCEPTED
    gp = g.recv("GLOBAL_POSITION_INT", 10, lambda m: m.relative_alt >= 4990)
    assert gp.relative_alt <= 5010
    assert g.long(43000, 0, 5.0) == mav.MAV_RESULT_UNSUPPORTED  # GUIDED_CHANGE_SPEED
    g.c.mav.set_position_target_local_ned_send(
        0, 1, 1, mav.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, 1.2, 0, 0, 0, 0, 0, 0, 0.3
    )
    gp = g.recv("GLOBAL_POSITION_INT", 5, lambda m: math.hypot(m.vx, m.vy) > 100)
    assert math.hypot(gp.vx, gp.vy) == pytest.approx(120, abs=2)
    assert h.state().turn_rate_rad_s == pytest.approx(0.3)
    # 3 s (its own time) after the last target it stops and hovers
    g.recv("GLOBAL_POSITION_INT", 8, lambda m: m.vx == 0 and m.vy == 0)
    assert h.flying and h.state().alt_m == pytest.approx(5.0, abs=0.01)


def test_sitl_altitude_is_height_above_home_as_the_adapters_read_it():
    """Issue 10 item 6: the SITL reported the tangent plane's height as AMSL − home, the
    adapters read AMSL − home as alt_m: 2 m apart at 5 km.  Now one convention."""
    from bridges.mavlink.geodetic import LocalFrame
    from sim.sitl.endpoint import VehicleEndpoint
    from sim.vehicle import InitialState as IS

    home = GeoPoint(-35.363262, 149.165237, 584.0)
    cfg = SitlConfig(model="holding", firmware=Firmware.ARDUPLANE, home=home, port=0,
                     start_airborne_guided=True, prearm_s=0.0,
                     initial=IS(5000.0, -3000.0, 120.0, 0.3, 20.0))  # fmt: skip
    v = VehicleEndpoint(cfg)
    try:
        lat, lon, amsl = v.geo()
        n, e, alt = LocalFrame(home).to_local(lat, lon, amsl)
    finally:
        v.close()
    assert amsl == pytest.approx(584.0 + 120.0, abs=1e-6)
    assert alt == pytest.approx(120.0, abs=1e-3)
    assert (n, e) == pytest.approx((5000.0, -3000.0), abs=0.05)
