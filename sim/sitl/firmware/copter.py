"""ArduCopter emulation (:mod:`sim.sitl.firmware`)."""

from __future__ import annotations

import math
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mav

from bridges.mavlink.vocabulary import (
    ACCEPTED,
    DENIED,
    FAILED,
    TYPEMASK_ACCEL_IGNORE,
    TYPEMASK_FORCE_SET,
    TYPEMASK_POSITION_IGNORE,
    TYPEMASK_VELOCITY_IGNORE,
    TYPEMASK_YAW_IGNORE,
    TYPEMASK_YAW_RATE_IGNORE,
    UNSUPPORTED,
)
from sim.sitl.config import CopterMode, Firmware, SitlConfig
from sim.sitl.firmware.base import (
    Command,
    Emulator,
)
from uavform.models import HoldingStep
from uavform.types import VehicleState, wrap_pi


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
        pos_ignore = tm & TYPEMASK_POSITION_IGNORE == TYPEMASK_POSITION_IGNORE
        vel_ignore = tm & TYPEMASK_VELOCITY_IGNORE == TYPEMASK_VELOCITY_IGNORE
        acc_ignore = tm & TYPEMASK_ACCEL_IGNORE == TYPEMASK_ACCEL_IGNORE
        force_set = bool(tm & TYPEMASK_FORCE_SET)
        yaw_ignore = bool(tm & TYPEMASK_YAW_IGNORE)
        rate_ignore = bool(tm & TYPEMASK_YAW_RATE_IGNORE)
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
