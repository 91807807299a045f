"""ArduPlane / ArduRover command semantics of the SITL emulators (no sockets)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl.config import CopterMode, Firmware, GeoPoint, PlaneMode, RoverMode, SitlConfig
from sim.sitl.firmware import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    Command,
    CopterEmulator,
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
    amsl = cmd(43001, frame=mav.MAV_FRAME_GLOBAL, z=HOME.alt_amsl_m + 90.0)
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


# -- ArduCopter ---------------------------------------------------------------------------


def copter(**kw) -> CopterEmulator:
    base = dict(model="unicycle", firmware=Firmware.ARDUCOPTER, home=HOME, port=0, prearm_s=1.0)
    base.update(kw)
    return CopterEmulator(SitlConfig(**base))


def takeoff(alt: float, p3: float = 0.0) -> Command:
    return command_long_as_int(mav.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, p3, 0.0, 0.0, 0.0, alt))


def spt(frame: int, mask: int, vx=0.0, vy=0.0, vz=0.0, yaw=0.0, yaw_rate=0.0):
    return mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, 0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, yaw, yaw_rate
    )


def flying_copter(alt: float = 10.0, heading: float = 0.0) -> CopterEmulator:
    emu = copter(initial=InitialState(0.0, 0.0, 0.0, heading, 0.0))
    run(emu, 1.1)
    assert emu.set_mode(CopterMode.GUIDED) and emu.handle_command(ARM) == ACCEPTED
    assert emu.handle_command(takeoff(alt)) == ACCEPTED
    run(emu, alt / emu.limits.max_climb_rate_mps + 0.5)
    return emu


def test_copter_boot_heartbeat_and_prearm() -> None:
    emu = copter(prearm_s=2.0)
    # Copter has no INITIALISING mode number: STABILIZE while it initialises
    assert emu.mode == CopterMode.STABILIZE and emu.system_status() == mav.MAV_STATE_CALIBRATING
    assert emu.handle_command(ARM) == FAILED
    assert not emu.set_mode(CopterMode.GUIDED)
    run(emu, 2.1)
    assert emu.prearm_ok and emu.set_mode(CopterMode.GUIDED)
    bm = emu.base_mode()
    assert bm & mav.MAV_MODE_FLAG_GUIDED_ENABLED and bm & mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    assert not bm & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert emu.handle_command(ARM) == ACCEPTED
    assert emu.base_mode() & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert not emu.set_mode(16)  # no such Copter mode


def test_copter_takeoff_rules_and_climb_at_wpnav_speed_up() -> None:
    emu = copter()
    run(emu, 1.1)
    assert emu.set_mode(CopterMode.GUIDED)
    assert emu.handle_command(takeoff(10.0)) == FAILED  # disarmed
    assert emu.handle_command(ARM) == ACCEPTED
    assert emu.set_mode(CopterMode.STABILIZE)
    assert emu.handle_command(takeoff(10.0)) == FAILED  # STABILIZE has no user take-off
    assert emu.set_mode(CopterMode.ALT_HOLD)
    assert emu.handle_command(takeoff(10.0)) == FAILED  # ALT_HOLD only without navigation
    assert emu.set_mode(CopterMode.GUIDED)
    assert emu.handle_command(takeoff(-1.0)) == FAILED  # downwards
    assert emu.handle_command(takeoff(float("nan"))) == DENIED
    assert emu.handle_command(takeoff(10.0)) == ACCEPTED and emu.flying
    assert emu.handle_command(takeoff(20.0)) == FAILED  # not landed any more
    rate = emu.limits.max_climb_rate_mps  # WPNAV_SPEED_UP
    run(emu, 2.0)
    assert emu.vehicle_state().alt_m == pytest.approx(2.0 * rate, abs=0.06)
    assert emu.vehicle_state().speed_mps == 0.0
    run(emu, 10.0 / rate)
    st = emu.vehicle_state()
    assert st.alt_m == pytest.approx(10.0, abs=1e-9) and emu.sub == "hold"
    # disarm in flight refused (not forced)
    assert emu.handle_command(cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)) == FAILED


def test_copter_body_velocity_yaw_rate_then_stop_after_3_s() -> None:
    emu = flying_copter(heading=0.5)
    # 1479: velocity + yaw rate; BODY_NED: vx along the nose, vz down
    emu.handle_set_position_target_local_ned(
        spt(mav.MAV_FRAME_BODY_NED, 1479, vx=3.0, vz=-1.0, yaw_rate=0.2)
    )
    run(emu, 0.02)
    assert emu.speed_cmd == pytest.approx(3.0) and emu.turn_cmd == pytest.approx(0.2)
    # kinematics (4.2): the unicycle arc, radius V/ω, independent of this emulator's stepping
    x0 = emu.x
    t0 = emu.t_s
    for _ in range(50):  # stream at 50 Hz: body velocity re-rotated to the current yaw
        emu.handle_set_position_target_local_ned(
            spt(mav.MAV_FRAME_BODY_NED, 1479, vx=3.0, vz=-1.0, yaw_rate=0.2)
        )
        run(emu, 0.02)
    st = emu.vehicle_state()
    tau = emu.t_s - t0
    assert st.heading_rad == pytest.approx(x0[2] + 0.2 * tau, abs=1e-9)
    r = 3.0 / 0.2
    n1 = x0[0] + r * (math.sin(x0[2] + 0.2 * tau) - math.sin(x0[2]))
    e1 = x0[1] - r * (math.cos(x0[2] + 0.2 * tau) - math.cos(x0[2]))
    assert math.hypot(st.north_m - n1, st.east_m - e1) < 0.05
    assert st.alt_m == pytest.approx(x0[5] + 1.0 * tau, abs=1e-6)  # vz = -1 → climb 1 m/s
    # nothing for 3 s: zero velocity, stop rotating, hold altitude
    run(emu, 3.05)
    st = emu.vehicle_state()
    assert st.speed_mps == 0.0 and st.turn_rate_rad_s == 0.0 and st.climb_rate_mps == 0.0
    alt = st.alt_m
    run(emu, 1.0)
    assert emu.vehicle_state().alt_m == pytest.approx(alt) and emu.flying


def test_copter_frames_local_and_offset_yaw_angle_and_bad_input() -> None:
    emu = flying_copter(heading=0.0)
    # LOCAL_NED: earth frame; the copter flies the component along its heading (north)
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_LOCAL_NED, 1479, vx=2.0, vy=2.0))
    run(emu, 0.02)
    assert emu.speed_cmd == pytest.approx(2.0)
    emu.handle_set_position_target_local_ned(
        spt(mav.MAV_FRAME_LOCAL_OFFSET_NED, 1479, vx=-1.5, yaw_rate=-0.3)
    )
    run(emu, 0.02)
    assert emu.speed_cmd == pytest.approx(-1.5) and emu.turn_cmd == pytest.approx(-0.3)
    # yaw angle (rate ignored: 0b1000_0000_0000 | 455 = 2503), BODY_OFFSET_NED: relative yaw
    psi0 = emu.x[2]
    emu.handle_set_position_target_local_ned(
        spt(mav.MAV_FRAME_BODY_OFFSET_NED, 2503, vx=1.0, yaw=0.4)
    )
    run(emu, 8.0 * 0.02)
    for _ in range(150):
        emu.handle_set_position_target_local_ned(
            spt(mav.MAV_FRAME_LOCAL_NED, 2503, vx=0.0, yaw=psi0 + 0.4)
        )
        run(emu, 0.02)
    assert emu.x[2] == pytest.approx(psi0 + 0.4, abs=0.01)
    # accel feed-forward accepted by Copter (unlike Rover): 1479 & ~448 still flies velocity
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_LOCAL_NED, 1479 & ~448, vx=1.0))
    run(emu, 0.02)
    assert emu.sub == "vel" and emu.vel_target is not None
    # unsupported frame → ModeGuided::init(true): stop and hold
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_GLOBAL_INT, 1479, vx=2.0))
    assert emu.sub == "hold" and emu.vel_target is None
    # force-set with acceleration used → stop
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_LOCAL_NED, 1479, vx=2.0))
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_LOCAL_NED, (1479 & ~448) | 512))
    assert emu.sub == "hold"
    # everything ignored → stop
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_LOCAL_NED, 1479, vx=2.0))
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_LOCAL_NED, 0b110111111111))
    assert emu.sub == "hold"
    # outside GUIDED: ignored
    assert emu.set_mode(CopterMode.LOITER)
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_LOCAL_NED, 1479, vx=2.0))
    run(emu, 0.5)
    assert emu.vel_target is None and emu.vehicle_state().speed_mps == 0.0


def test_copter_velocity_target_abandons_takeoff_and_guided_change_unsupported() -> None:
    emu = copter()
    run(emu, 1.1)
    assert emu.set_mode(CopterMode.GUIDED) and emu.handle_command(ARM) == ACCEPTED
    # on the ground a velocity target does nothing (make_safe_ground_handling)
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_BODY_NED, 1479, vx=2.0))
    run(emu, 1.0)
    assert emu.vehicle_state().north_m == 0.0 and not emu.flying
    assert emu.handle_command(takeoff(10.0)) == ACCEPTED
    run(emu, 1.0)
    assert emu.set_mode(CopterMode.GUIDED) and emu.sub == "takeoff"  # same mode: no re-entry
    emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_BODY_NED, 1479, vx=1.0))
    run(emu, 2.0)
    st = emu.vehicle_state()
    assert emu.sub == "vel" and st.alt_m < 3.0 and st.climb_rate_mps == 0.0
    for c in (
        cmd(43000, 0.0, 5.0),
        cmd(43001, z=20.0),
        cmd(43002, 1.0, 90.0, 1.0),
    ):
        assert emu.handle_command(c) == UNSUPPORTED  # GUIDED_CHANGE_* are plane-only


def test_copter_land_disarms_and_rtl_returns_home() -> None:
    emu = flying_copter(alt=5.0)
    for _ in range(100):
        emu.handle_set_position_target_local_ned(spt(mav.MAV_FRAME_BODY_NED, 1479, vx=4.0))
        run(emu, 0.05)
    assert emu.vehicle_state().north_m > 15.0
    assert emu.handle_command(cmd(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)) == ACCEPTED
    run(emu, 60.0)
    st = emu.vehicle_state()
    assert math.hypot(st.north_m, st.east_m) < 2.0 and not emu.flying and not emu.armed
    emu2 = flying_copter(alt=3.0)
    assert emu2.handle_command(cmd(mav.MAV_CMD_NAV_LAND)) == ACCEPTED
    run(emu2, 3.0 / emu2.LAND_SPEED_MPS + 0.2)
    assert not emu2.flying and not emu2.armed and emu2.vehicle_state().alt_m == 0.0
