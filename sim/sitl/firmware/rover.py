"""ArduRover emulation (:mod:`sim.sitl.firmware`)."""

from __future__ import annotations

import math
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mav

from bridges.mavlink.vocabulary import (
    ACCEPTED,
    FAILED,
    UNSUPPORTED,
)
from sim.sitl.config import Firmware, RoverMode, SitlConfig
from sim.sitl.firmware.base import (
    Command,
    Emulator,
    _quat_roll_pitch_yaw,
)
from uavform.models import HoldingStep
from uavform.types import VehicleState, wrap_pi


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
