"""ArduPlane / ArduRover command semantics of the SITL emulators (no sockets)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl.config import Firmware, GeoPoint, PlaneMode, RoverMode, SitlConfig
from sim.sitl.firmware import (
    ACCEPTED,
    DENIED,
    FAILED,
    Command,
    PlaneEmulator,
    RoverEmulator,
    command_long_as_int,
)
from sim.vehicle import InitialState

HOME = GeoPoint(47.0, 8.0, 400.0)


def plane(**kw) -> PlaneEmulator:
    base = dict(model="holding", firmware=Firmware.ARDUPLANE, home=HOME, port=0)
    base.update(kw)
    return PlaneEmulator(SitlConfig(**base))


def airborne_plane(**kw) -> PlaneEmulator:
    return plane(start_airborne_guided=True, initial=InitialState(0.0, 0.0, 100.0, 0.0, 20.0), **kw)


def run(emu, t_s: float) -> None:
    dt = emu.cfg.physics_dt_s
    for _ in range(round(t_s / dt)):
        emu.step(dt)


def cmd(command: int, *p: float, frame: int = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, z: float = 0.0):
    p = (*p, 0.0, 0.0, 0.0, 0.0)[:4]
    return Command(command, frame, *p, 0.0, 0.0, z)


ARM = cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)


def test_arming_refused_until_fix_ekf_and_prearm() -> None:
    emu = plane(prearm_s=4.0)
    assert emu.mode == PlaneMode.INITIALISING
    assert emu.handle_command(ARM) == FAILED
    run(emu, 2.0)  # GPS fix but EKF not yet
    assert emu.gps_fix_type == 3 and not emu.prearm_ok
    assert emu.sensors_health() & mav.MAV_SYS_STATUS_SENSOR_GPS
    assert not emu.sensors_health() & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert emu.handle_command(ARM) == FAILED
    assert any("PreArm" in t for _, t in emu.texts)
    run(emu, 2.1)
    assert emu.prearm_ok and emu.sensors_health() & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert emu.sensors_health() & mav.MAV_SYS_STATUS_AHRS
    assert emu.handle_command(ARM) == ACCEPTED and emu.armed
    assert emu.base_mode() & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_force_arm_magic_and_disarm_in_flight_refused() -> None:
    emu = plane(prearm_s=4.0)
    run(emu, 1.5)
    assert emu.handle_command(cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196)) == ACCEPTED
    emu2 = airborne_plane()
    assert emu2.handle_command(cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)) == FAILED
    assert emu2.armed


def test_takeoff_climbs_to_takeoff_alt_then_loiters() -> None:
    emu = plane(prearm_s=1.0)
    run(emu, 1.1)
    assert emu.set_mode(PlaneMode.TAKEOFF)
    assert emu.handle_command(ARM) == ACCEPTED
    run(emu, 5.0)
    assert emu.flying
    run(emu, 40.0)
    st = emu.vehicle_state()
    assert st.alt_m == pytest.approx(50.0, abs=2.0)
    assert not emu.takeoff_climbing
    # loitering: turning, and staying around the take-off loiter point
    cn, ce = emu.loiter_center
    ds = []
    for _ in range(60):
        run(emu, 0.5)
        s = emu.vehicle_state()
        ds.append(math.hypot(s.north_m - cn, s.east_m - ce))
    r = emu.loiter_radius_m()
    assert 60.0 <= r < 120.0
    assert max(ds[20:]) < 1.3 * r and min(ds[20:]) > 0.7 * r
    assert emu.mode == PlaneMode.TAKEOFF


def test_guided_commands_failed_outside_guided_and_denied_on_bad_params() -> None:
    emu = airborne_plane()
    assert emu.set_mode(PlaneMode.LOITER)
    for c in (
        cmd(43000, 0, 25.0),
        cmd(43001, z=120.0),
        cmd(43002, 1, 90.0, 2.0),
    ):
        assert emu.handle_command(c) == FAILED
    assert emu.set_mode(PlaneMode.GUIDED)
    assert emu.handle_command(cmd(43000, 1, 25.0)) == DENIED  # groundspeed refused
    assert emu.handle_command(cmd(43000, 0, 40.0)) == DENIED  # above AIRSPEED_MAX
    assert emu.handle_command(cmd(43000, 0, 5.0)) == DENIED  # below AIRSPEED_MIN
    assert emu.handle_command(cmd(43001, z=0.0)) == DENIED
    assert emu.handle_command(cmd(43001, z=-1.0)) == DENIED
    assert emu.handle_command(cmd(43001, frame=mav.MAV_FRAME_LOCAL_NED, z=50.0)) == DENIED
    assert emu.handle_command(cmd(43002, 1, 360.0, 2.0)) == DENIED
    assert emu.handle_command(cmd(43002, 1, -1.0, 2.0)) == DENIED
    assert emu.handle_command(cmd(43002, 7, 90.0, 2.0)) == DENIED
    assert emu.handle_command(cmd(43000, 0, float("nan"))) == DENIED
    assert emu.handle_command(cmd(43000, 0, 25.0)) == ACCEPTED
    assert emu.handle_command(cmd(43001, z=120.0)) == ACCEPTED
    assert emu.handle_command(cmd(43002, 1, 90.0, 2.0)) == ACCEPTED


def test_command_long_altitude_is_relative_to_home_and_int_frames() -> None:
    emu = airborne_plane()
    c = command_long_as_int(43001, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 130.0))
    assert c.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT and c.z == 130.0
    assert emu.handle_command(c) == ACCEPTED
    assert emu.g_alt_target == 130.0
    amsl = cmd(43001, frame=mav.MAV_FRAME_GLOBAL, z=HOME.alt_m + 90.0)
    assert emu.handle_command(amsl) == ACCEPTED
    assert emu.g_alt_target == pytest.approx(90.0)
    run(emu, 40.0)
    assert emu.vehicle_state().alt_m == pytest.approx(90.0, abs=0.5)


def test_nonzero_altitude_rate_crawls() -> None:
    """ArduPlane adds p3·Δt in centimetres per update: p3 = 2 moves the target 2 cm/s."""
    emu = airborne_plane()
    assert emu.handle_command(cmd(43001, 0, 0, 2.0, z=150.0)) == ACCEPTED
    run(emu, 10.0)
    assert emu.g_alt_now == pytest.approx(100.0 + 0.2, abs=0.01)


def test_targets_reset_on_entering_guided() -> None:
    emu = airborne_plane()
    assert emu.handle_command(cmd(43000, 0, 30.0)) == ACCEPTED
    assert emu.handle_command(cmd(43002, 1, 180.0, 3.0)) == ACCEPTED
    assert emu.set_mode(PlaneMode.GUIDED)  # re-entering GUIDED resets the targets
    assert emu.g_airspeed_target is None and emu.g_heading is None
    run(emu, 20.0)
    assert emu.airspeed_mps() == pytest.approx(emu.cruise_mps, abs=0.1)


def test_heading_hold_turn_rate_from_lateral_accel_limit() -> None:
    """Turn rate at the bank limit atan(p3/g): ≈ 0.75·p3/V_tas (realistic airframe)."""
    emu = airborne_plane()
    assert emu.handle_command(cmd(43002, 1, 179.0, 3.0)) == ACCEPTED
    run(emu, 6.0)
    v = emu.vehicle_state().speed_mps
    assert emu.vehicle_state().turn_rate_rad_s == pytest.approx(0.75 * 3.0 / v, rel=0.02)
    run(emu, 60.0)
    assert emu.vehicle_state().heading_rad == pytest.approx(math.radians(179.0), abs=0.02)
    ideal = airborne_plane(realistic=False)
    assert ideal.handle_command(cmd(43002, 1, 179.0, 3.0)) == ACCEPTED
    run(ideal, 6.0)
    v = ideal.vehicle_state().speed_mps
    assert ideal.vehicle_state().turn_rate_rad_s == pytest.approx(3.0 / v, rel=0.02)


def _att(roll: float = 0.0, pitch: float = 0.0, thrust: float = 0.5, mask: int = 0b00000111):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    q = [cr * cp, sr * cp, cr * sp, -sr * sp]
    return mav.MAVLink_set_attitude_target_message(0, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust)


def test_set_attitude_target_roll_then_lapse_after_3_s() -> None:
    emu = airborne_plane()
    phi = math.radians(25.0)
    emu.handle_set_attitude_target(_att(phi))
    run(emu, 2.5)
    assert emu.s.roll_rad == pytest.approx(phi, abs=0.02)
    run(emu, 1.0)  # 3.5 s after the only message: lapsed, back to the guided loiter
    assert emu._fresh(emu.forced_roll) is None
    emu.set_mode(PlaneMode.LOITER)
    emu.handle_set_attitude_target(_att(phi))  # ignored outside GUIDED
    assert emu.forced_roll is None


def test_rover_velocity_and_yaw_rate_then_stop_after_3_s() -> None:
    cfg = SitlConfig(model="unicycle", firmware=Firmware.ARDUROVER, home=HOME, port=0, prearm_s=0.0)
    emu = RoverEmulator(cfg)
    assert emu.set_mode(RoverMode.GUIDED) and emu.handle_command(ARM) == ACCEPTED
    m = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 1479, 0, 0, 0, 1.5, 0.0, 0, 0, 0, 0, 0, 0.2
    )
    emu.handle_set_position_target_local_ned(m)
    run(emu, 2.0)
    st = emu.vehicle_state()
    assert st.speed_mps == pytest.approx(1.5) and st.turn_rate_rad_s == pytest.approx(0.2)
    run(emu, 1.1)
    assert emu.vehicle_state().speed_mps == 0.0  # stopped 3 s after the last target
    # accelerations not masked: ignored (ArduRover prints "set ACC_IGNORE")
    emu.handle_set_position_target_local_ned(
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 1479 & ~0b111000000, 0, 0, 0, 1.5, 0, 0, 0, 0,
            0, 0, 0.2,
        )
    )  # fmt: skip
    run(emu, 0.5)
    assert emu.vehicle_state().speed_mps == 0.0
    # negative vx with a yaw rate: reverse at |v|
    emu.handle_set_position_target_local_ned(
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 1479, 0, 0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0.0
        )
    )
    run(emu, 0.5)
    assert emu.vehicle_state().speed_mps == pytest.approx(-1.0)
    # SET_ATTITUDE_TARGET: thrust × WP_SPEED and body yaw rate
    emu.handle_set_attitude_target(
        mav.MAVLink_set_attitude_target_message(
            0, 1, 1, mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], 0, 0, -0.3, 0.5
        )
    )
    run(emu, 0.5)
    st = emu.vehicle_state()
    assert st.speed_mps == pytest.approx(0.5 * 2.0) and st.turn_rate_rad_s == pytest.approx(-0.3)


def test_rover_guided_commands_ignored_outside_guided() -> None:
    cfg = SitlConfig(model="unicycle", firmware=Firmware.ARDUROVER, home=HOME, port=0, prearm_s=0.0)
    emu = RoverEmulator(cfg)
    assert emu.set_mode(RoverMode.HOLD) and emu.handle_command(ARM) == ACCEPTED
    emu.handle_set_position_target_local_ned(
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 1479, 0, 0, 0, 1.5, 0, 0, 0, 0, 0, 0, 0.2
        )
    )
    run(emu, 1.0)
    assert emu.vehicle_state().speed_mps == 0.0
    assert emu.handle_command(cmd(43000, 0, 1.0)) != ACCEPTED  # plane-only command
    assert not emu.set_mode(99)
