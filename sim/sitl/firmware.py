"""ArduPlane / ArduRover command semantics over a simulated airframe (no sockets here).

Each emulator holds one vehicle's autopilot state: boot/initialisation (GPS fix, EKF,
pre-arm), arming, flight mode, GUIDED targets, and the airframe it flies.  The server
(:mod:`sim.sitl.server`) feeds it decoded MAVLink and reads telemetry from it.  Behaviour
follows ArduPilot's source (GCS_Mavlink.cpp of Plane and Rover, Plane mode_guided /
Attitude.cpp / altitude.cpp, Rover mode_guided, AP_Arming); see sim/sitl/API.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl.config import CopterMode, Firmware, PlaneMode, RoverMode, SitlConfig
from sim.sitl.plant import GRAVITY_MPS2, PlaneAirframe, PlaneDemand, PlaneState
from uavform.models import HoldingStep
from uavform.types import VehicleState, wrap_pi

ACCEPTED = mav.MAV_RESULT_ACCEPTED
DENIED = mav.MAV_RESULT_DENIED
FAILED = mav.MAV_RESULT_FAILED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED

MAV_CMD_GUIDED_CHANGE_SPEED = 43000
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001
MAV_CMD_GUIDED_CHANGE_HEADING = 43002
ARM_FORCE_MAGIC = 21196

SENSORS_PRESENT = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)


@dataclass(frozen=True, slots=True)
class Command:
    """A MAV_CMD in COMMAND_INT form (COMMAND_LONG is converted to this first)."""

    command: int
    frame: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float


def command_long_as_int(command: int, p: tuple[float, ...]) -> Command:
    """ArduPilot's convert_COMMAND_LONG_to_COMMAND_INT for the commands emulated here:
    params 1-4 copied, x/y = params 5/6, z = param 7, frame GLOBAL_RELATIVE_ALT (so the
    altitude of GUIDED_CHANGE_ALTITUDE sent as COMMAND_LONG is relative to home)."""
    return Command(
        command, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    )


class Emulator:
    """Common autopilot state: clock, initialisation, arming, mode; subclasses fly."""

    def reset_to_initial(self) -> None:
        """Back to the configured initial state (firmwares that support it)."""
        raise NotImplementedError(f"{type(self).__name__} cannot be reset")

    firmware: Firmware
    mode_enum: type[IntEnum]

    def __init__(self, cfg: SitlConfig) -> None:
        self.cfg = cfg
        self.limits = cfg.effective_limits
        self.t_s = 0.0
        self.armed = False
        self.flying = False
        self.texts: list[tuple[int, str]] = []
        self._booted = False
        self.mode: IntEnum = self.boot_mode()
        self._prearm_reported = False
        if cfg.start_airborne_guided or cfg.prearm_s == 0.0:
            self._finish_boot(quiet=True)

    # -- initialisation ------------------------------------------------------------
    def boot_mode(self) -> IntEnum:
        """custom_mode reported before initialisation completes (Plane/Rover: 16)."""
        return self.mode_enum.INITIALISING  # type: ignore[attr-defined]

    @property
    def gps_fix_type(self) -> int:
        if self.cfg.start_airborne_guided or self.t_s >= 0.4 * self.cfg.prearm_s:
            return mav.GPS_FIX_TYPE_3D_FIX
        return mav.GPS_FIX_TYPE_NO_FIX if self.t_s >= 0.1 * self.cfg.prearm_s else 0

    @property
    def ekf_healthy(self) -> bool:
        return self.cfg.start_airborne_guided or self.t_s >= 0.7 * self.cfg.prearm_s

    @property
    def prearm_ok(self) -> bool:
        return self.cfg.start_airborne_guided or (
            self.gps_fix_type >= 3 and self.ekf_healthy and self.t_s >= self.cfg.prearm_s
        )

    def prearm_failure(self) -> str | None:
        """The first failing pre-arm check, worded as ArduPilot's STATUSTEXT."""
        if self.gps_fix_type < 3:
            return "PreArm: GPS 1: Bad fix"
        if not self.ekf_healthy:
            return "PreArm: AHRS: waiting for home"
        if not self.prearm_ok:
            return "PreArm: EKF3 still initialising"
        return None

    def sensors_health(self) -> int:
        """SYS_STATUS onboard_control_sensors_health, as ArduPilot sets the bits."""
        h = (
            mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        )
        if self.gps_fix_type >= 3:
            h |= mav.MAV_SYS_STATUS_SENSOR_GPS
        if self.ekf_healthy:
            h |= mav.MAV_SYS_STATUS_AHRS
        if self.prearm_ok:
            h |= mav.MAV_SYS_STATUS_PREARM_CHECK
        return h

    def _finish_boot(self, quiet: bool = False) -> None:
        self._booted = True
        self.mode = self.mode_enum(0)  # MANUAL (Plane, Rover) / STABILIZE (Copter)
        if not quiet:
            self.texts.append((mav.MAV_SEVERITY_INFO, "Init complete"))

    def _tick_boot(self) -> None:
        if not self._booted and self.t_s >= min(1.0, 0.3 * self.cfg.prearm_s):
            self._finish_boot()
        if self.prearm_ok and not self._prearm_reported:
            self._prearm_reported = True
            self.texts.append((mav.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS"))

    # -- heartbeat ---------------------------------------------------------------------
    def base_mode(self) -> int:
        m = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode == 0:  # MANUAL
            m |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif self._booted:
            m |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed and self._booted:
            m |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        return m

    def system_status(self) -> int:
        if not self._booted:
            return mav.MAV_STATE_CALIBRATING
        return mav.MAV_STATE_ACTIVE if self.flying or self.armed else mav.MAV_STATE_STANDBY

    # -- commands ----------------------------------------------------------------------
    def handle_command(self, c: Command) -> int:
        """MAV_RESULT of a command (COMMAND_INT form)."""
        if c.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(c)
        if c.command == mav.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(c.param1) and math.isfinite(c.param2)):
                return DENIED  # ArduPilot: NaN in a used parameter
            if not (int(c.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return UNSUPPORTED
            return ACCEPTED if self.set_mode(int(c.param2)) else FAILED
        return self._vehicle_command(c)

    def _arm_disarm(self, c: Command) -> int:
        if not math.isfinite(c.param1) or not math.isfinite(c.param2):
            return DENIED
        force = int(c.param2) == ARM_FORCE_MAGIC
        if c.param1 == 1.0:
            if self.armed:
                return ACCEPTED
            reason = self.prearm_failure()
            if reason is not None and not force:
                self.texts.append((mav.MAV_SEVERITY_CRITICAL, reason))
                return FAILED
            if not self._booted:
                return FAILED
            self.armed = True
            self.texts.append((mav.MAV_SEVERITY_INFO, "Arming motors"))
            self._on_arm()
            return ACCEPTED
        if c.param1 == 0.0:
            if not self.armed:
                return ACCEPTED
            if self.flying and not force:
                self.texts.append((mav.MAV_SEVERITY_CRITICAL, "Disarm: vehicle is flying"))
                return FAILED
            self.armed = False
            self.texts.append((mav.MAV_SEVERITY_INFO, "Disarming motors"))
            self._on_disarm()
            return ACCEPTED
        return DENIED

    def set_mode(self, custom_mode: int) -> bool:
        try:
            m = self.mode_enum(custom_mode)
        except ValueError:
            return False
        if m.name == "INITIALISING" or not self._booted:
            return False
        self.mode = m
        self._enter_mode(m)
        self.texts.append((mav.MAV_SEVERITY_INFO, f"Mode {m.name}"))
        return True

    # -- hooks for subclasses ----------------------------------------------------------
    def _on_arm(self) -> None:
        pass

    def _on_disarm(self) -> None:
        pass

    def _enter_mode(self, m: IntEnum) -> None:
        pass

    def _vehicle_command(self, c: Command) -> int:
        return UNSUPPORTED

    def handle_set_attitude_target(self, m: mav.MAVLink_set_attitude_target_message) -> None:
        pass

    def handle_set_position_target_local_ned(
        self, m: mav.MAVLink_set_position_target_local_ned_message
    ) -> None:
        pass

    def step(self, dt_s: float) -> None:
        raise NotImplementedError

    def vehicle_state(self) -> VehicleState:
        raise NotImplementedError

    # telemetry helpers overridden by subclasses
    def attitude(self) -> tuple[float, float, float, float, float, float]:
        raise NotImplementedError

    def airspeed_mps(self) -> float:
        raise NotImplementedError

    def throttle_pct(self) -> int:
        return 0


def _quat_roll_pitch_yaw(q: list[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class PlaneEmulator(Emulator):
    """ArduPlane: TAKEOFF → loiter, GUIDED with the GUIDED_CHANGE_* slew commands and
    SET_ATTITUDE_TARGET, LOITER, RTL/AUTO (loiter about home), MANUAL (wings level)."""

    firmware = Firmware.ARDUPLANE
    mode_enum = PlaneMode

    def __init__(self, cfg: SitlConfig) -> None:
        self.plant = cfg.effective_plant
        lim = cfg.effective_limits
        self.airframe = PlaneAirframe(
            self.plant, cfg.effective_params, lim, cfg.physics_dt_s, cfg.realistic
        )
        cruise = self.plant.cruise_airspeed_mps
        self.cruise_mps = (
            cruise if cruise is not None else 0.5 * (lim.min_speed_mps + lim.max_speed_mps)
        )
        init = cfg.initial
        n, e, h, psi = (0.0, 0.0, 0.0, 0.0)
        v = self.cruise_mps
        if init is not None:
            n, e, h, psi = init.north_m, init.east_m, init.alt_m, init.heading_rad
            if cfg.start_airborne_guided:
                v = init.speed_mps
        self._initial_pose = (n, e, h, psi, v if cfg.start_airborne_guided else 0.0)
        self.s: PlaneState = self.airframe.initial(*self._initial_pose)
        if not cfg.start_airborne_guided:
            self.s = replace(self.s, eas_mps=0.0, eas_demand_mps=0.0)
        self._reset_guided()
        self.loiter_center = (n, e)
        self.loiter_alt_m = h
        self.takeoff_heading = psi
        self.takeoff_climbing = False
        super().__init__(cfg)
        if cfg.start_airborne_guided:
            self.armed = True
            self.flying = True
            self.mode = PlaneMode.GUIDED
            self._enter_mode(PlaneMode.GUIDED)

    # -- GUIDED state (guided_state of ArduPlane) -------------------------------------
    def reset_to_initial(self) -> None:
        """Back to the configured initial state (trimmed, wings level), mode, arming and
        targets kept: a stepped run starts exactly there after its bring-up."""
        self.s = self.airframe.initial(*self._initial_pose)

    def _reset_guided(self) -> None:
        self.g_airspeed_target: float | None = None
        self.g_airspeed_now: float | None = None
        self.g_airspeed_accel = 0.0
        self.g_alt_target: float | None = None  # relative to home
        self.g_alt_now: float | None = None
        self.g_alt_rate = 0.0
        self.g_heading: float | None = None
        self.g_heading_cog = False
        self.g_heading_accel = 0.0
        self.forced_roll: tuple[float, float] | None = None  # (rad, time)
        self.forced_pitch: tuple[float, float] | None = None
        self.forced_throttle: tuple[float, float] | None = None

    def _enter_mode(self, m: IntEnum) -> None:
        s = self.s
        self._reset_guided()
        if m in (PlaneMode.GUIDED, PlaneMode.LOITER):
            self.loiter_center = (s.north_m, s.east_m)
            self.loiter_alt_m = s.alt_m if self.flying else self.plant.takeoff_alt_m
        elif m in (PlaneMode.RTL, PlaneMode.AUTO):
            self.loiter_center = (0.0, 0.0)
            self.loiter_alt_m = self.plant.rtl_alt_m
        elif m == PlaneMode.TAKEOFF:
            self.takeoff_heading = s.heading_rad
            self.takeoff_climbing = not self.flying
            if self.flying:
                self._takeoff_loiter()

    def _takeoff_loiter(self) -> None:
        s = self.s
        d = self.plant.takeoff_dist_m
        self.loiter_center = (
            s.north_m + d * math.cos(self.takeoff_heading),
            s.east_m + d * math.sin(self.takeoff_heading),
        )
        self.loiter_alt_m = max(self.plant.takeoff_alt_m, s.alt_m)

    def _on_disarm(self) -> None:
        if self.flying:  # forced disarm in flight: the emulation simply lands it
            self.flying = False
            self.s = replace(
                self.s, alt_m=0.0, alt_ref_m=0.0, climb_rate_mps=0.0, eas_mps=0.0,
                eas_demand_mps=0.0, roll_rad=0.0, roll_rate_rad_s=0.0, turn_rate_rad_s=0.0,
            )  # fmt: skip

    # -- commands ----------------------------------------------------------------------
    def _vehicle_command(self, c: Command) -> int:
        cmd = c.command
        if cmd == MAV_CMD_GUIDED_CHANGE_SPEED:
            if self.mode != PlaneMode.GUIDED:
                return FAILED
            if not (math.isfinite(c.param1) and math.isfinite(c.param2)):
                return DENIED
            if not math.isfinite(c.param3):  # the slew rate is used: NaN is DENIED
                return DENIED
            if int(c.param1) != mav.SPEED_TYPE_AIRSPEED:
                return DENIED
            lim = self.limits
            if c.param2 > lim.max_speed_mps or c.param2 < lim.min_speed_mps:
                return DENIED
            if self.g_airspeed_target == c.param2:
                return ACCEPTED
            self.g_airspeed_target = c.param2
            if self.g_airspeed_now is None:
                self.g_airspeed_now = self.cruise_mps
            accel = c.param3
            self.g_airspeed_accel = 1000.0 if accel == 0.0 else abs(accel)
            return ACCEPTED
        if cmd == MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            if self.mode != PlaneMode.GUIDED:
                return FAILED
            if not (math.isfinite(c.z) and math.isfinite(c.param3)) or c.z in (-1.0, 0.0):
                return DENIED
            if c.frame in (
                mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            ):
                target = c.z
            elif c.frame in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT):
                target = c.z - self.cfg.home.alt_amsl_m
            else:
                return DENIED
            self.g_alt_target = target
            if self.g_alt_now is None:
                self.g_alt_now = self.s.alt_m
            rate = c.param3
            # altitude.cpp adds rate×Δt in *centimetres* per update: p3 ≠ 0 crawls at p3 cm/s
            self.g_alt_rate = 10.0 if rate == 0.0 else 0.01 * abs(rate)
            return ACCEPTED
        if cmd == MAV_CMD_GUIDED_CHANGE_HEADING:
            if self.mode != PlaneMode.GUIDED:
                return FAILED
            if not (math.isfinite(c.param1) and math.isfinite(c.param2)):
                return DENIED
            if not math.isfinite(c.param3):  # the lateral-acceleration limit is used
                return DENIED
            if c.param2 < 0.0 or c.param2 >= 360.0:
                return DENIED
            kind = int(c.param1)
            if kind == mav.HEADING_TYPE_COURSE_OVER_GROUND:
                self.g_heading_cog = True
            elif kind == mav.HEADING_TYPE_HEADING:
                self.g_heading_cog = False
            else:
                # HEADING_TYPE_DEFAULT (2): back to the guided loiter
                self.g_heading = None
                return ACCEPTED if kind == 2 else DENIED
            self.g_heading = wrap_pi(math.radians(c.param2))
            accel = c.param3
            self.g_heading_accel = max(accel, 0.05)
            return ACCEPTED
        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:
            return ACCEPTED if self.set_mode(PlaneMode.LOITER) else FAILED
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ACCEPTED if self.set_mode(PlaneMode.RTL) else FAILED
        if cmd == mav.MAV_CMD_MISSION_START:
            return ACCEPTED if self.set_mode(PlaneMode.AUTO) else FAILED
        return UNSUPPORTED

    def handle_set_attitude_target(self, m: mav.MAVLink_set_attitude_target_message) -> None:
        """Plane: only in GUIDED; roll, pitch of the quaternion and thrust as throttle."""
        if self.mode != PlaneMode.GUIDED:
            return
        roll, pitch, _ = _quat_roll_pitch_yaw(list(m.q))
        use = m.type_mask ^ 0xFF
        att = use & 0b10000111
        if att & 0b10000001 or att == 0b10000000:
            self.forced_roll = (roll, self.t_s)
        if att & 0b10000010 or att == 0b10000000:
            self.forced_pitch = (pitch, self.t_s)
        if use & 0b01000000:
            self.forced_throttle = (min(max(m.thrust, 0.0), 1.0), self.t_s)

    # -- flight --------------------------------------------------------------------------
    def _fresh(self, forced: tuple[float, float] | None) -> float | None:
        if forced is None or self.t_s - forced[1] >= self.cfg.guided_timeout_s:
            return None
        return forced[0]

    def _heading_roll(self, err: float, bank_limit: float) -> float:
        return min(max(self.plant.heading_p * err, -bank_limit), bank_limit)

    def loiter_radius_m(self) -> float:
        """WP_LOITER_RAD, enlarged (as AP_L1 does) so the orbit needs well under the bank
        limit at the current true airspeed."""
        v = self.airframe.ground_speed_mps(self.s)
        r_min = v * v / (GRAVITY_MPS2 * math.tan(0.7 * self.plant.roll_limit_rad))
        return max(self.plant.loiter_radius_m, r_min)

    def _loiter_roll(self) -> float:
        s, p = self.s, self.plant
        r = self.loiter_radius_m()
        dn, de = s.north_m - self.loiter_center[0], s.east_m - self.loiter_center[1]
        d = math.hypot(dn, de)
        beta = math.atan2(de, dn)
        course = beta + 0.5 * math.pi + math.atan(2.0 * (d - r) / r)
        err = wrap_pi(course - s.heading_rad)
        v = self.airframe.ground_speed_mps(s)
        ff = math.atan(v * v / (GRAVITY_MPS2 * r)) if d < 2.0 * r else 0.0
        return self._heading_roll(err, p.roll_limit_rad) + ff

    def _demand(self, dt: float) -> PlaneDemand:
        s, p = self.s, self.plant
        eas = self.cruise_mps
        alt = self.loiter_alt_m
        if self.mode == PlaneMode.TAKEOFF and self.takeoff_climbing:
            if s.alt_m >= p.takeoff_alt_m - 1.0:
                self.takeoff_climbing = False
                self._takeoff_loiter()
            roll = self._heading_roll(wrap_pi(self.takeoff_heading - s.heading_rad), 0.2)
            return PlaneDemand(roll, eas, p.takeoff_alt_m)
        if self.mode == PlaneMode.GUIDED:
            # airspeed target slews at |p3| m/s² (1000 = immediate), then TECS
            if self.g_airspeed_target is not None and self.g_airspeed_now is not None:
                step = self.g_airspeed_accel * dt
                self.g_airspeed_now += min(
                    max(self.g_airspeed_target - self.g_airspeed_now, -step), step
                )
                eas = self.g_airspeed_now
            thr = self._fresh(self.forced_throttle)
            if thr is not None:
                lim = self.limits
                eas = lim.min_speed_mps + thr * (lim.max_speed_mps - lim.min_speed_mps)
            if self.g_alt_target is not None and self.g_alt_now is not None:
                step = self.g_alt_rate * dt
                self.g_alt_now += min(max(self.g_alt_target - self.g_alt_now, -step), step)
                alt = self.g_alt_now
            pitch = self._fresh(self.forced_pitch)
            if pitch is not None:
                v = self.airframe.ground_speed_mps(s)
                alt = s.alt_ref_m + v * math.sin(pitch) * dt
                self.loiter_alt_m = s.alt_m
            roll = self._fresh(self.forced_roll)
            if roll is None and self.g_heading is not None:
                bank = min(math.atan(self.g_heading_accel / GRAVITY_MPS2), p.roll_limit_rad)
                roll = self._heading_roll(wrap_pi(self.g_heading - s.heading_rad), bank)
            if roll is None:
                roll = self._loiter_roll()
            return PlaneDemand(roll, eas, alt)
        if self.mode == PlaneMode.MANUAL:
            return PlaneDemand(0.0, eas, s.alt_ref_m)
        return PlaneDemand(self._loiter_roll(), eas, alt)

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s
        self._tick_boot()
        if not self.flying:
            if self.armed and self.mode == PlaneMode.TAKEOFF:
                s = self.s
                v = s.eas_mps + self.plant.launch_accel_mps2 * dt_s
                gs = self.airframe.eas2tas * v
                self.s = replace(
                    s,
                    eas_mps=v,
                    eas_demand_mps=v,
                    north_m=s.north_m + gs * math.cos(s.heading_rad) * dt_s,
                    east_m=s.east_m + gs * math.sin(s.heading_rad) * dt_s,
                    speed_rate_mps2=self.plant.launch_accel_mps2 * self.airframe.eas2tas,
                )
                if v >= self.limits.min_speed_mps:
                    self.flying = True
                    self.takeoff_climbing = True
                    self.texts.append((mav.MAV_SEVERITY_INFO, "Airborne"))
            return
        self.s = self.airframe.step(self.s, self._demand(dt_s))

    def vehicle_state(self) -> VehicleState:
        return self.airframe.vehicle_state(self.s, self.t_s)

    def attitude(self) -> tuple[float, float, float, float, float, float]:
        s = self.s
        v = max(self.airframe.ground_speed_mps(s), 1.0)
        pitch = math.asin(max(-1.0, min(1.0, s.climb_rate_mps / v))) if self.flying else 0.0
        w = s.turn_rate_rad_s
        return (
            s.roll_rad,
            pitch,
            s.heading_rad,
            s.roll_rate_rad_s,
            w * math.sin(s.roll_rad),
            w * math.cos(s.roll_rad),
        )

    def airspeed_mps(self) -> float:
        return self.s.eas_mps

    def throttle_pct(self) -> int:
        if not self.armed:
            return 0
        lim = self.limits
        frac = (self.s.eas_demand_mps - lim.min_speed_mps) / (lim.max_speed_mps - lim.min_speed_mps)
        return round(100.0 * min(max(0.3 + 0.6 * frac, 0.0), 1.0))


class RoverEmulator(Emulator):
    """ArduRover: GUIDED velocity / turn-rate / heading targets (SET_POSITION_TARGET_LOCAL_NED,
    SET_ATTITUDE_TARGET) that lapse after 3 s; HOLD and MANUAL stop; RTL drives home."""

    def reset_to_initial(self) -> None:
        """Back to the configured initial state (mode, arming and targets kept)."""
        self.x = self.prev_x = self._initial_x

    firmware = Firmware.ARDUROVER
    mode_enum = RoverMode

    def __init__(self, cfg: SitlConfig) -> None:
        self.stepper = HoldingStep(cfg.effective_params, cfg.physics_dt_s)
        init = cfg.initial
        n, e, psi, v = (0.0, 0.0, 0.0, 0.0)
        if init is not None:
            n, e, psi = init.north_m, init.east_m, init.heading_rad
            if cfg.start_airborne_guided:
                v = init.speed_mps
        self.x = (n, e, psi, v, 0.0, 0.0, 0.0)
        self._initial_x = self.x
        self.prev_x = self.x
        self.target: tuple[str, float, float, float] | None = None  # (kind, speed, value, t)
        self.speed_cmd = v
        self.turn_cmd = 0.0
        super().__init__(cfg)
        if cfg.start_airborne_guided:
            self.armed = True
            self.mode = RoverMode.GUIDED
            self.target = ("rate", v, 0.0, 0.0)

    @property
    def speed_default(self) -> float:
        return self.limits.max_speed_mps  # WP_SPEED

    def _enter_mode(self, m: IntEnum) -> None:
        self.target = None

    def _vehicle_command(self, c: Command) -> int:
        if c.command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ACCEPTED if self.set_mode(RoverMode.RTL) else FAILED
        return UNSUPPORTED

    def handle_set_position_target_local_ned(
        self, m: mav.MAVLink_set_position_target_local_ned_message
    ) -> None:
        if self.mode != RoverMode.GUIDED:
            return
        if m.coordinate_frame not in (
            mav.MAV_FRAME_LOCAL_NED,
            mav.MAV_FRAME_LOCAL_OFFSET_NED,
            mav.MAV_FRAME_BODY_NED,
            mav.MAV_FRAME_BODY_OFFSET_NED,
        ):
            return
        tm = m.type_mask
        pos_ignore = tm & 0b111 == 0b111
        vel_ignore = tm & 0b111000 == 0b111000
        acc_ignore = tm & 0b111000000 == 0b111000000
        yaw_ignore = bool(tm & 1024)
        rate_ignore = bool(tm & 2048)
        body = m.coordinate_frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
        psi = self.x[2]
        speed = 0.0
        yaw = 0.0
        if not vel_ignore:
            sd = self.speed_default
            speed = min(max(math.hypot(m.vx, m.vy), -sd), sd)
            yaw = math.atan2(m.vy, m.vx) + (psi if body else 0.0)
        if not yaw_ignore:
            yaw = m.yaw + (psi if body else 0.0)
        rate = m.yaw_rate if not rate_ignore else 0.0
        direction = (
            -1.0 if (not vel_ignore and (not yaw_ignore or not rate_ignore) and m.vx < 0) else 1.0
        )
        if not acc_ignore:
            self.texts.append(
                (
                    mav.MAV_SEVERITY_INFO,
                    "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask",
                )
            )
            return
        if not pos_ignore:
            return  # position targets are not emulated
        if not vel_ignore and rate_ignore:
            self.target = ("heading", direction * speed, wrap_pi(yaw), self.t_s)
        elif not vel_ignore and not rate_ignore:
            self.target = ("rate", direction * speed, rate, self.t_s)
        elif vel_ignore and not yaw_ignore and rate_ignore:
            self.target = ("heading", 0.0, wrap_pi(yaw), self.t_s)
        elif vel_ignore and yaw_ignore and not rate_ignore:
            self.target = ("rate", 0.0, rate, self.t_s)

    def handle_set_attitude_target(self, m: mav.MAVLink_set_attitude_target_message) -> None:
        if self.mode != RoverMode.GUIDED:
            return
        if m.type_mask & mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            return
        speed = self.speed_default * min(max(m.thrust, -1.0), 1.0)
        if m.type_mask & mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE:
            _, _, yaw = _quat_roll_pitch_yaw(list(m.q))
            self.target = ("heading", speed, wrap_pi(yaw), self.t_s)
        else:
            self.target = ("rate", speed, m.body_yaw_rate, self.t_s)

    def _commands(self) -> tuple[float, float]:
        lim = self.limits
        psi = self.x[2]
        if not self.armed:
            return 0.0, 0.0
        if self.mode == RoverMode.GUIDED and self.target is not None:
            kind, speed, value, t0 = self.target
            if self.t_s - t0 >= self.cfg.guided_timeout_s:
                self.target = None  # mode_guided: stop after 3 s without an update
                return 0.0, 0.0
            if kind == "rate":
                return speed, value
            err = wrap_pi(value - psi)
            return speed, min(max(2.0 * err, -lim.max_turn_rate_rad_s), lim.max_turn_rate_rad_s)
        if self.mode in (RoverMode.RTL, RoverMode.AUTO):
            n, e = self.x[0], self.x[1]
            d = math.hypot(n, e)
            if d < 2.0:
                return 0.0, 0.0
            err = wrap_pi(math.atan2(-e, -n) - psi)
            w = min(max(2.0 * err, -lim.max_turn_rate_rad_s), lim.max_turn_rate_rad_s)
            return min(self.speed_default, 0.5 * d), w
        return 0.0, 0.0

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s
        self._tick_boot()
        v, w = self._commands()
        lim = self.limits
        v = min(max(v, lim.min_speed_mps), lim.max_speed_mps)
        w = min(max(w, -lim.max_turn_rate_rad_s), lim.max_turn_rate_rad_s)
        self.speed_cmd, self.turn_cmd = v, w
        self.prev_x = self.x
        self.x = self.stepper.step(self.x, v, w, 0.0, 0.0)
        self.flying = abs(self.x[3]) > 0.05

    def vehicle_state(self) -> VehicleState:
        n, e, psi, v, w, _, _ = self.x
        dt = self.cfg.physics_dt_s
        return VehicleState(
            self.t_s,
            n,
            e,
            0.0,
            psi,
            v,
            w,
            0.0,
            (v - self.prev_x[3]) / dt,
            (w - self.prev_x[4]) / dt,
        )

    def attitude(self) -> tuple[float, float, float, float, float, float]:
        return (0.0, 0.0, self.x[2], 0.0, 0.0, self.x[4])

    def airspeed_mps(self) -> float:
        return abs(self.x[3])

    def throttle_pct(self) -> int:
        sd = self.speed_default
        return round(100.0 * min(abs(self.speed_cmd) / sd, 1.0)) if sd > 0 else 0


class CopterEmulator(Emulator):
    """ArduCopter: arm on the ground, MAV_CMD_NAV_TAKEOFF in GUIDED (or LOITER), GUIDED
    velocity + yaw / yaw-rate targets (SET_POSITION_TARGET_LOCAL_NED) that lapse after 3 s
    (the copter then holds position), LOITER / ALT_HOLD / STABILIZE hold, LAND, RTL.

    The airframe is the holding / unicycle model (4.2)-(4.3): the copter flies the
    component of the commanded horizontal velocity along its heading (a real copter would
    also fly the lateral component), turns at the commanded yaw rate and tracks a climb-rate
    governed altitude reference.  See sim/sitl/API.md.
    """

    firmware = Firmware.ARDUCOPTER
    mode_enum = CopterMode
    LAND_SPEED_MPS = 0.5  # LAND_SPEED 50 cm/s
    RTL_ALT_M = 15.0  # RTL_ALT 1500 cm
    YAW_P = 2.0  # heading error → yaw rate (rad/s per rad) for yaw-angle targets

    def __init__(self, cfg: SitlConfig) -> None:
        self.stepper = HoldingStep(cfg.effective_params, cfg.physics_dt_s)
        init = cfg.initial
        n, e, h, psi, v = (0.0, 0.0, 0.0, 0.0, 0.0)
        if init is not None:
            n, e, psi = init.north_m, init.east_m, init.heading_rad
            if cfg.start_airborne_guided:
                h, v = init.alt_m, init.speed_mps
        self.x = (n, e, psi, v, 0.0, h, 0.0)
        self.prev_x = self.x
        self.alt_ref_m = h
        self.sub = "hold"  # GUIDED submode: hold | takeoff | vel
        self.takeoff_alt_m = 0.0
        # velocity target: (vn, ve, vd, yaw kind "rate"|"angle"|None, yaw value, time)
        self.vel_target: tuple[float, float, float, str | None, float, float] | None = None
        self.speed_cmd = 0.0
        self.turn_cmd = 0.0
        super().__init__(cfg)
        if cfg.start_airborne_guided:
            self.armed = True
            self.flying = True
            self.mode = CopterMode.GUIDED
            self.sub = "vel"
            vn, ve = v * math.cos(psi), v * math.sin(psi)
            self.vel_target = (vn, ve, 0.0, "rate", 0.0, 0.0)

    def boot_mode(self) -> IntEnum:
        return CopterMode.STABILIZE

    def base_mode(self) -> int:
        """As GCS_MAVLINK_Copter::base_mode: STABILIZE and MANUAL_INPUT always, GUIDED in
        the autonomous modes, SAFETY_ARMED when armed."""
        m = (
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if self.mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL):
            m |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed and self._booted:
            m |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        return m

    def set_mode(self, custom_mode: int) -> bool:
        """Copter::set_mode: asking for the mode it is in succeeds without re-entering it."""
        if self._booted and custom_mode == int(self.mode):
            return True
        return super().set_mode(custom_mode)

    def _enter_mode(self, m: IntEnum) -> None:
        # ModeGuided::init: position hold where it is (a take-off in progress is abandoned)
        self.sub = "hold"
        self.vel_target = None
        self.alt_ref_m = self.x[5]

    def _on_disarm(self) -> None:
        if self.flying:  # forced disarm in flight: the emulation simply puts it down
            self._touch_down()

    def _touch_down(self) -> None:
        n, e, psi, _, _, _, _ = self.x
        self.x = (n, e, psi, 0.0, 0.0, 0.0, 0.0)
        self.alt_ref_m = 0.0
        self.flying = False
        self.sub = "hold"
        self.vel_target = None

    # -- commands ----------------------------------------------------------------------
    def _vehicle_command(self, c: Command) -> int:
        cmd = c.command
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(c)
        if cmd == mav.MAV_CMD_NAV_LAND:
            return ACCEPTED if self.set_mode(CopterMode.LAND) else FAILED
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ACCEPTED if self.set_mode(CopterMode.RTL) else FAILED
        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:
            return ACCEPTED if self.set_mode(CopterMode.LOITER) else FAILED
        # GUIDED_CHANGE_SPEED/ALTITUDE/HEADING are plane-only: Copter's command handler
        # falls through to GCS_MAVLINK's default, MAV_RESULT_UNSUPPORTED
        return UNSUPPORTED

    def _takeoff(self, c: Command) -> int:
        """Mode::do_user_takeoff: armed, landed, a mode with user take-off (GUIDED, LOITER;
        ALT_HOLD when p3 ≠ 0, i.e. no navigation required) and upwards; else FAILED."""
        if not math.isfinite(c.z):
            return DENIED
        if c.frame in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT):
            alt = c.z - self.cfg.home.alt_amsl_m
        else:
            alt = c.z  # GLOBAL_RELATIVE_ALT (COMMAND_LONG): metres above home
        must_navigate = not (math.isfinite(c.param3) and c.param3 != 0.0)
        modes = (CopterMode.GUIDED, CopterMode.LOITER)
        if not must_navigate:
            modes = (*modes, CopterMode.ALT_HOLD)
        if not self.armed or self.flying or self.mode not in modes or alt <= self.x[5]:
            return FAILED
        self.flying = True  # set_land_complete(false)
        self.takeoff_alt_m = alt
        self.sub = "takeoff" if self.mode == CopterMode.GUIDED else "climb"
        self.alt_ref_m = self.x[5]
        self.texts.append((mav.MAV_SEVERITY_INFO, f"Takeoff to {alt:.1f} m"))
        return ACCEPTED

    def _stop(self) -> None:
        """ModeGuided::init(true): bad input → hold position."""
        self.sub = "hold"
        self.vel_target = None
        self.alt_ref_m = self.x[5]

    def handle_set_position_target_local_ned(
        self, m: mav.MAVLink_set_position_target_local_ned_message
    ) -> None:
        """As GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned (velocity
        targets; position and acceleration-only targets are not emulated)."""
        if self.mode != CopterMode.GUIDED:
            return
        body = m.coordinate_frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
        if not body and m.coordinate_frame not in (
            mav.MAV_FRAME_LOCAL_NED,
            mav.MAV_FRAME_LOCAL_OFFSET_NED,
        ):
            self._stop()
            return
        tm = m.type_mask
        pos_ignore = tm & 0b111 == 0b111
        vel_ignore = tm & 0b111000 == 0b111000
        acc_ignore = tm & 0b111000000 == 0b111000000
        force_set = bool(tm & 512)
        yaw_ignore = bool(tm & 1024)
        rate_ignore = bool(tm & 2048)
        if force_set and not acc_ignore:
            self._stop()
            return
        if not pos_ignore or vel_ignore:
            if pos_ignore and acc_ignore:
                self._stop()  # nothing usable: the firmware stops
            else:
                self.texts.append(
                    (mav.MAV_SEVERITY_INFO, "SITL: position/accel targets not emulated")
                )
            return
        psi = self.x[2]
        vn, ve = m.vx, m.vy
        if body:  # body_to_earth2D at the time of the message
            vn, ve = (
                vn * math.cos(psi) - ve * math.sin(psi),
                vn * math.sin(psi) + ve * math.cos(psi),
            )
        kind: str | None = None
        value = 0.0
        if not yaw_ignore:
            kind, value = "angle", wrap_pi(m.yaw + (psi if body else 0.0))
        if not rate_ignore:  # yaw and rate both given: the emulation follows the rate
            kind, value = "rate", m.yaw_rate
        self.vel_target = (vn, ve, m.vz, kind, value, self.t_s)
        self.sub = "vel"  # velaccel_control_start(): abandons a take-off in progress

    # -- flight --------------------------------------------------------------------------
    def _commands(self) -> tuple[float, float, float]:
        """(speed along the heading, yaw rate, climb rate) demanded this step."""
        lim = self.limits
        n, e, psi, _, _, h, _ = self.x
        wmax = lim.max_turn_rate_rad_s
        if self.mode == CopterMode.LAND:
            return 0.0, 0.0, -self.LAND_SPEED_MPS
        if self.mode == CopterMode.RTL:
            if h < self.RTL_ALT_M - 0.5 and math.hypot(n, e) > 2.0:
                return 0.0, 0.0, lim.max_climb_rate_mps
            d = math.hypot(n, e)
            if d < 2.0:
                return 0.0, 0.0, -self.LAND_SPEED_MPS
            err = wrap_pi(math.atan2(-e, -n) - psi)
            w = min(max(self.YAW_P * err, -wmax), wmax)
            return (min(lim.max_speed_mps, 0.5 * d) if abs(err) < 0.5 else 0.0), w, 0.0
        if self.sub in ("takeoff", "climb"):
            return 0.0, 0.0, lim.max_climb_rate_mps
        if self.mode == CopterMode.GUIDED and self.sub == "vel" and self.vel_target is not None:
            vn, ve, vd, kind, value, t0 = self.vel_target
            if self.t_s - t0 >= self.cfg.guided_timeout_s:
                return 0.0, 0.0, 0.0  # no update for 3 s: zero velocity, stop rotating
            speed = vn * math.cos(psi) + ve * math.sin(psi)
            if kind == "rate":
                w = value
            elif kind == "angle":
                w = self.YAW_P * wrap_pi(value - psi)
            else:
                w = 0.0
            return speed, w, -vd
        return 0.0, 0.0, 0.0

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s
        self._tick_boot()
        self.prev_x = self.x
        if not (self.armed and self.flying):
            self.speed_cmd = self.turn_cmd = 0.0
            return
        lim = self.limits
        v, w, climb = self._commands()
        v = min(max(v, lim.min_speed_mps), lim.max_speed_mps)
        w = min(max(w, -lim.max_turn_rate_rad_s), lim.max_turn_rate_rad_s)
        climb = min(max(climb, -lim.max_sink_rate_mps), lim.max_climb_rate_mps)
        if self.sub in ("takeoff", "climb"):
            climb = min(climb, max((self.takeoff_alt_m - self.alt_ref_m) / dt_s, 0.0))
        self.speed_cmd, self.turn_cmd = v, w
        self.x = self.stepper.step(self.x, v, w, self.alt_ref_m, climb)
        self.alt_ref_m += climb * dt_s
        if (
            self.sub in ("takeoff", "climb")
            and self.alt_ref_m >= self.takeoff_alt_m - 1e-6
            and self.x[5] >= self.takeoff_alt_m - 0.1
        ):
            self.sub = "hold"
            self.texts.append((mav.MAV_SEVERITY_INFO, "Takeoff complete"))
        if self.x[5] <= 0.0 and climb < 0.0:
            self._touch_down()
            if self.mode in (CopterMode.LAND, CopterMode.RTL):
                self.armed = False  # Copter disarms once LAND / RTL has landed
                self.texts.append((mav.MAV_SEVERITY_INFO, "Disarming motors"))

    def vehicle_state(self) -> VehicleState:
        n, e, psi, v, w, h, hd = self.x
        dt = self.cfg.physics_dt_s
        return VehicleState(
            self.t_s, n, e, h, psi, v, w, hd,
            (v - self.prev_x[3]) / dt, (w - self.prev_x[4]) / dt,
        )  # fmt: skip

    def attitude(self) -> tuple[float, float, float, float, float, float]:
        return (0.0, 0.0, self.x[2], 0.0, 0.0, self.x[4])

    def airspeed_mps(self) -> float:
        return abs(self.x[3])

    def throttle_pct(self) -> int:
        return 40 if self.flying and self.armed else 0


def make_emulator(cfg: SitlConfig) -> Emulator:
    if cfg.firmware is Firmware.ARDUPLANE:
        return PlaneEmulator(cfg)
    if cfg.firmware is Firmware.ARDUCOPTER:
        return CopterEmulator(cfg)
    return RoverEmulator(cfg)
