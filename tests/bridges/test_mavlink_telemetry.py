"""Telemetry decoding into VehicleState (no sockets): frames, units, Euler turn rate,
invalid fields, clock offset."""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from bridges.mavlink import units
from bridges.mavlink.clock import ClockSync, TimeBase
from bridges.mavlink.geodetic import GeoPoint, LocalFrame
from bridges.mavlink.telemetry import (
    PositionSource,
    SpeedSource,
    TelemetryConfig,
    TelemetryDecoder,
)

HOME = GeoPoint(-35.363262, 149.165237, 584.0)
FRAME = LocalFrame(HOME)


def gpi(t_ms, n, e, alt, vn=0.0, ve=0.0, vd=0.0, hdg_rad=0.0, hdg=None):
    lat, lon, amsl = FRAME.from_local(n, e, alt)
    return m2.MAVLink_global_position_int_message(
        t_ms,
        units.deg_to_deg_e7(lat),
        units.deg_to_deg_e7(lon),
        units.m_to_mm(amsl),
        units.m_to_mm(alt),
        units.mps_to_cm_s(vn),
        units.mps_to_cm_s(ve),
        units.mps_to_cm_s(vd),
        units.rad_to_heading_cdeg(hdg_rad) if hdg is None else hdg,
    )


def att(t_ms, roll=0.0, pitch=0.0, yaw=0.0, p=0.0, q=0.0, r=0.0):
    return m2.MAVLink_attitude_message(t_ms, roll, pitch, yaw, p, q, r)


def vfr(air, ground):
    return m2.MAVLink_vfr_hud_message(air, ground, 0, 50, 0.0, 0.0)


def test_state_from_messages_matches_truth():
    d = TelemetryDecoder(FRAME, TelemetryConfig(time_base=TimeBase.VEHICLE))
    d.update(vfr(21.0, 20.0), 0.0)
    d.update(att(1000, yaw=math.radians(-30.0), r=0.1), 0.0)
    s = d.update(gpi(1000, 1234.5, -678.9, 100.0, vn=17.3, ve=-10.0, vd=-1.5), 0.0)
    assert s is not None
    assert s.t_s == 1.0
    assert math.isclose(s.north_m, 1234.5, abs_tol=0.02)
    assert math.isclose(s.east_m, -678.9, abs_tol=0.02)
    assert math.isclose(s.alt_m, 100.0, abs_tol=0.002)
    assert math.isclose(s.heading_rad, math.radians(-30.0), abs_tol=1e-6)
    assert s.speed_mps == 21.0  # airspeed by default
    assert math.isclose(s.turn_rate_rad_s, 0.1)
    assert math.isclose(s.climb_rate_mps, 1.5)


def test_euler_turn_rate_in_banked_turn():
    # coordinated turn: ψ̇ = 0.3, φ = 30°, θ = 5° → body rates p = -ψ̇ sin θ,
    # q = ψ̇ cos θ sin φ, r = ψ̇ cos θ cos φ
    psi_dot, phi, theta = 0.3, math.radians(30.0), math.radians(5.0)
    p = -psi_dot * math.sin(theta)
    q = psi_dot * math.cos(theta) * math.sin(phi)
    r = psi_dot * math.cos(theta) * math.cos(phi)
    d = TelemetryDecoder(FRAME)
    d.update(gpi(500, 0, 0, 50), 10.0)
    s = d.update(att(520, phi, theta, 1.0, p, q, r), 10.02)
    assert math.isclose(s.turn_rate_rad_s, psi_dot, rel_tol=1e-9)
    raw = TelemetryDecoder(FRAME, TelemetryConfig(euler_turn_rate=False))
    raw.update(gpi(500, 0, 0, 50), 10.0)
    assert raw.update(att(520, phi, theta, 1.0, p, q, r), 10.02).turn_rate_rad_s < 0.9 * psi_dot


def test_invalid_fields_never_crash():
    d = TelemetryDecoder(FRAME)
    nan = float("nan")
    assert d.update(att(100, nan, 0.0, 0.0), 0.0) is None
    assert d.update(vfr(nan, float("inf")), 0.0) is None
    # lat = lon = 0 is ArduPilot's "no position yet"
    zero = m2.MAVLink_global_position_int_message(100, 0, 0, 0, 0, 0, 0, 0, 65535)
    assert d.update(zero, 0.0) is None
    # unknown heading, no attitude, no velocity: no state yet, but no exception
    assert d.update(gpi(200, 10, 10, 10, hdg=units.UINT16_MAX), 0.0) is None
    # with velocity the course over ground is used
    s = d.update(gpi(300, 10, 10, 10, vn=0.0, ve=5.0, hdg=units.UINT16_MAX), 0.0)
    assert s is not None and math.isclose(s.heading_rad, math.pi / 2, abs_tol=1e-6)
    assert d.status.invalid_fields["ATTITUDE"] == 1
    assert d.status.invalid_fields["GLOBAL_POSITION_INT.hdg"] == 2
    # a message with a broken field type is counted, not raised
    bad = att(400)
    bad.roll = "x"
    assert d.update(bad, 0.0) is None


def test_heading_falls_back_to_hdg_when_attitude_stale():
    d = TelemetryDecoder(FRAME, TelemetryConfig(attitude_max_age_s=0.5))
    d.update(att(1000, yaw=0.2), 0.0)
    s = d.update(gpi(2000, 0, 0, 10, hdg_rad=1.0), 0.0)
    assert math.isclose(s.heading_rad, 1.0, abs_tol=1e-3)


def test_signed_groundspeed_and_rates():
    d = TelemetryDecoder(
        FRAME, TelemetryConfig(speed_source=SpeedSource.SIGNED_GROUNDSPEED, rate_filter_tau_s=0.0)
    )
    d.update(att(0, yaw=0.0, r=0.0), 0.0)
    s = d.update(gpi(0, 0, 0, 0, vn=-2.0), 0.0)
    assert math.isclose(s.speed_mps, -2.0)
    d.update(att(100, yaw=0.0, r=0.05), 0.1)
    s = d.update(gpi(100, -0.2, 0, 0, vn=-1.0), 0.1)
    assert math.isclose(s.speed_rate_mps2, 10.0, rel_tol=1e-6)  # (-1 - -2)/0.1 with τ = 0
    assert math.isclose(s.turn_accel_rad_s2, 0.5, rel_tol=1e-6)  # (0.05 - 0)/0.1


def test_dead_reckoning_to_attitude_time():
    d = TelemetryDecoder(FRAME, TelemetryConfig(time_base=TimeBase.VEHICLE))
    d.update(gpi(1000, 0, 0, 10, vn=10.0, vd=-2.0), 0.0)
    s = d.update(att(1200, yaw=0.0), 0.0)
    assert math.isclose(s.north_m, 2.0, abs_tol=0.02) and math.isclose(s.alt_m, 10.4, abs_tol=1e-3)
    assert s.t_s == 1.2


def test_local_position_source():
    d = TelemetryDecoder(FRAME, TelemetryConfig(position_source=PositionSource.LOCAL))
    d.update(att(10, yaw=0.5), 0.0)
    s = d.update(m2.MAVLink_local_position_ned_message(10, 3.0, 4.0, -5.0, 1, 0, 0), 0.0)
    assert (s.north_m, s.east_m, s.alt_m) == (3.0, 4.0, 5.0)


def test_status_messages():
    d = TelemetryDecoder(FRAME)
    d.update(m2.MAVLink_heartbeat_message(1, 3, 128 | 1, 15, 4, 3), 0.0)
    assert d.status.armed and d.status.custom_mode == 15
    bits = 0x10000000 | 0x200000
    d.update(m2.MAVLink_sys_status_message(bits, bits, 0x200000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), 0.0)
    assert d.status.prearm_ok is False and d.status.ahrs_ok is True
    d.update(m2.MAVLink_gps_raw_int_message(0, 3, 1, 1, 1, 1, 1, 1, 1, 9), 0.0)
    assert d.status.gps_fix_type == 3 and d.status.satellites == 9
    # a GCS heartbeat does not overwrite the vehicle's mode
    d.update(m2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 0.0)
    assert d.status.custom_mode == 15


def test_clock_offset_is_minimum_delay_and_resets_on_reboot():
    c = ClockSync(window_s=5.0)
    # vehicle clock = local - 100 s; delays 3, 1, 2 ms
    for k, delay in enumerate((0.003, 0.001, 0.002)):
        c.add(10.0 + 0.1 * k, 110.0 + 0.1 * k + delay)
    assert math.isclose(c.offset_s, 100.001, abs_tol=1e-9)
    assert math.isclose(c.to_local(12.0), 112.001) and math.isclose(c.to_vehicle(112.001), 12.0)
    c.add(0.5, 200.0)  # reboot: vehicle clock restarted
    assert c.reboots == 1 and math.isclose(c.offset_s, 199.5)


def test_local_time_base_stamps_with_offset():
    d = TelemetryDecoder(FRAME)
    d.update(att(5000, yaw=0.0), 1000.004)
    s = d.update(gpi(5040, 0, 0, 10), 1000.042)
    assert s.t_s == pytest.approx(5.04 + 995.002, abs=1e-9)
