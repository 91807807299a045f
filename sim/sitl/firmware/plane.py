"""ArduPlane emulation (:mod:`sim.sitl.firmware`)."""

from __future__ import annotations

import math
from dataclasses import replace
from enum import IntEnum
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mav

from bridges.mavlink.vocabulary import (
    ACCEPTED,
    ATT_ATTITUDE_IGNORE,
    ATT_BODY_PITCH_RATE_IGNORE,
    ATT_BODY_RATES_IGNORE,
    ATT_BODY_ROLL_RATE_IGNORE,
    ATT_THROTTLE_IGNORE,
    DENIED,
    FAILED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    UNSUPPORTED,
)
from sim.sitl.config import Firmware, PlaneMode, SitlConfig
from sim.sitl.firmware.base import (
    Command,
    Emulator,
    _quat_roll_pitch_yaw,
)
from sim.sitl.plant import GRAVITY_MPS2, PlaneAirframe, PlaneDemand, PlaneState, cruise_airspeed_mps
from uavform.types import VehicleState, wrap_pi

if TYPE_CHECKING:
    from sim.sitl.jsbsim_plant import JsbsimAirframe


class PlaneEmulator(Emulator):
    """ArduPlane: TAKEOFF → loiter, GUIDED with the GUIDED_CHANGE_* slew commands and
    SET_ATTITUDE_TARGET, LOITER, RTL/AUTO (loiter about home), MANUAL (wings level)."""

    firmware = Firmware.ARDUPLANE
    mode_enum = PlaneMode

    def __init__(self, cfg: SitlConfig) -> None:
        self.plant = cfg.effective_plant
        lim = cfg.effective_limits
        self.airframe: PlaneAirframe | JsbsimAirframe
        if cfg.model == "jsbsim":
            from sim.sitl.jsbsim_plant import JsbsimAirframe

            self.airframe = JsbsimAirframe(cfg.aircraft, lim, cfg.physics_dt_s, cfg.home)
        else:
            self.airframe = PlaneAirframe(
                self.plant, cfg.effective_params, lim, cfg.physics_dt_s, cfg.realistic
            )
        self.cruise_mps = cruise_airspeed_mps(self.plant, lim)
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
            self.s = replace(self.s, eas_mps=0.0, eas_demand_mps=0.0, speed_mode=(0.0, 0.0))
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
                skid_rad=0.0, skid_rate_rad_s=0.0,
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
        use = m.type_mask ^ 0xFF  # the fields used
        att = use & (ATT_ATTITUDE_IGNORE | ATT_BODY_RATES_IGNORE)
        if att & (ATT_ATTITUDE_IGNORE | ATT_BODY_ROLL_RATE_IGNORE) or att == ATT_ATTITUDE_IGNORE:
            self.forced_roll = (roll, self.t_s)
        if att & (ATT_ATTITUDE_IGNORE | ATT_BODY_PITCH_RATE_IGNORE) or att == ATT_ATTITUDE_IGNORE:
            self.forced_pitch = (pitch, self.t_s)
        if use & ATT_THROTTLE_IGNORE:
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
                # ArduPlane compares the target with the AHRS yaw: the nose, not the course
                nose = s.heading_rad - s.skid_rad
                roll = self._heading_roll(wrap_pi(self.g_heading - nose), bank)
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
        if getattr(self.airframe, "crashed", False):  # a JSBSim aircraft hit the ground
            self.texts.append((mav.MAV_SEVERITY_CRITICAL, "Crash: disarming"))
            self.armed = False
            self._on_disarm()

    def vehicle_state(self) -> VehicleState:
        return self.airframe.vehicle_state(self.s, self.t_s)

    def attitude(self) -> tuple[float, float, float, float, float, float]:
        s = self.s
        fdm = getattr(self.airframe, "attitude", None)  # a JSBSim aircraft's own attitude
        measured = fdm(s) if self.flying and fdm is not None else None
        if measured is not None:
            return measured
        v = max(self.airframe.ground_speed_mps(s), 1.0)
        pitch = math.asin(max(-1.0, min(1.0, s.climb_rate_mps / v))) if self.flying else 0.0
        w = s.turn_rate_rad_s - s.skid_rate_rad_s  # the nose's rate ψ̇ = χ̇ − β̇
        return (
            s.roll_rad,
            pitch,
            wrap_pi(s.heading_rad - s.skid_rad),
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
