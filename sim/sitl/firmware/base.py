"""What every firmware emulation shares: command results and ids, the decoded command, and
the :class:`Emulator` base (clock, initialisation, arming, mode); see the package docs."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mav

from bridges.mavlink.vocabulary import (
    ACCEPTED,
    ARM_FORCE_MAGIC,
    DENIED,
    FAILED,
    UNSUPPORTED,
)
from sim.sitl.config import Firmware, SitlConfig
from uavform.types import VehicleState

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
